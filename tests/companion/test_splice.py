"""Replans spliced into a moving flight: no turn on the spot at speed."""

from __future__ import annotations

import numpy as np

from planners.trajectory import time_parametrise
from tests.companion.test_failsafes import make_flight


def test_a_replan_that_turns_back_first_stops_along_the_old_trajectory():
    """The vehicle flies west at 1 m/s; the goal is east. The new path must not reverse
    at speed (a 2 m/s velocity jump): it runs out its stopping distance, comes back, goes."""
    f, _ = make_flight()
    f.trajectory = time_parametrise(np.array([[6.0, 2.0, 1.0], [1.0, 2.0, 1.0]]), speed_m_s=1.0)
    t = 2.0
    at = f.trajectory.sample(t)
    speed = float(np.linalg.norm(at.velocity_m_s))
    assert speed > 0.9 and at.velocity_m_s[0] < 0
    runout = f._runout(t, speed)
    stop_m = np.linalg.norm(np.diff(runout, axis=0), axis=1).sum()
    assert stop_m >= speed ** 2 / (2 * f.config.accel_m_s2)
    path = f._plan_sync(at.position_m, "astar", heading=at.velocity_m_s, runout=runout)
    k = len(runout)
    np.testing.assert_allclose(path[:k], runout)
    np.testing.assert_allclose(path[2 * k - 2], at.position_m)
    np.testing.assert_allclose(path[-1], [9.0, 1.0, 1.0])
    c = f.config
    traj = time_parametrise(path, speed_m_s=c.speed_m_s, accel_m_s2=c.accel_m_s2,
                            lateral_accel_m_s2=c.lateral_accel_m_s2, start_speed_m_s=speed)
    turn = np.argmin(np.linalg.norm(traj.positions_m - runout[-1], axis=1))
    back = turn + np.argmin(np.linalg.norm(traj.positions_m[turn:] - at.position_m, axis=1))
    assert np.linalg.norm(traj.velocities_m_s[turn]) < 1e-9  # stopped where the runout ends
    jumps = np.linalg.norm(np.diff(traj.velocities_m_s[:back], axis=0), axis=1) / np.diff(traj.times_s[:back])
    assert jumps.max() <= c.accel_m_s2 + 1e-6, "stops and comes back within the vehicle's acceleration"


def test_a_replan_ahead_bends_in_from_the_heading_without_a_runout():
    f, _ = make_flight()
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [4.0, 4.0, 1.0]]), speed_m_s=1.0)
    at = f.trajectory.sample(2.0)
    path = f._plan_sync(at.position_m, "astar", heading=at.velocity_m_s,
                        runout=f._runout(2.0, float(np.linalg.norm(at.velocity_m_s))))
    first = (path[1] - path[0]) / np.linalg.norm(path[1] - path[0])
    assert first @ (at.velocity_m_s / np.linalg.norm(at.velocity_m_s)) > 0.95  # leaves along the heading
    progress = np.linalg.norm(path - at.position_m, axis=1)
    assert progress[1:6].min() > 0, "no runout: it never comes back to the start"
    np.testing.assert_allclose(path[-1], [9.0, 1.0, 1.0])
