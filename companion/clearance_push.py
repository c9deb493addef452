"""Paths away from walls where there is room: a planned path pushed out to the clearance
the vehicle's tracking needs (pure).

A shortest path hugs whatever it passes at exactly the margin it was planned with, and a
flight's margin is set by its tightest gap (a door, the end of a wall): along a 2 m
corridor after a 1.7 m gap, A* ran 0.35 m beyond the robot radius from the wall with
2 m of room to spare, and a vehicle tracking like PX4 (error p95 0.3-0.7 m) hit it.
This moves each point away from the nearest obstacle until it is `want_m` from it, as an
elastic band does (Quinlan and Khatib 1993), with a little smoothing so that the path
stays a curve; in a gap narrower than twice `want_m` the pushes from both sides settle
in the middle. The ends stay where they are, tapering in over `taper_m`. The result is
kept only if nowhere is it nearer anything than the path it came from (or than `want_m`).
Hand-written: the planners' post-processing works on the inflated grid, which cannot say
how far beyond the inflation a point lies nor which way is away.
"""

from __future__ import annotations

import numpy as np

from companion.guard import Clearance
from planners.postprocess import resample

STEP_M = 0.08  # the most a point moves per iteration
ITERATIONS = 12
SMOOTHING = 0.2  # of each point's move toward its neighbours' mean, per iteration
CHECK_SPACING_M = 0.05


def push_clear(path: np.ndarray, clearance: Clearance, want_m: float, taper_m: float = 0.8,
               spacing_m: float = 0.2) -> np.ndarray:
    """`path` (N, 3) with its points pushed out to `want_m` from obstacles where there is
    room, or `path` itself if pushing would bring it nearer anything anywhere."""
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return path
    pts = resample(path, spacing_m)
    if len(pts) < 3:
        return path
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    weight = np.clip(along / taper_m, 0.0, 1.0) * np.clip((along[-1] - along) / taper_m, 0.0, 1.0)
    weight = weight[1:-1, None]
    if not weight.any():
        return path
    for _ in range(ITERATIONS):
        dist, away = clearance.with_directions(pts[1:-1])
        push = np.clip(want_m - dist, 0.0, STEP_M)[:, None] * away
        mean = 0.5 * (pts[:-2] + pts[2:])
        pts[1:-1] += weight * (push + SMOOTHING * (mean - pts[1:-1]))
    before = clearance(resample(path, CHECK_SPACING_M)).min()
    after = clearance(resample(pts, CHECK_SPACING_M)).min()
    if after < min(before, want_m) - 1e-3:
        return path
    return pts
