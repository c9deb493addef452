"""The last line of defence: the vehicle's actual position and where it would stop, against the map.

Plans keep a margin from what is mapped, but a vehicle that tracks its setpoints loosely
(PX4 SIH: 0.5-0.6 m p95 from a fixed setpoint) can still drift toward a wall. Every
decision tick the companion checks the vehicle's own course, from where it is along its
velocity for a short look-ahead; when that comes within the robot radius plus a margin of
an occupied voxel, it holds at a point pushed away from the obstacle and replans from
there. (The full stopping path, straight on, would trip in every turn near a wall: the
trajectory bends where the velocity does not yet.)
Pure: positions, velocities and voxel centres in, a verdict out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

# The autopilot answers a new hold point this late (PX4 SIH): a guard hold at 0.41 m/s toward
# a wall, pushed on by the braking distance alone (0.06 m), was overshot by 0.25 m, into it.
BRAKE_DELAY_S = 0.4
# ... and overshoots a hold point it flies to by about this much along the way it came (PX4
# SIH, above; Trilha's SITL with its PX4-calibrated response: 0.22 m past a hold 1.5 m back).
HOLD_OVERSHOOT_M = 0.25


@dataclass(frozen=True)
class GuardVerdict:
    clearance_m: float  # from the robot's centre to the nearest voxel's box, over the course checked
    escape_point_m: np.ndarray | None  # where to hold, when the guard trips; None when clear
    clearance_here_m: float = np.inf  # ... from where the vehicle is now, the course's first point


def course(position_m, velocity_m_s, lookahead_s: float, samples: int = 8) -> np.ndarray:
    """Points from `position_m` along `velocity_m_s` for `lookahead_s`."""
    p = np.asarray(position_m, dtype=float)
    return p + np.linspace(0.0, lookahead_s, samples)[:, None] * np.asarray(velocity_m_s, dtype=float)


def box_distances(points: np.ndarray, centres: np.ndarray, half_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per point, the distance to the nearest voxel box and the vector from that box's
    nearest point to the point (the way out)."""
    return _nearest_boxes(cKDTree(centres), centres, points, half_m)


def _nearest_boxes(tree, centres: np.ndarray, points: np.ndarray, half_m: float) -> tuple[np.ndarray, np.ndarray]:
    """`box_distances` with the centres' tree already built."""
    k = min(8, len(centres))
    _, idx = tree.query(points, k=k)
    idx = np.asarray(idx).reshape(len(points), k)
    gap = points[:, None, :] - centres[idx]
    outside = np.sign(gap) * np.maximum(np.abs(gap) - half_m, 0.0)
    d = np.linalg.norm(outside, axis=2)
    best = np.argmin(d, axis=1)
    rows = np.arange(len(points))
    return d[rows, best], outside[rows, best]


def bounds_centres(position_m, reach_m: float, bounds_min, bounds_max, resolution_m: float) -> np.ndarray:
    """Voxel centres just outside the operating area's faces (floor, ceiling, sides) within
    `reach_m` of `position_m`, laid so that their boxes end at the faces: the walls of the
    area as the guard sees any obstacle. (M, 3); none for faces out of reach."""
    p = np.asarray(position_m, dtype=float)
    lo, hi = np.asarray(bounds_min, dtype=float), np.asarray(bounds_max, dtype=float)
    res, half = float(resolution_m), float(resolution_m) / 2
    patches = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for face, outward in ((lo[axis], -1.0), (hi[axis], 1.0)):
            if abs(p[axis] - face) > reach_m:
                continue
            spans = []
            for a in others:  # the face's cells within reach, on the map's lattice
                first = lo[a] + half + res * np.floor((max(p[a] - reach_m, lo[a]) - lo[a]) / res)
                spans.append(np.arange(first, min(p[a] + reach_m, hi[a]) + 1e-9, res))
            if not all(len(v) for v in spans):
                continue
            u, v = np.meshgrid(*spans, indexing="ij")
            patch = np.empty((u.size, 3))
            patch[:, others[0]], patch[:, others[1]] = u.ravel(), v.ravel()
            patch[:, axis] = face + outward * half
            patches.append(patch)
    return np.vstack(patches) if patches else np.zeros((0, 3))


class Clearance:
    """Distances from points to the nearest of `centres`' voxel boxes and of the bounds' faces
    (a tree built once, for a whole path's worth of queries)."""

    def __init__(self, centres: np.ndarray, resolution_m: float, bounds_min, bounds_max):
        self.centres = np.asarray(centres, dtype=float).reshape(-1, 3)
        self.tree = cKDTree(self.centres) if len(self.centres) else None
        self.half = resolution_m / 2
        self.lo, self.hi = np.asarray(bounds_min, dtype=float), np.asarray(bounds_max, dtype=float)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        return self.with_directions(points)[0]

    def with_directions(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The distances, and per point the unit vector away from what is nearest (zero
        where a point is inside a box)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        n = len(pts)
        gaps = np.concatenate([pts - self.lo, self.hi - pts], axis=1)  # to the low faces, then the high
        face = np.argmin(gaps, axis=1)
        dist = gaps[np.arange(n), face]
        away = np.zeros((n, 3))
        away[np.arange(n), face % 3] = np.where(face < 3, 1.0, -1.0)
        if self.tree is not None:
            d_box, out_box = _nearest_boxes(self.tree, self.centres, pts, self.half)
            nearer = d_box < dist
            dist = np.where(nearer, d_box, dist)
            away[nearer] = out_box[nearer] / np.maximum(d_box[nearer], 1e-9)[:, None]
            away[nearer & (d_box <= 1e-9)] = 0.0
        return dist, away


def check(position_m, velocity_m_s, centres: np.ndarray, resolution_m: float, radius_m: float,
          trip_margin_m: float, hold_margin_m: float, lookahead_s: float, brake_m_s2: float = 1.5) -> GuardVerdict:
    """Trip when the course over `lookahead_s` comes within `radius_m + trip_margin_m` of a
    voxel (`centres`, boxes of `resolution_m`); the escape point is the vehicle's position
    pushed out to `radius_m + hold_margin_m` from what is near, and on by the distance it
    needs to stop (at `brake_m_s2`) from its speed toward it, at most 1 m in all: a hold
    point where it is would be overshot into what it was heading for."""
    if not len(centres):
        return GuardVerdict(np.inf, None)
    half = resolution_m / 2
    dist, _ = box_distances(course(position_m, velocity_m_s, lookahead_s), centres, half)
    clearance, here_m = float(dist.min()), float(dist[0])
    if clearance >= radius_m + trip_margin_m:
        return GuardVerdict(clearance, None, here_m)
    point = pushed_out(position_m, centres, resolution_m, radius_m + hold_margin_m, velocity_m_s=velocity_m_s,
                       brake_m_s2=brake_m_s2)
    return GuardVerdict(clearance, point, here_m)


def hold_reach_m(want_m: float, max_move_m: float = 1.0) -> float:
    """How far around the vehicle `pushed_out` must see what is mapped: a hold may move
    `max_move_m`, is overshot by `HOLD_OVERSHOOT_M`, and wants `want_m` of room there."""
    return max_move_m + HOLD_OVERSHOOT_M + want_m


def pushed_out(position_m, centres: np.ndarray, resolution_m: float, want_m: float, max_move_m: float = 1.0,
               velocity_m_s=None, brake_m_s2: float = 1.5) -> np.ndarray:
    """`position_m` pushed out to `want_m` from the voxels (`centres`, boxes of
    `resolution_m`) near it, and on by the distance needed to stop (at `brake_m_s2`, after
    `BRAKE_DELAY_S`) from `velocity_m_s` toward them, at most `max_move_m` in all; where it
    is when that has no more room: a hold point. `centres` must cover `max_move_m` plus
    `HOLD_OVERSHOOT_M` plus `want_m` around `position_m` (`hold_reach_m`)."""
    here = np.asarray(position_m, dtype=float)
    if not len(centres):
        return here.copy()
    half = resolution_m / 2
    point = here.copy()
    candidates = [here.copy()]
    for _ in range(6):  # push away from the nearest box, then from whatever is nearest after that
        d, out = box_distances(point[None, :], centres, half)
        if d[0] >= want_m:
            break
        away = out[0] / d[0] if d[0] > 1e-6 else np.array([0.0, 0.0, 1.0])
        point = point + away * (want_m - d[0] + 0.02)
        candidates.append(point.copy())
    d, out = box_distances(point[None, :], centres, half)
    if d[0] > 1e-6 and velocity_m_s is not None:
        away = out[0] / d[0]
        closing = max(0.0, -float(np.asarray(velocity_m_s, dtype=float) @ away))
        candidates.append(point + away * (closing * BRAKE_DELAY_S + closing ** 2 / (2 * brake_m_s2)))
    candidates = np.array([here + (c - here) / max(1.0, float(np.linalg.norm(c - here)) / max_move_m)
                           for c in candidates])
    # The one with the most room, up to what is wanted (later ones, pushed further, win ties):
    # a push away from one wall must not end at another (measured: a hold 0.29 m from a side
    # of the area, pushed there from an obstacle across a narrow gap). The room counts where
    # the vehicle overshoots the hold, along its way there: a hold pushed 1 m back for the
    # braking, 0.49 m from a trunk behind it, was overshot by 0.22 m into that trunk
    # (generated forest, Trilha's SITL with its PX4-calibrated response, at 3185e39).
    moves = candidates - here
    lengths = np.linalg.norm(moves, axis=1)
    past = candidates + moves / np.maximum(lengths, 1e-9)[:, None] * np.minimum(lengths, HOLD_OVERSHOOT_M)[:, None]
    room = box_distances(np.vstack([candidates, past]), centres, half)[0]
    room = np.minimum(np.minimum(room[:len(candidates)], room[len(candidates):]), want_m)
    best = int(len(room) - 1 - np.argmax(room[::-1]))
    return candidates[best]
