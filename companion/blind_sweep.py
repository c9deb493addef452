"""Where a planned body would go that the camera will not have looked at first.

A body-fixed depth camera on a vehicle that yaws along its path sees a frustum ahead of
it. The robot's body is wider than the path's centre line, though: round a turn, under a
ledge or beside a climb, its sweep can pass through cells that the camera never has in
view on the way there. On PX4 SIH in indoor-unstructured-3d a shelf 31-46 degrees above
the approach (the camera sees +-29) was never mapped; the path ran 0.09-0.20 m beyond the
robot radius from its corner, and the vehicle, overshooting a turn there, hit it (2 of
9 flights at ffd9bca). No check of the map can see that: the shelf was not in it.

`blind_cells` finds the unknown cells within a sweep radius of a path that no pose
earlier on the same path (by at least the stopping distance) will have in view, and
that no recent frame saw clear. `blind_zone_cost` makes them a planning cost, so that
the next plan keeps its body where the camera will have looked first. A cost, not an
obstacle: a presumption that cannot be refuted by looking (a cell the camera will not
see) must never close the only way on.

Pure numpy: called from the planning worker with a map snapshot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SEEN_BEHIND_M = 0.3  # a point counts as seen clear if the camera's return lies this far behind it
POSE_STEP_M = 0.2  # the path's predicted camera poses, this far apart
TOO_CLOSE_TO_TELL_M = 0.2  # nearer than this the path's direction is noise: the yaw stays


@dataclass(frozen=True)
class Camera:
    """A depth camera as the path will carry it: pinhole intrinsics, image size, range,
    and its axes in a frame that turns with the vehicle's heading (x forward, z up), so
    that a pose on the path is its position and yaw."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    min_range_m: float
    max_range_m: float
    R_heading_camera: np.ndarray

    @classmethod
    def of_frame(cls, frame) -> "Camera":
        """From a depth frame (`mapping.sensor_wire.DepthFrame`): the heading is the
        optical axis's direction in the horizontal plane."""
        R = np.asarray(frame.T_world_camera, dtype=float)[:3, :3]
        yaw = math.atan2(R[1, 2], R[0, 2])
        fx, fy, cx, cy = (float(v) for v in frame.intrinsics)
        height, width = np.asarray(frame.depth_m).shape
        return cls(fx, fy, cx, cy, int(width), int(height), float(frame.min_range_m), float(frame.max_range_m),
                   _rot_z(-yaw) @ R)

    def in_view(self, eyes_m: np.ndarray, yaws_rad: np.ndarray, points_m: np.ndarray) -> np.ndarray:
        """(poses, points) bool: whether each point is in the view of the camera at each
        pose (`eyes_m` (J, 3), `yaws_rad` (J,)), within its range. Occlusion is not
        modelled: what is behind a mapped obstacle is that obstacle's unseen shadow
        (`mapping.raster.unseen_shadows`)."""
        d = points_m[None, :, :] - eyes_m[:, None, :]
        c, s = np.cos(yaws_rad)[:, None], np.sin(yaws_rad)[:, None]
        heading = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], axis=-1)
        cam = heading @ self.R_heading_camera
        z = cam[..., 2]
        ahead = (z > self.min_range_m) & (z < self.max_range_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * cam[..., 0] / z + self.cx
            v = self.fy * cam[..., 1] / z + self.cy
        return ahead & (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)


def _rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def seen_clear(frame, points_m: np.ndarray) -> np.ndarray:
    """Per point, whether `frame` saw it clear: in view, within range, and the pixel's
    return (if any) at least `SEEN_BEHIND_M` behind it. The map learns free space only
    from rays that hit something, so open space with no return stays unknown in it; for
    the camera, though, no return means nothing within its range."""
    points_m = np.asarray(points_m, dtype=float).reshape(-1, 3)
    T = np.asarray(frame.T_world_camera, dtype=float)
    cam = (points_m - T[:3, 3]) @ T[:3, :3]
    fx, fy, cx, cy = (float(v) for v in frame.intrinsics)
    h, w = frame.depth_m.shape
    z = cam[:, 2]
    ahead = (z > frame.min_range_m) & (z < frame.max_range_m)
    u = np.full(len(z), -1, dtype=np.int64)
    v = np.full(len(z), -1, dtype=np.int64)
    u[ahead] = np.round(fx * cam[ahead, 0] / z[ahead] + cx).astype(np.int64)
    v[ahead] = np.round(fy * cam[ahead, 1] / z[ahead] + cy).astype(np.int64)
    inside = ahead & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    depth = np.zeros(len(z))
    depth[inside] = np.nan_to_num(frame.depth_m[v[inside], u[inside]], nan=0.0)
    return inside & ((depth <= 0) | (depth > z + SEEN_BEHIND_M))


def resample(path_m: np.ndarray, step_m: float, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points along `path_m` every `step_m` over its first `length_m` (its vertices'
    spacing does not matter), with their arc lengths."""
    path_m = np.asarray(path_m, dtype=float)
    if len(path_m) < 2:
        return path_m[:1].copy(), np.zeros(min(len(path_m), 1))
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path_m, axis=0), axis=1))])
    s = np.arange(0.0, min(arc[-1], length_m) + 1e-9, step_m)
    points = np.stack([np.interp(s, arc, path_m[:, k]) for k in range(3)], axis=1)
    return points, s


def path_yaws_rad(path_m: np.ndarray, s: np.ndarray, points_m: np.ndarray, yaw0_rad: float,
                  ahead_m: float) -> np.ndarray:
    """The yaw at each of `points_m` (at arc lengths `s` along `path_m`) of a vehicle that
    faces the path `ahead_m` further on (`companion.setpoint_stream`), `yaw0_rad` at first
    and wherever that point is too close to tell."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path_m, axis=0), axis=1))])
    target = np.stack([np.interp(s + ahead_m, arc, path_m[:, k]) for k in range(3)], axis=1)
    d = target[:, :2] - points_m[:, :2]
    yaws = np.empty(len(points_m))
    last = yaw0_rad
    for i, (dx, dy) in enumerate(d):
        if math.hypot(dx, dy) >= TOO_CLOSE_TO_TELL_M:
            last = math.atan2(dy, dx)
        yaws[i] = last
    return yaws


def _ball_offsets(radius_cells: float) -> np.ndarray:
    r = int(math.ceil(radius_cells))
    grid = np.mgrid[-r:r + 1, -r:r + 1, -r:r + 1].reshape(3, -1).T
    return grid[np.einsum("ij,ij->i", grid, grid) <= (radius_cells + 0.5) ** 2]


def sweep_cells(points_m: np.ndarray, s: np.ndarray, shape, origin_m, resolution_m: float,
                sweep_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The grid cells whose centres lie within `sweep_m` of any of `points_m`, each with
    the least arc length `s` at which the sweep reaches it: ((K, 3) int, (K,))."""
    origin, shape = np.asarray(origin_m, dtype=float), np.asarray(shape, dtype=np.int64)
    offsets = _ball_offsets(sweep_m / resolution_m)
    base = np.floor((points_m - origin) / resolution_m).astype(np.int64)
    cells = (base[:, None, :] + offsets[None, :, :]).reshape(-1, 3)
    along = np.repeat(s, len(offsets))
    centres = origin + (cells + 0.5) * resolution_m
    near = np.linalg.norm(centres - np.repeat(points_m, len(offsets), axis=0), axis=1) <= sweep_m
    inside = near & np.all((cells >= 0) & (cells < shape), axis=1)
    cells, along = cells[inside], along[inside]
    if not len(cells):
        return cells.reshape(0, 3), along
    flat = np.ravel_multi_index(cells.T, tuple(shape))
    order = np.argsort(along, kind="stable")
    _, first = np.unique(flat[order], return_index=True)
    keep = order[first]
    return cells[keep], along[keep]


def blind_cells(path_m: np.ndarray, yaw0_deg: float, known: np.ndarray, occupied: np.ndarray, origin_m,
                resolution_m: float, camera: Camera, sweep_m: float, lead_m: float, yaw_ahead_m: float,
                horizon_m: float, frames=()) -> np.ndarray:
    """The unknown cells (indices, (K, 3)) within `sweep_m` of the first `horizon_m` of
    `path_m` that the camera will not have looked at when the body gets there: no pose
    on the path at least `lead_m` (the stopping distance) before the body reaches the
    cell has it in view, and none of `frames` (recent depth frames) saw it clear.

    Cells the body reaches within `lead_m` of the start are not: the vehicle is committed
    to them already (it slows down into what it has not seen, `Flight._runway_rate`), and
    a plan cannot be made to look at them in time."""
    path_m = np.asarray(path_m, dtype=float)
    if len(path_m) < 2 or known.ndim != 3:
        return np.zeros((0, 3), dtype=np.int64)
    points, s = resample(path_m, resolution_m, horizon_m)
    cells, first_s = sweep_cells(points, s, known.shape, origin_m, resolution_m, sweep_m)
    if not len(cells):
        return cells
    idx = tuple(cells.T)
    centres = np.asarray(origin_m, dtype=float) + (cells + 0.5) * resolution_m
    candidate = ~known[idx] & ~occupied[idx] & (first_s >= lead_m) \
        & (np.linalg.norm(centres - path_m[0], axis=1) > sweep_m)
    cells, first_s, centres = cells[candidate], first_s[candidate], centres[candidate]
    if not len(cells):
        return cells
    seen = np.zeros(len(cells), dtype=bool)
    for frame in frames:
        seen |= seen_clear(frame, centres)
    stride = max(int(round(POSE_STEP_M / resolution_m)), 1)
    yaws = path_yaws_rad(path_m, s, points, math.radians(yaw0_deg), yaw_ahead_m)
    eyes, eye_s, eye_yaws = points[::stride], s[::stride], yaws[::stride]
    open_cells = np.flatnonzero(~seen)
    if len(open_cells):
        early = eye_s[:, None] <= first_s[open_cells][None, :] - lead_m
        looked = (camera.in_view(eyes, eye_yaws, centres[open_cells]) & early).any(axis=0)
        seen[open_cells[looked]] = True
    return cells[~seen]


def blind_zone_cost(cells: np.ndarray, shape, origin_m, resolution_m: float, zone_m: float, cost_per_m: float,
                    ramp_m: float, start_m=None) -> np.ndarray | None:
    """Extra cost per metre (float32, `shape`) for a robot's centre within `zone_m` of a
    blind cell: `cost_per_m` from `ramp_m` inside the zone's edge on, graded to zero at the
    edge (like the risk zone's, so that post-processing, which may not take a path deeper
    than it was, keeps it out). None with no cells or no cost.

    Free at `start_m`: blind cells whose zone would cover it are left out. A plan leaves
    where the vehicle is, and a planner that takes the cost as a hard limit first
    (`planners.base`) would drop all of it for a start inside it."""
    if not len(cells) or cost_per_m <= 0 or zone_m <= 0:
        return None
    cells = np.asarray(cells, dtype=np.int64)
    if start_m is not None:
        centres = np.asarray(origin_m, dtype=float) + (cells + 0.5) * resolution_m
        cells = cells[np.linalg.norm(centres - np.asarray(start_m, dtype=float), axis=1) > zone_m + resolution_m]
        if not len(cells):
            return None
    shape = tuple(int(n) for n in shape)
    offsets = _ball_offsets(zone_m / resolution_m)
    depth_m = zone_m - np.linalg.norm(offsets, axis=1) * resolution_m
    keep = depth_m > 0
    offsets = offsets[keep]
    weight = (np.clip(depth_m[keep] / max(ramp_m, 1e-9), 0.0, 1.0) * cost_per_m).astype(np.float32)
    # Stamped in a window padded by the zone, so that no offset leaves it: per offset, one
    # gather and scatter over all cells (np.maximum.at over cells x offsets took 0.1-0.3 s
    # for 1,000-3,000 cells in a flight; this takes a tenth of that).
    reach = int(np.abs(offsets).max()) if len(offsets) else 0
    lo = cells.min(axis=0) - reach
    size = cells.max(axis=0) + reach + 1 - lo
    window = np.zeros(tuple(size), dtype=np.float32)
    flat_window = window.reshape(-1)
    at = np.ravel_multi_index((cells - lo).T, tuple(size))
    deltas = np.ravel_multi_index((offsets + reach).T, tuple(size)) - np.ravel_multi_index((reach,) * 3, tuple(size))
    for delta, w in zip(deltas, weight):
        idx = at + delta
        flat_window[idx] = np.maximum(flat_window[idx], w)
    cost = np.zeros(shape, dtype=np.float32)
    g_lo, g_hi = np.maximum(lo, 0), np.minimum(lo + size, shape)
    if np.all(g_hi > g_lo):
        cost[tuple(slice(a, b) for a, b in zip(g_lo, g_hi))] = window[tuple(slice(a - l, b - l) for a, b, l in zip(g_lo, g_hi, lo))]
    return cost


def blind_climb_mask(unseen: np.ndarray, start_cell, top_cells: int, near_cells: float) -> np.ndarray:
    """Robot-centre cells (bool, `unseen`'s shape) where the body's top would rise into
    space that nobody has seen: within `near_cells` (horizontally) of `start_cell`, above
    its layer, and with the cell `top_cells` above the centre `unseen` (unknown to the map
    and seen clear by no recent frame). Cells above the grid count as seen: the area's
    ceiling is an obstacle of its own.

    Why: a forward camera with a +-29 degree view cannot see what is just above the body:
    0.45 m above it, nothing nearer than 0.8 m ahead. A plan that climbs steeply near where
    the vehicle is raises its top into space the camera never looked at, and on PX4 it hit
    the underside of blocks hanging there (indoor-unstructured-3d and generated ledges, 3
    flights). Space within the camera's view from where the vehicle is, or seen earlier from
    afar, is known or seen clear: a climb there stays open. Level flight is never blocked.
    A mask on the centre (not an obstacle to inflate), so that the start stays open."""
    unseen = np.asarray(unseen, dtype=bool)
    top = np.zeros_like(unseen)
    k = int(max(top_cells, 0))
    if k < unseen.shape[2]:
        top[:, :, :unseen.shape[2] - k] = unseen[:, :, k:]
    sx, sy, sz = (int(v) for v in start_cell)
    x = np.arange(unseen.shape[0]) - sx
    y = np.arange(unseen.shape[1]) - sy
    near = np.hypot(x[:, None], y[None, :]) <= near_cells
    above = np.arange(unseen.shape[2]) > sz
    return top & near[:, :, None] & above[None, None, :]
