"""Glue from maps to planners: a world (or occupancy grid) becomes a planning `Problem`."""

from __future__ import annotations

import math

import numpy as np

from mapping import OccupancyGrid, World, planning_layers, rasterise
from mapping.stamp_kernels import clear_discs_not_hit_since, stamp_discs
from planners import Problem


def problem_from_grid(
    grid: OccupancyGrid,
    start: np.ndarray,
    goal: np.ndarray,
    robot_radius_m: float,
    risk_zone_m: float = 0.0,
    seed: int = 0,
    time_limit_s: float = 10.0,
    name: str = "",
    extra_cost: np.ndarray | None = None,
    walls: bool = True,
    clearance_cache=None,
    walls_inset_m=None,
) -> Problem:
    """`extra_cost`: more cost per metre per cell (such as `unseen_climb_cost`), added to
    the risk zone's. `walls`: the grid's faces (the operating area's floor, ceiling and
    sides) are obstacles, inflated like the rest (`mapping.raster.bounds_clearance`), or
    faces `walls_inset_m` = (low, high) inside them (`mapping.raster.with_walls`).
    `clearance_cache`: a `mapping.clearance_cache.ClearanceCache` kept between plans."""
    layers = planning_layers(grid, robot_radius_m, risk_zone_m, walls=walls, cache=clearance_cache,
                             walls_inset_m=walls_inset_m)
    risk = layers.risk_cost if risk_zone_m > 0 else None
    if extra_cost is not None:
        risk = extra_cost if risk is None else risk + extra_cost
    return Problem(
        occupied=layers.blocked.occupied,
        origin_m=layers.blocked.origin_m,
        resolution_m=layers.blocked.resolution_m,
        start=np.asarray(start, dtype=float),
        goal=np.asarray(goal, dtype=float),
        robot_radius_m=robot_radius_m,
        risk_cost=risk,
        seed=seed,
        time_limit_s=time_limit_s,
        name=name,
    )


UNSEEN_COST_RAMP_M = 0.5  # the cost grows over this depth outside the view cone to its full value


def unseen_climb_cost(known: np.ndarray, origin_m, resolution_m: float, apex_m, max_climb_deg: float,
                      cost_per_m: float) -> np.ndarray | None:
    """Extra cost per metre (float32, the grid's shape) in the unknown cells that a camera
    looking level will not have seen before the vehicle gets there: those outside the
    cone of climbs (and descents) no steeper than `max_climb_deg` from `apex_m`, the
    plan's start. None for a 2D grid or a zero cost.

    Why: a body-fixed depth camera sees a band of +-half its vertical field of view. A
    path climbing more steeply than that into unknown space is flown blind, at the speed
    that can stop within what has been seen (measured: RRT-Connect's climbs over walls of
    unknown height cost 5-7 s per flight on indoor-unstructured-3d). Costing it lets
    planners go round instead when that is shorter in time; the cone is from the start
    because each replan draws it again from where the vehicle then is.

    Like the risk zone's, the cost is graded by depth (here vertically outside the cone,
    reaching `cost_per_m` at `UNSEEN_COST_RAMP_M`), so that post-processing, which may not
    take a path deeper than it was (`planners.postprocess`), keeps it near the cone.
    """
    if known.ndim != 3 or cost_per_m <= 0:
        return None
    nx, ny, nz = known.shape
    origin = np.asarray(origin_m, dtype=float)
    apex = np.asarray(apex_m, dtype=float)
    x = origin[0] + (np.arange(nx) + 0.5) * resolution_m - apex[0]
    y = origin[1] + (np.arange(ny) + 0.5) * resolution_m - apex[1]
    z = origin[2] + (np.arange(nz) + 0.5) * resolution_m - apex[2]
    # a cell's slack: the apex's own layer and the next one stay inside the cone
    reach = np.tan(np.radians(max_climb_deg)) * np.hypot(x[:, None], y[None, :]) + resolution_m
    depth = np.abs(z).astype(np.float32)[None, None, :] - reach.astype(np.float32)[:, :, None]
    cost = np.clip(depth * np.float32(cost_per_m / UNSEEN_COST_RAMP_M), 0.0, np.float32(cost_per_m))
    cost[known] = 0.0
    return cost


LANE_RAMP_M = 0.5  # a mover lane's cost grows over this depth from its edge to its full value


def mover_lane_cost(shape, origin_m, resolution_m: float, trail, robot_radius_m: float,
                    cost_per_m: float, start_m=None) -> np.ndarray | None:
    """Extra cost per metre (float32, shaped `shape`) in the cells where a robot's centre
    would meet a mover that passed there before (`trail`: (centre, radius, frame) as
    `ObstacleTracker.trail` gives), or None with no trail or no cost.

    Why: a mover out of view is forgotten within seconds, but not its lane. One that
    bounced along x = 9.5 in indoor-dynamic-3d passed, was forgotten, and came back from
    the side as a replan laid the path along its lane: a collision on PX4. Costing the lane
    lets a planner cross it rather than follow it.

    Graded like the risk zone (`cost_per_m` at `LANE_RAMP_M` inside the lane's edge, the
    edge itself free; distances by scipy's exact transform, in the horizontal plane, as a
    mover is a tall disc), so that post-processing, which may not take a path deeper than it
    was, keeps a crossing short; and free within the lane's width of `start_m`, or a plan
    from inside a lane could be smoothed straight back along it."""
    if not len(trail) or cost_per_m <= 0:
        return None
    from scipy import ndimage

    shape3 = tuple(shape) if len(shape) == 3 else (*shape, 1)
    origin = np.asarray(origin_m, dtype=float)
    depth = np.zeros(shape3, dtype=np.float32)
    widths = sorted({round(r + robot_radius_m, 3) for _, r, _ in trail})
    for width in widths:  # a pass per width: one mover or a few
        centres = np.array([np.asarray(c, dtype=float)[:3] for c, r, _ in trail if round(r + robot_radius_m, 3) == width])
        # A mover is a tall disc: its lane is a horizontal band, over the heights it was seen at.
        cells = np.floor((centres[:, :2] - origin[:2]) / resolution_m).astype(int)
        inside = np.all((cells >= 0) & (cells < shape3[:2]), axis=1)
        if not inside.any():
            continue
        line = np.ones(shape3[:2], dtype=bool)
        line[cells[inside, 0], cells[inside, 1]] = False
        distance = ndimage.distance_transform_edt(line) * resolution_m
        band = np.clip((width - distance) / LANE_RAMP_M, 0.0, 1.0).astype(np.float32)
        if len(shape) == 3 and centres.shape[1] == 3:
            z_lo = int(np.clip(np.floor((centres[:, 2].min() - MOVER_HALF_HEIGHT_M - origin[2]) / resolution_m), 0, shape3[2]))
            z_hi = int(np.clip(np.ceil((centres[:, 2].max() + MOVER_HALF_HEIGHT_M - origin[2]) / resolution_m), 0, shape3[2]))
        else:
            z_lo, z_hi = 0, shape3[2]
        np.maximum(depth[:, :, z_lo:z_hi], band[:, :, None], out=depth[:, :, z_lo:z_hi])
    if start_m is not None:
        start = np.asarray(start_m, dtype=float)[:2]
        reach = max(widths)
        lo = np.clip(np.floor((start - reach - origin[:2]) / resolution_m).astype(int), 0, shape3[:2])
        hi = np.clip(np.ceil((start + reach - origin[:2]) / resolution_m).astype(int), 0, shape3[:2])
        depth[lo[0]:hi[0], lo[1]:hi[1], :] = 0.0
    return (depth * np.float32(cost_per_m)).reshape(shape)


MOVER_HALF_HEIGHT_M = 3.0  # a detection gives a centre and a radius, not a height: assume a tall one


def with_moving_obstacles(grid: OccupancyGrid, swept=(), clear=(), trail=(),
                          last_hit: np.ndarray | None = None) -> OccupancyGrid:
    """A copy of `grid` without the voxels of tracked moving obstacles where they are now
    (`clear`: (centre, radius) pairs), and with their predicted sweep marked occupied
    (`swept`: (centres (K, 3), radius) pairs: where each will be over the next seconds).
    `trail`: (centre, radius, map frame) where a mover has been: cleared too, but only
    voxels with no return since that frame (`last_hit`: the map's `last_hit_frames`), so
    a wall the mover walked past, seen again since, stays a wall.

    The map sees a moving obstacle as voxels where it was; planning around those would
    chase it. Its motion is handled in time instead (waiting, side-stepping), and a
    detour plans around the sweep. A detection has no height, so both are tall discs:
    the radius across, `MOVER_HALF_HEIGHT_M` up and down.
    """
    occupied = grid.occupied.copy()
    res, origin = grid.resolution_m, np.asarray(grid.origin_m, dtype=float)
    volume = occupied if occupied.ndim == 3 else occupied[:, :, None]  # a view: writes land in `occupied`
    origin3 = np.append(origin, 0.0)[:3]
    half_height = MOVER_HALF_HEIGHT_M if occupied.ndim == 3 else math.inf
    if len(clear):
        centres, radii = _discs([c for c, _ in clear], [r + 2 * res for _, r in clear])
        stamp_discs(volume, origin3, res, centres, radii, half_height, False)
    if len(trail):
        if last_hit is None or last_hit.shape != volume.shape:
            raise ValueError("clearing a trail needs the map's last-hit frames, shaped as the grid")
        centres, radii = _discs([c for c, _, _ in trail], [r + 2 * res for _, r, _ in trail])
        until = np.array([f for _, _, f in trail], dtype=np.int64)
        clear_discs_not_hit_since(volume, last_hit, origin3, res, centres, radii, until, half_height)
    if len(swept):
        groups = [(np.atleast_2d(np.asarray(c, dtype=float)), r) for c, r in swept]
        centres, radii = _discs([p for c, _ in groups for p in c], [r for c, r in groups for _ in c])
        stamp_discs(volume, origin3, res, centres, radii, half_height, True)
    return OccupancyGrid(occupied, origin.copy(), res)


def _discs(centres, radii) -> tuple[np.ndarray, np.ndarray]:
    """Centres as (N, 3) float (2D ones padded with z = 0) and radii as (N,) float."""
    pts = np.array([np.asarray(c, dtype=float).ravel() for c in centres], dtype=float).reshape(len(radii), -1)
    if pts.shape[1] < 3:
        pts = np.hstack([pts, np.zeros((len(pts), 3 - pts.shape[1]))])
    return np.ascontiguousarray(pts[:, :3]), np.asarray(radii, dtype=float)


def problem_from_world(
    world: World,
    resolution_m: float | None = None,
    risk_zone_m: float = 0.0,
    seed: int = 0,
    time_limit_s: float = 10.0,
    start: np.ndarray | None = None,
    goal: np.ndarray | None = None,
) -> Problem:
    """The world as a known map: rasterised, inflated by its robot radius, with a risk layer."""
    grid = rasterise(world, resolution_m)
    return problem_from_grid(
        grid,
        world.start if start is None else start,
        world.goal if goal is None else goal,
        world.robot_radius_m,
        risk_zone_m,
        seed,
        time_limit_s,
        world.name,
    )


def nearest_free(problem: Problem, point: np.ndarray, max_m: float) -> np.ndarray | None:
    """The centre of the free cell nearest `point` within `max_m`, or None.

    Conservative inflation can leave a vehicle's own cell blocked when it has just seen
    something close: a plan then starts with a short step to here."""
    res = problem.resolution_m
    c = np.array(problem.cell_index(point))
    r = int(math.ceil(max_m / res))
    lo = np.maximum(c - r, 0)
    hi = np.minimum(c + r + 1, np.array(problem.shape))
    window = problem.occupied[tuple(slice(a, b) for a, b in zip(lo, hi))]
    free = np.argwhere(~window)
    if not len(free):
        return None
    centres = problem.origin_m + (free + lo + 0.5) * res
    best = centres[np.argmin(np.linalg.norm(centres - point, axis=1))]
    return best if np.linalg.norm(best - point) <= max_m else None
