"""Go and look where the way on narrows, when no plan fits but the map does not rule a route out.

A plan at the least margin fails, yet the bare robot's route check (`Flight._sealed_off`)
still finds a way, through cells the camera has not seen and that may be free. Holding
where it was and replanning, the vehicle waited out the mission's time limit (300 s) in 5
of 10 generated sealed worlds (`trilha bench stress`, at 17e35d6): from where it held, the
cells that kept the route open (the top of a wall above the camera's view, the ends of a
wall outside it) could not be seen, so nothing ever changed.

So the vehicle flies to a place from which those cells are in the camera's view cone and
turns to look at them. Either they are free and a plan then fits, or they are not and the
route closes (then the goal is sealed off, and said so). A spot that stays unseen after
`LOOKS_PER_SPOT` looks is left out of the route looked along, so that the next narrowing
is looked at instead. Pure: grids, cells and positions in; a `GapLook` out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from mapping.connectivity import descent, nearest_free_cell, neighbours, steps_from
from mapping.depth import Intrinsics

LOOK_FROM_M = (1.2, 5.0)  # the viewpoint's distance from what it looks at (within the camera's range)
LOOK_DISTANCE_PREFERRED_M = 2.5  # near enough to see it well, far enough to see around it
FOV_SPARE_DEG = 6.0  # the look-at point this far inside the view cone's top and bottom
LOOKS_PER_SPOT = 2  # looks at one spot (from different places) before it is left out
SAME_SPOT_M = 0.5  # looks at points this near each other look at the same spot
SAME_VIEW_M = 1.0  # viewpoints this near each other (for the same spot) are the same
DWELL_S = 1.5  # held looking: frames for the map to take the spot in
TURN_RATE_DEG_S = 60.0


@dataclass(frozen=True)
class ViewCone:
    """What the depth camera sees, as far as choosing a viewpoint needs: its vertical field
    of view, its range and its pitch (the vehicle turns to face the spot, so the
    horizontal field does not limit)."""

    vfov_deg: float
    min_range_m: float
    max_range_m: float
    pitch_deg: float = 0.0

    @classmethod
    def of_frame(cls, frame) -> "ViewCone":
        """From a depth frame: its intrinsics, image height, range and camera pose."""
        height = frame.depth_m.shape[0]
        vfov = 2.0 * math.degrees(math.atan2(height / 2.0, Intrinsics.parse(frame.intrinsics).fy))
        axis = np.asarray(frame.T_world_camera, dtype=float)[:3, 2]
        pitch = math.degrees(math.asin(float(np.clip(axis[2] / max(np.linalg.norm(axis), 1e-9), -1.0, 1.0))))
        return cls(vfov, float(frame.min_range_m), float(frame.max_range_m), pitch)


@dataclass(frozen=True)
class GapLook:
    """Fly to `view_m`, face `look_at_m` (yaw `yaw_deg`, ENU) and hold `DWELL_S`."""

    view_m: np.ndarray
    look_at_m: np.ndarray
    yaw_deg: float

    def same_spot(self, point_m: np.ndarray) -> bool:
        return bool(np.linalg.norm(np.asarray(point_m) - self.look_at_m) < SAME_SPOT_M)


def look_schedule(now_s: float, yaw_deg: float, look: GapLook) -> tuple[tuple[float, float], ...]:
    """The yaw from `yaw_deg` to facing the spot (the short way), then held `DWELL_S`."""
    target = yaw_deg + (look.yaw_deg - yaw_deg + 180.0) % 360.0 - 180.0
    turned = now_s + abs(target - yaw_deg) / TURN_RATE_DEG_S
    return ((now_s, yaw_deg), (turned, target), (turned + DWELL_S, target))


def find_gap_look(free_bare: np.ndarray, flyable: np.ndarray, known: np.ndarray, occupied: np.ndarray,
                  origin_m, resolution_m: float, start_m, goal_cell, vehicle_m, cone: ViewCone,
                  tried: list[GapLook], start_snap_cells: int = 2,
                  body_radius_m: float = 0.0) -> tuple[GapLook | None, str]:
    """Where to look from, or None and why there is nothing to look at.

    `free_bare`: free for the bare robot (the route check's grid); `flyable`: free at the
    least margin a plan may keep; `known`: cells the camera has observed; `occupied`: what
    is mapped (it blocks the line of sight). `goal_cell`: free in `free_bare`. The spot
    looked at is the first unobserved cell of the bare robot's route beyond what the vehicle
    can fly to from `start_m`; None when that route runs through observed cells only (a
    narrowing that looking will not widen) or no viewpoint sees it. The viewpoint keeps
    the robot's body (`body_radius_m`) in space the camera has seen free where it can."""
    origin = np.asarray(origin_m, dtype=float)
    res = float(resolution_m)

    def cell_of(p):
        return np.clip(np.floor((np.asarray(p, dtype=float) - origin) / res).astype(int), 0,
                       np.array(free_bare.shape) - 1)

    def centre(c):
        return origin + (np.asarray(c, dtype=float) + 0.5) * res

    start = nearest_free_cell(flyable, cell_of(start_m), start_snap_cells)
    if start is None:
        return None, "the vehicle has no room at the least margin"
    labels, _ = ndimage.label(flyable, structure=neighbours(flyable.ndim, diagonal=False))
    reach = labels == labels[start]
    route_free = free_bare.copy()
    for spot in _spots_looked_out(tried):
        _clear_ball(route_free, cell_of(spot), int(math.ceil(SAME_SPOT_M / res)), value=False)
    steps = steps_from(route_free, goal_cell)
    on_route = reach & (steps >= 0)
    if not on_route.any():
        return None, "no route for the bare robot from where the vehicle can fly, but for spots looked at already"
    front = int(steps[on_route].min())
    if front == 0:
        return None, "the goal is within reach at the least margin"  # a plan's business, not a look's
    fronts = np.argwhere(on_route & (steps == front))
    vehicle = np.asarray(vehicle_m, dtype=float)
    nearest = fronts[int(np.argmin(np.linalg.norm(centre(fronts) - vehicle, axis=1)))]
    # The whole way on: it may hug what is seen for metres (too near it to fly at the least
    # margin) before an unseen cell opens it (generated sealed room, seed 8).
    way = descent(steps, nearest, max_cells=front + 1)
    unseen = [c for c in way if not known[tuple(c)]]
    if not unseen:
        return None, (f"the route from {np.round(centre(nearest), 2).tolist()} runs through seen space only: "
                      f"looking will not widen it")
    spot = centre(unseen[0])
    look = _viewpoint(reach, occupied, known, origin, res, spot, vehicle, cone, tried,
                      int(math.ceil(body_radius_m / res - 1e-9)))
    if look is None:
        return None, f"no place within reach sees the unseen spot at {np.round(spot, 2).tolist()}"
    return look, ""



def _spots_looked_out(tried: list[GapLook]) -> list[np.ndarray]:
    """Spots looked at `LOOKS_PER_SPOT` times already."""
    spots = []
    for look in tried:
        if sum(other.same_spot(look.look_at_m) for other in tried) >= LOOKS_PER_SPOT \
                and not any(np.linalg.norm(s - look.look_at_m) < SAME_SPOT_M for s in spots):
            spots.append(look.look_at_m)
    return spots


def _clear_ball(grid: np.ndarray, cell, radius_cells: int, value: bool) -> None:
    lo = np.maximum(np.asarray(cell) - radius_cells, 0)
    hi = np.minimum(np.asarray(cell) + radius_cells + 1, grid.shape)
    window = tuple(slice(a, b) for a, b in zip(lo, hi))
    idx = np.indices(tuple(hi - lo)).reshape(grid.ndim, -1).T + lo
    inside = np.linalg.norm(idx - np.asarray(cell), axis=1) <= radius_cells
    block = grid[window].reshape(-1)
    block[inside] = value
    grid[window] = block.reshape(tuple(hi - lo))


def _viewpoint(reach, occupied, known, origin, res, spot, vehicle, cone: ViewCone, tried,
               body_cells: int = 0) -> GapLook | None:
    """The flyable place nearest the vehicle (and near `LOOK_DISTANCE_PREFERRED_M` from
    the spot) that has the spot in its view cone and in line of sight, with the body
    (`body_cells` around it) in seen-free space where any such place will do; else the best
    flyable one.

    Seen free first: flyable counts unseen space as free, and a viewpoint there can be
    inside what the camera has not seen yet. On PX4 SIH one was inside
    indoor-unstructured-3d's hanging wall; the vehicle flew at it backwards, climbing, and
    hit the wall's unseen face as it was mapped. Seen free only, a camera with a narrow
    vertical view could not look over a wall at all (its seen space is a thin wedge)."""
    far = min(LOOK_FROM_M[1], 0.8 * cone.max_range_m)
    near = max(LOOK_FROM_M[0], cone.min_range_m + 0.5)
    if far <= near:
        return None
    lo = np.maximum(np.floor((spot - far - origin) / res).astype(int), 0)
    hi = np.minimum(np.ceil((spot + far - origin) / res).astype(int) + 1, reach.shape)
    box = tuple(slice(a, b) for a, b in zip(lo, hi))
    seen_free = known[box] & ~occupied[box]
    if body_cells > 0:
        offsets = np.indices((2 * body_cells + 1,) * reach.ndim) - body_cells
        ball = (offsets ** 2).sum(axis=0) <= body_cells ** 2
        seen_free = ndimage.binary_erosion(seen_free, structure=ball, border_value=0)
    stride = 2  # every other cell: 0.2 m apart at 0.1 m is choice enough
    strided = tuple(slice(None, None, stride) for _ in lo)
    window = reach[box][strided]
    cells = np.argwhere(window) * stride + lo
    seen = seen_free[strided][window]
    if not len(cells):
        return None
    views = origin + (cells + 0.5) * res
    offset = spot - views
    distance = np.linalg.norm(offset, axis=1)
    elevation = np.degrees(np.arctan2(offset[:, 2], np.linalg.norm(offset[:, :2], axis=1)))
    ok = (distance >= near) & (distance <= far) \
        & (np.abs(elevation - cone.pitch_deg) <= cone.vfov_deg / 2 - FOV_SPARE_DEG) \
        & (np.linalg.norm(views - vehicle, axis=1) > SAME_VIEW_M / 2)
    for look in tried:
        if look.same_spot(spot):
            ok &= np.linalg.norm(views - look.view_m, axis=1) > SAME_VIEW_M
    if not ok.any():
        return None
    candidates = np.flatnonzero(ok)
    score = np.linalg.norm(views[candidates] - vehicle, axis=1) \
        + 0.5 * np.abs(distance[candidates] - LOOK_DISTANCE_PREFERRED_M)
    by_score = candidates[np.argsort(score)]
    for i in np.concatenate([by_score[seen[by_score]][:300], by_score[~seen[by_score]][:300]]):  # seen free first
        if _in_sight(occupied, origin, res, views[i], spot):
            yaw = math.degrees(math.atan2(offset[i, 1], offset[i, 0]))
            return GapLook(views[i].copy(), spot.copy(), yaw)
    return None


def _in_sight(occupied, origin, res, eye, spot) -> bool:
    """No mapped voxel on the line from `eye` to the spot (short of the spot's own cell)."""
    length = float(np.linalg.norm(spot - eye))
    n = max(int(length / (0.5 * res)), 2)
    t = np.linspace(0.0, max(length - res, 0.0) / length, n)
    points = eye + t[:, None] * (spot - eye)
    cells = np.clip(np.floor((points - origin) / res).astype(int), 0, np.array(occupied.shape) - 1)
    return not occupied[tuple(cells.T)].any()
