"""Path post-processing shared by every planner (as in OMPL, kept out of the planners).

1. Curve minimisation (the dissertation's Alg. 12): line-of-sight shortcutting.
2. Tightening: partial shortcuts between points anywhere on the path pull it taut, so a
   sampled path does not keep its random detours (a climb far above a wall, which the
   vehicle then flies blind: the camera sees only +-29 deg up and down).
3. B-spline smoothing (Sec. 5.9): the kept points become control points of a clamped
   cubic B-spline whose corners are rounded within `corner_radius_m`; the curve is
   checked against the grid. A taut path touches obstacles on the inside of its turns,
   where rounding cuts: a corner whose curve cuts an obstacle is first moved out of the
   turn by as much as its rounding cuts back in (as far as its legs stay free), and only
   then tightened, down to sharp, until the curve is free; the shortcut polyline (always
   free) is the last resort. Runs of cell-sized legs are merged into one corner first.
   Of the curve that keeps to the taut path and the one with corners moved out, the one
   quicker to fly is kept (measured on recorded flight plans: the time lost to turns,
   beyond starting and stopping, roughly halved).
With a risk layer, neither step goes deeper into the risk zone than the path it
replaces: the zone is entered only where the planner had to.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline

from planners import kernels
from planners.problem import Problem
from planners.trajectory import time_parametrise

DEFAULT_CORNER_RADIUS_M = 1.0
TIGHTEN_ATTEMPTS = 400  # ~1 ms on a 25 m path; stops early after 100 failures in a row
_MAX_REPAIRS = 12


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


def _segment_risks(problem: Problem, points: np.ndarray) -> np.ndarray:
    """Per segment of the polyline `points`: -1 where blocked, else the largest risk cost it touches."""
    return kernels.segment_risks(problem.grid3, problem.risk3, problem.has_risk, problem.to_cells3(points))


def _merge_short_legs(problem: Problem, wps: np.ndarray, min_leg_m: float) -> np.ndarray:
    """`wps` with each run of corners joined by legs shorter than `min_leg_m` (the cell
    steps tightening leaves along an obstacle's edge) replaced by one corner where the
    legs either side of the run meet, where those legs stay free, no deeper into the
    risk zone and at most a cell longer. A run of short legs caps every rounding at a
    fraction of them: it was flown at half speed (0.12 m radius, measured)."""
    pts = [p for p in np.asarray(wps, dtype=float)]
    i = 1
    while i < len(pts) - 2:
        j = i
        while j + 1 < len(pts) - 1 and np.linalg.norm(pts[j + 1] - pts[j]) < min_leg_m:
            j += 1
        if j == i:  # the leg after corner i is long: nothing to merge here
            i += 1
            continue
        before, after = pts[i - 1], pts[j + 1]
        d1, d2 = pts[i] - before, after - pts[j]
        # the closest points of the lines before + s d1 and pts[j] + t d2
        m = np.array([[d1 @ d1, -(d1 @ d2)], [d1 @ d2, -(d2 @ d2)]])
        rhs = np.array([(pts[j] - before) @ d1, (pts[j] - before) @ d2])
        if abs(np.linalg.det(m)) < 1e-12:
            apex = 0.5 * (pts[i] + pts[j])
        else:
            s_, t_ = np.linalg.solve(m, rhs)
            apex = 0.5 * (before + s_ * d1 + pts[j] + t_ * d2)
            if s_ < 0 or t_ > 1:  # the legs meet behind their ends: no corner to merge into
                i = j + 1
                continue
        run = np.vstack(pts[i - 1:j + 2])
        old_risk = _segment_risks(problem, run)
        new_risk = _segment_risks(problem, np.vstack([before, apex, after]))
        longer_m = np.linalg.norm(apex - before) + np.linalg.norm(after - apex) \
            - np.linalg.norm(np.diff(run, axis=0), axis=1).sum()
        if (new_risk >= 0).all() and new_risk.max() <= max(old_risk.max(), 0.0) + 1e-6 \
                and longer_m <= problem.resolution_m:
            pts[i:j + 1] = [apex]
        i += 1
    return np.array(pts)


def _rounding_cut(c: float, a: np.ndarray, b: np.ndarray) -> float:
    """How far the B-spline of `_control_polygon` passes inside a corner rounded over
    `c` either side, from unit legs `a` (in) and `b` (out): (P0 + 4 P1 + P2) / 6 lies
    c |b - a| / 6 off the vertex, where the corner's control points are its own."""
    return c * float(np.linalg.norm(b - a)) / 6.0


def _clear_corners(problem: Problem, wps: np.ndarray, moved: np.ndarray, radii: np.ndarray, leg_limit: np.ndarray,
                   corners) -> bool:
    """Move each of `corners` (indices into `wps`) out of its turn, in `moved`, by the cut
    of its rounding, at the largest of its radius, halved down to a cell, whose moved
    corner keeps both legs (to its neighbours in `moved`) free and within `leg_limit`
    (the risk each leg may take); `radii` gets that radius. False if none moved.

    Why by hand: no library smoother knows a grid's inflation. A taut path touches the
    obstacle on the inside of each turn, just where rounding cuts; a corner moved out
    by the cut is rounded at its radius instead of being tightened to a sharp one."""
    any_moved = False
    for i in corners:
        prev_seg, next_seg = wps[i] - moved[i - 1], moved[i + 1] - wps[i]
        lp, ln = float(np.linalg.norm(prev_seg)), float(np.linalg.norm(next_seg))
        if lp < 1e-9 or ln < 1e-9:
            continue
        a, b = prev_seg / lp, next_seg / ln
        turn = b - a
        if np.linalg.norm(turn) < 1e-6:
            continue
        outward = -turn / np.linalg.norm(turn)
        r = float(radii[i])
        while r >= problem.resolution_m:
            c = min(r, 0.45 * lp, 0.45 * ln)
            corner = wps[i] + outward * _rounding_cut(c, a, b)
            legs = np.vstack([moved[i - 1], corner, moved[i + 1]])
            legs_risk = _segment_risks(problem, legs)
            if (legs_risk >= 0).all() and (legs_risk <= leg_limit[i - 1:i + 1] + 1e-6).all():
                moved[i], radii[i], any_moved = corner, r, True
                break
            r *= 0.5
    return any_moved


def _evaluate_bspline(ctrl: np.ndarray, samples: int) -> np.ndarray:
    n = len(ctrl)
    k = min(3, n - 1)
    interior = np.linspace(0.0, 1.0, n - k + 1)[1:-1]
    knots = np.concatenate([np.zeros(k + 1), interior, np.ones(k + 1)])
    spline = BSpline(knots, ctrl, k)
    return spline(np.linspace(0.0, 1.0, samples))


def _rounded_curve(waypoints: np.ndarray, radii: np.ndarray, spacing_m: float) -> np.ndarray:
    """The B-spline through `waypoints` with corners rounded over `radii`, sampled every
    `spacing_m`. A corner of radius 0 is kept sharp: the curve is split there, each piece
    a clamped B-spline ending on it, so no sample chord cuts across it."""
    sharp = [0, *np.flatnonzero(radii[1:-1] <= 0) + 1, len(waypoints) - 1]
    pieces = []
    for i, j in zip(sharp[:-1], sharp[1:]):
        ctrl = _control_polygon(waypoints[i:j + 1], radii[i:j + 1])
        piece = resample(_evaluate_bspline(ctrl, samples=max(40 * len(ctrl), 200)), spacing_m)
        piece[0], piece[-1] = waypoints[i], waypoints[j]
        pieces.append(piece if not pieces else piece[1:])
    return np.vstack(pieces)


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


# The choice between a curve that keeps to the taut path and one that moves its corners
# out of the way is judged by the time to fly it, at the companion's default cruise
# speed and accelerations: a wider, longer turn is only better if it is quicker.
JUDGE_SPEED_M_S, JUDGE_ACCEL_M_S2 = 1.0, 1.5


def smooth(
    problem: Problem,
    waypoints: np.ndarray,
    corner_radius_m: float = DEFAULT_CORNER_RADIUS_M,
    spacing_m: float | None = None,
) -> np.ndarray:
    """A collision-free smooth curve through the ends of `waypoints`, densely sampled.

    `waypoints` must itself be a free polyline (the shortcut output). Two curves are made,
    one keeping to it and one with its corners moved out of the way (runs of short legs
    merged), and the one that is quicker to fly is kept. Returns points spaced by
    `spacing_m` (default: half a cell, at most 0.25 m).
    """
    wps = np.asarray(waypoints, dtype=float)
    spacing = spacing_m or min(problem.resolution_m / 2, 0.25)
    if len(wps) <= 2:
        return resample(wps, spacing)
    kept, repaired = _rounded_free(problem, wps, corner_radius_m, spacing, move_corners=False)
    merged = _merge_short_legs(problem, wps, 2.5 * problem.resolution_m)
    if kept is not None and not repaired and len(merged) == len(wps):
        return kept  # no corner cut anything and nothing merged: moving corners would change nothing
    moved, _ = _rounded_free(problem, merged, corner_radius_m, spacing, move_corners=True)
    curves = [c for c in (kept, moved) if c is not None]
    if not curves:
        return wps.copy()  # the shortcut polyline: free by construction
    return min(curves, key=lambda c: time_parametrise(c, JUDGE_SPEED_M_S, JUDGE_ACCEL_M_S2, JUDGE_ACCEL_M_S2).duration_s)


def _rounded_free(problem: Problem, wps: np.ndarray, corner_radius_m: float, spacing: float,
                  move_corners: bool) -> tuple[np.ndarray | None, bool]:
    """The rounded curve of the free polyline `wps`, repaired until it is free and no
    deeper in the risk zone than the polyline (None if the repairs run out), and whether
    it needed repairs."""
    radii = np.full(len(wps), float(corner_radius_m))
    # Risk the polyline takes on each side of each corner: the curve may not exceed it.
    leg_risk = np.maximum(_segment_risks(problem, wps), 0.0)
    corner_risk = np.maximum(np.concatenate([[leg_risk[0]], leg_risk]), np.concatenate([leg_risk, [leg_risk[-1]]]))
    moved = wps.copy()
    cleared = np.full(len(wps), not move_corners)  # corners already moved out (or not to be)
    for attempt in range(_MAX_REPAIRS):
        curve = _rounded_curve(moved, radii, spacing)
        seg_risk = _segment_risks(problem, curve)
        mid = 0.5 * (curve[:-1] + curve[1:])
        nearest = np.argmin(np.linalg.norm(mid[:, None, :] - moved[None, :, :], axis=2), axis=1)
        bad = (seg_risk < 0) | (seg_risk > corner_risk[nearest] + 1e-6)
        if not bad.any():
            return curve, attempt > 0
        # The corners nearest to where the curve went wrong: move them out of their turns
        # (once each), else tighten them, down to sharp; where one is sharp already, the
        # curve there is its neighbours' doing: tighten them.
        corners = np.unique(np.clip(nearest[bad], 1, len(wps) - 2))
        fresh = corners[~cleared[corners]]
        cleared[fresh] = True
        if len(fresh) and _clear_corners(problem, wps, moved, radii, leg_risk, fresh):
            continue
        pinned = corners[radii[corners] == 0]
        corners = np.unique(np.clip(np.concatenate([corners, pinned - 1, pinned + 1]), 1, len(wps) - 2))
        radii[corners] *= 0.4
        radii[radii < problem.resolution_m / 2] = 0.0
    return None, True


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
    new_risk = _segment_risks(problem, curve)
    old_risk = _segment_risks(problem, np.vstack([pts[:j + 1], rejoin]))
    if (new_risk < 0).any() or new_risk.max() > max(old_risk.max(), 0.0) + 1e-6:
        return pts.copy()
    rest = pts[j + 1:]
    if np.linalg.norm(rest[0] - rejoin) < 1e-9:
        rest = rest[1:]
    return np.vstack([curve, rest])
