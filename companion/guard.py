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


@dataclass(frozen=True)
class GuardVerdict:
    clearance_m: float  # from the robot's centre to the nearest voxel's box, over the course checked
    escape_point_m: np.ndarray | None  # where to hold, when the guard trips; None when clear


def course(position_m, velocity_m_s, lookahead_s: float, samples: int = 8) -> np.ndarray:
    """Points from `position_m` along `velocity_m_s` for `lookahead_s`."""
    p = np.asarray(position_m, dtype=float)
    return p + np.linspace(0.0, lookahead_s, samples)[:, None] * np.asarray(velocity_m_s, dtype=float)


def box_distances(points: np.ndarray, centres: np.ndarray, half_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per point, the distance to the nearest voxel box and the vector from that box's
    nearest point to the point (the way out)."""
    tree = cKDTree(centres)
    k = min(8, len(centres))
    _, idx = tree.query(points, k=k)
    idx = np.asarray(idx).reshape(len(points), k)
    gap = points[:, None, :] - centres[idx]
    outside = np.sign(gap) * np.maximum(np.abs(gap) - half_m, 0.0)
    d = np.linalg.norm(outside, axis=2)
    best = np.argmin(d, axis=1)
    rows = np.arange(len(points))
    return d[rows, best], outside[rows, best]


def check(position_m, velocity_m_s, centres: np.ndarray, resolution_m: float, radius_m: float,
          trip_margin_m: float, hold_margin_m: float, lookahead_s: float) -> GuardVerdict:
    """Trip when the course over `lookahead_s` comes within `radius_m + trip_margin_m` of a
    voxel (`centres`, boxes of `resolution_m`); the escape point is the vehicle's position
    pushed out to `radius_m + hold_margin_m` from what is near (at most 1 m)."""
    if not len(centres):
        return GuardVerdict(np.inf, None)
    half = resolution_m / 2
    dist, _ = box_distances(course(position_m, velocity_m_s, lookahead_s), centres, half)
    clearance = float(dist.min())
    if clearance >= radius_m + trip_margin_m:
        return GuardVerdict(clearance, None)
    point = np.asarray(position_m, dtype=float).copy()
    want = radius_m + hold_margin_m
    for _ in range(6):  # push away from the nearest box, then from whatever is nearest after that
        d, out = box_distances(point[None, :], centres, half)
        if d[0] >= want:
            break
        away = out[0] / d[0] if d[0] > 1e-6 else np.array([0.0, 0.0, 1.0])
        point = point + away * (want - d[0] + 0.02)
    shift = point - np.asarray(position_m, dtype=float)
    if np.linalg.norm(shift) > 1.0:
        point = np.asarray(position_m, dtype=float) + shift / np.linalg.norm(shift)
    return GuardVerdict(clearance, point)
