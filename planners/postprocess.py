"""Path post-processing shared by every planner (as in OMPL, kept out of the planners).

1. Curve minimisation (the dissertation's Alg. 12): line-of-sight shortcutting.
2. Tightening: partial shortcuts between points anywhere on the path pull it taut, so a
   sampled path does not keep its random detours (a climb far above a wall, which the
   vehicle then flies blind: the camera sees only +-29 deg up and down).
3. B-spline smoothing (Sec. 5.9): the kept points become control points of a clamped
   cubic B-spline whose corners are rounded within `corner_radius_m`; the curve is
   checked against the grid and corners that cut an obstacle are tightened until it is
   free, falling back to the shortcut polyline (always free) if needed.
With a risk layer, neither step goes deeper into the risk zone than the path it
replaces: the zone is entered only where the planner had to.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline

from planners import kernels
from planners.problem import Problem

DEFAULT_CORNER_RADIUS_M = 1.0
TIGHTEN_ATTEMPTS = 400  # ~1 ms on a 25 m path; stops early after 100 failures in a row
_MAX_REPAIRS = 10


def shortcut(problem: Problem, points: np.ndarray) -> np.ndarray:
    """Drop every point that line of sight makes unnecessary (Alg. 12)."""
    pts = np.asarray(points, dtype=float)
    if len(pts) <= 2:
        return pts.copy()
    keep = kernels.shortcut(problem.grid3, problem.risk3, problem.has_risk, problem.to_cells3(pts))
    return pts[keep]


def tighten(problem: Problem, points: np.ndarray, attempts: int = TIGHTEN_ATTEMPTS) -> np.ndarray:
    """The free polyline `points` pulled taut by seeded partial shortcuts, then shortcut again."""
    pts = np.asarray(points, dtype=float)
    if len(pts) <= 2:
        return pts.copy()
    cells = kernels.tighten(problem.grid3, problem.risk3, problem.has_risk, problem.to_cells3(pts),
                            attempts, max(attempts // 4, 1), int(problem.seed) & 0xFFFFFFFF)
    taut = problem.origin_m[: pts.shape[1]] + cells[:, : pts.shape[1]] * problem.resolution_m
    taut[0], taut[-1] = pts[0], pts[-1]
    return shortcut(problem, taut)


def _control_polygon(waypoints: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Waypoints with a point inserted before and after every interior corner."""
    ctrl = [waypoints[0]]
    for i in range(1, len(waypoints) - 1):
        prev_seg = waypoints[i] - waypoints[i - 1]
        next_seg = waypoints[i + 1] - waypoints[i]
        lp, ln = np.linalg.norm(prev_seg), np.linalg.norm(next_seg)
        c = min(radii[i], 0.45 * lp, 0.45 * ln)
        if c <= 1e-9:
            ctrl.append(waypoints[i])
            continue
        ctrl.append(waypoints[i] - prev_seg / lp * c)
        ctrl.append(waypoints[i])
        ctrl.append(waypoints[i] + next_seg / ln * c)
    ctrl.append(waypoints[-1])
    return np.array(ctrl)


def _evaluate_bspline(ctrl: np.ndarray, samples: int) -> np.ndarray:
    n = len(ctrl)
    k = min(3, n - 1)
    interior = np.linspace(0.0, 1.0, n - k + 1)[1:-1]
    knots = np.concatenate([np.zeros(k + 1), interior, np.ones(k + 1)])
    spline = BSpline(knots, ctrl, k)
    return spline(np.linspace(0.0, 1.0, samples))


def resample(points: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points at equal arc-length spacing along a polyline, endpoints kept exactly."""
    pts = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        return pts[:1].copy()
    n = max(int(np.ceil(total / spacing_m)), 1)
    targets = np.linspace(0.0, total, n + 1)
    return np.column_stack([np.interp(targets, s, pts[:, d]) for d in range(pts.shape[1])])


def smooth(
    problem: Problem,
    waypoints: np.ndarray,
    corner_radius_m: float = DEFAULT_CORNER_RADIUS_M,
    spacing_m: float | None = None,
) -> np.ndarray:
    """A collision-free smooth curve through the ends of `waypoints`, densely sampled.

    `waypoints` must itself be a free polyline (the shortcut output). Returns points spaced
    by `spacing_m` (default: half a cell, at most 0.25 m).
    """
    wps = np.asarray(waypoints, dtype=float)
    spacing = spacing_m or min(problem.resolution_m / 2, 0.25)
    if len(wps) <= 2:
        return resample(wps, spacing)
    radii = np.full(len(wps), float(corner_radius_m))
    grid, risk, use_risk = problem.grid3, problem.risk3, problem.has_risk
    # Risk the polyline takes on each side of each corner: the curve may not exceed it.
    leg_risk = np.maximum(kernels.segment_risks(grid, risk, use_risk, problem.to_cells3(wps)), 0.0)
    corner_risk = np.maximum(np.concatenate([[leg_risk[0]], leg_risk]), np.concatenate([leg_risk, [leg_risk[-1]]]))
    for _ in range(_MAX_REPAIRS):
        ctrl = _control_polygon(wps, radii)
        curve = _evaluate_bspline(ctrl, samples=max(40 * len(ctrl), 200))
        curve = resample(curve, spacing)
        curve[0], curve[-1] = wps[0], wps[-1]
        seg_risk = kernels.segment_risks(grid, risk, use_risk, problem.to_cells3(curve))
        mid = 0.5 * (curve[:-1] + curve[1:])
        nearest = np.argmin(np.linalg.norm(mid[:, None, :] - wps[None, :, :], axis=2), axis=1)
        bad = (seg_risk < 0) | (seg_risk > corner_risk[nearest] + 1e-6)
        if not bad.any():
            return curve
        # Tighten every interior corner nearest to where the curve went wrong.
        corners = np.unique(np.clip(nearest[bad], 1, len(wps) - 2))
        radii[corners] *= 0.4
    return wps.copy()  # the shortcut polyline: free by construction


def refine(problem: Problem, raw_path: np.ndarray, corner_radius_m: float = DEFAULT_CORNER_RADIUS_M) -> np.ndarray:
    """Shortcut, tighten, smooth: the default post-processing of every planner's raw path."""
    return smooth(problem, tighten(problem, shortcut(problem, raw_path)), corner_radius_m)


def blend_start(problem: Problem, path: np.ndarray, heading, blend_m: float = 1.0,
                spacing_m: float | None = None) -> np.ndarray:
    """`path` with its first `blend_m` replaced by a curve that leaves `path[0]` along
    `heading` and rejoins the path tangentially there (a cubic Bézier).

    For a replan spliced into a moving flight: a new path that starts in another
    direction than the vehicle flies is a velocity jump, which the autopilot overshoots
    (up to 0.3 m off the new path, measured). The path comes back unchanged when the curve
    would not be free, would go deeper into the risk zone than the part it replaces, or
    would need a U-turn (the heading more than 90 degrees off the path), or when the path
    is shorter than twice `blend_m`.
    """
    pts = np.asarray(path, dtype=float)
    dims = pts.shape[1]
    h = np.asarray(heading, dtype=float).reshape(-1)[:dims]
    if len(pts) < 2 or np.linalg.norm(h) < 1e-9 or blend_m <= 0:
        return pts.copy()
    h = h / np.linalg.norm(h)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 2 * blend_m:
        return pts.copy()
    j = int(np.searchsorted(s, blend_m, side="right") - 1)  # the segment where the blend rejoins
    rejoin = pts[j] + (pts[j + 1] - pts[j]) * ((blend_m - s[j]) / seg[j])
    tangent = (pts[j + 1] - pts[j]) / seg[j]
    first = (pts[1] - pts[0]) / max(seg[0], 1e-12)
    if h @ tangent <= 0 or h @ first <= 0:
        return pts.copy()
    chord = float(np.linalg.norm(rejoin - pts[0]))
    c1, c2 = pts[0] + h * chord / 3, rejoin - tangent * chord / 3
    u = np.linspace(0.0, 1.0, max(int(np.ceil(blend_m / (spacing_m or min(problem.resolution_m / 2, 0.25)))), 4) + 1)
    u = u[:, None]
    curve = (1 - u) ** 3 * pts[0] + 3 * u * (1 - u) ** 2 * c1 + 3 * u ** 2 * (1 - u) * c2 + u ** 3 * rejoin
    grid, risk, use_risk = problem.grid3, problem.risk3, problem.has_risk
    new_risk = kernels.segment_risks(grid, risk, use_risk, problem.to_cells3(curve))
    old_risk = kernels.segment_risks(grid, risk, use_risk, problem.to_cells3(np.vstack([pts[:j + 1], rejoin])))
    if (new_risk < 0).any() or new_risk.max() > max(old_risk.max(), 0.0) + 1e-6:
        return pts.copy()
    rest = pts[j + 1:]
    if np.linalg.norm(rest[0] - rejoin) < 1e-9:
        rest = rest[1:]
    return np.vstack([curve, rest])
