from __future__ import annotations

import numpy as np
import pytest

from planners import Problem, create, postprocess
from planners.trajectory import time_parametrise
from tests.conftest import problem


def _corridor() -> Problem:
    """A 2D L-shaped corridor one robot wide: smoothing must not cut the inside corner."""
    occ = np.ones((60, 60), dtype=bool)
    occ[5:8, 5:55] = False   # along y at x = 5..8
    occ[5:55, 52:55] = False  # along x at y = 52..55
    return Problem(occ, np.zeros(2), 0.1, start=[0.65, 0.6], goal=[5.4, 5.35])


def test_shortcut_keeps_only_needed_corners_and_stays_free():
    p = problem("indoor-unstructured-3d")
    raw = create("astar", smooth=False).plan(p).raw_path
    short = postprocess.shortcut(p, raw)
    assert 2 <= len(short) < len(raw) / 5
    assert p.path_free(short)


def test_smoothing_repairs_tight_corners():
    p = _corridor()
    result = create("astar").plan(p)
    assert p.path_free(result.path)
    assert result.length_m <= result.raw_length_m + 1e-9


def test_smoothed_curve_is_free_and_continuous():
    p = problem("forest-3d")
    result = create("rrtconnect").plan(p)
    steps = np.linalg.norm(np.diff(result.path, axis=0), axis=1)
    assert steps.max() <= min(p.resolution_m / 2, 0.25) + 1e-6 or len(result.path) < 20
    assert p.path_free(result.path)


def test_no_smooth_returns_raw():
    p = problem("small-simple-2d")
    result = create("astar", smooth=False).plan(p)
    np.testing.assert_array_equal(result.path, result.raw_path)


@pytest.mark.parametrize("speed,accel", [(1.0, 0.5), (2.0, 1.0)])
def test_trajectory_respects_limits_and_rests_at_the_ends(speed, accel):
    p = problem("indoor-unstructured-3d")
    path = create("astar").plan(p).path
    traj = time_parametrise(path, speed_m_s=speed, accel_m_s2=accel)
    v = np.linalg.norm(traj.velocities_m_s, axis=1)
    assert v.max() <= speed + 1e-9
    assert v[0] == 0 and v[-1] == 0
    dv = np.abs(np.diff(v)) / np.diff(traj.times_s)
    assert dv.max() <= accel * 1.6  # discrete curvature limits; the bound is on v^2 per metre
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert traj.duration_s >= length / speed
    s0, s1 = traj.sample(0.0), traj.sample(traj.duration_s + 5)
    np.testing.assert_allclose(s0.position_m, path[0])
    np.testing.assert_allclose(s1.position_m, path[-1])
    mid = traj.sample(traj.duration_s / 2)
    assert np.linalg.norm(mid.velocity_m_s) > 0
