"""Replans spliced into a moving flight: no turn on the spot at speed."""

from __future__ import annotations

import numpy as np

from planners.trajectory import time_parametrise
from tests.companion.test_failsafes import frames_seen, make_flight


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
    planned = f._plan_sync(at.position_m, "astar", heading=at.velocity_m_s, runout=runout)
    path, k = planned.path, len(runout)
    np.testing.assert_allclose(path[:k], runout)
    assert planned.turn_back_points == 2 * k - 2
    np.testing.assert_allclose(path[planned.turn_back_points], at.position_m)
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
    planned = f._plan_sync(at.position_m, "astar", heading=at.velocity_m_s,
                           runout=f._runout(2.0, float(np.linalg.norm(at.velocity_m_s))))
    path = planned.path
    assert planned.turn_back_points == 0
    first = (path[1] - path[0]) / np.linalg.norm(path[1] - path[0])
    assert first @ (at.velocity_m_s / np.linalg.norm(at.velocity_m_s)) > 0.95  # leaves along the heading
    progress = np.linalg.norm(path - at.position_m, axis=1)
    assert progress[1:6].min() > 0, "no runout: it never comes back to the start"
    np.testing.assert_allclose(path[-1], [9.0, 1.0, 1.0])


def test_the_path_ahead_check_measures_to_voxel_boxes_as_the_planner_inflates():
    """A fresh plan may pass a voxel at just over the planning radius from its box; the
    check must not call that blocked (it did with centre distances: replan storms)."""
    f, _ = make_flight(tracking_margin_m=0.0)
    y = 2.07  # the path; voxel faces lie on multiples of the 0.1 m resolution
    f.trajectory = time_parametrise(np.array([[1.0, y, 1.5], [5.0, y, 1.5]]), speed_m_s=1.0)
    f.trajectory_t0 = f.clock.now()
    res, r = f.map.resolution_m, f.config.robot_radius_m
    voxel_centre = np.array([3.05, 2.45, 1.55])  # its box spans y 2.4-2.5: r + 0.03 from the path
    gap, centre_distance = 2.4 - y, voxel_centre[1] - y
    assert r < gap and centre_distance <= r + res * np.sqrt(3) / 2  # the old check flagged this
    f.map.add_prior([voxel_centre])
    assert f._blocked_ahead_m() is None
    f.map.add_prior([[3.05, y + r - 0.05, 1.55]])  # now one within the radius
    assert 1.5 < f._blocked_ahead_m() < 2.1  # where the path first comes within the radius of it


def _tick(f, until_s):
    out = None
    while f.clock.t < until_s - 1e-9:
        f.clock.t += 0.05
        out = f._setpoint()
    return out


def test_the_vehicle_slows_into_space_it_has_not_seen_and_resumes_when_it_has():
    f, _ = make_flight(unseen_speed_share=0.3)
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]]), speed_m_s=1.0)
    f.clock.t = 3.0  # cruising at 1 m/s
    frames_seen(f, 1e9)
    here = f.trajectory.sample(3.0).position_m
    f.map.insert_points(np.array([[9.5, 1.0, 1.0]]), here, max_range_m=0.3)  # seen free 0.3 m ahead
    _, v_blind, _ = _tick(f, 4.0)
    assert 0.29 < np.linalg.norm(v_blind) < 0.31  # the floor: it cannot stop within 0.3 m at 1 m/s
    f.map.insert_points(np.array([[9.5, 1.0, 1.0]]), f._setpoint()[0], max_range_m=4.0)  # now it has seen ahead
    _, v_next, _ = _tick(f, 4.05)
    assert np.linalg.norm(v_next) < 0.31 + 0.08  # speeds up within the acceleration limit
    _, v_seen, _ = _tick(f, 5.0)
    assert np.linalg.norm(v_seen) > 0.99


def test_with_some_space_seen_the_vehicle_flies_as_fast_as_stops_within_it():
    """v^2 / 2a + v * latency + spare = seen distance, the latency run at the speed flown."""
    from companion.flight import RUNWAY_LATENCY_S, RUNWAY_SPARE_M
    from mapping import UNKNOWN

    f, _ = make_flight(unseen_speed_share=0.1)
    a = f.config.accel_m_s2
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]]), speed_m_s=1.0)
    f.clock.t = 3.0
    frames_seen(f, 1e9)
    for _ in range(40):  # keep the seen space ~0.4 m ahead of wherever the reference is
        here = f._setpoint()[0]
        f.map.insert_points(np.array([[9.5, 1.0, 1.0]]), here, max_range_m=0.4)
        _, v, _ = _tick(f, f.clock.t + 0.05)
    here = f._setpoint()[0]
    ahead = here + np.linspace(0.0, 1.0, 201)[:, None] * np.array([1.0, 0.0, 0.0])
    seen_m = float(np.linspace(0.0, 1.0, 201)[np.argmax(f.map.state(ahead) == UNKNOWN)])
    assert 0.3 <= seen_m <= 0.55
    speed = float(np.linalg.norm(v))
    stops_within = a * (np.sqrt(RUNWAY_LATENCY_S ** 2 + 2 * (seen_m - RUNWAY_SPARE_M) / a) - RUNWAY_LATENCY_S)
    assert abs(speed - stops_within) < 0.08
    assert speed > np.sqrt(2 * a * (seen_m - 1.0 * RUNWAY_LATENCY_S - RUNWAY_SPARE_M)) + 0.05  # the old rule


def test_a_camera_with_no_return_ahead_has_seen_the_path_clear():
    """No return means nothing within the camera's range: the path there counts as seen."""
    from mapping import look_at
    from mapping.sensor_wire import DepthFrame

    f, _ = make_flight()
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]]), speed_m_s=1.0)
    pose = look_at([1.0, 1.0, 1.0], [9.0, 1.0, 1.0])
    empty = DepthFrame(0.0, np.zeros((60, 80), np.float32), (40.0, 40.0, 39.5, 29.5), pose, 0.3, 5.0)
    f._mark_seen(empty)
    x = f.trajectory.positions_m[:, 0]
    assert f._seen[(x > 1.4) & (x < 5.9)].all() and not f._seen[x > 6.1].any() and not f._seen[x < 1.2].any()
    f, _ = make_flight()
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]]), speed_m_s=1.0)
    wall = DepthFrame(0.0, np.full((60, 80), 3.0, np.float32), (40.0, 40.0, 39.5, 29.5), pose, 0.3, 5.0)
    f._mark_seen(wall)  # a return 2 m ahead: what lies behind it is not seen
    x = f.trajectory.positions_m[:, 0]
    assert f._seen[(x > 1.4) & (x < 3.6)].all() and not f._seen[x > 3.8].any()


def test_a_late_plan_starts_where_braking_left_the_setpoint():
    from companion.flight import _from_braked

    path = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [2.0, 2.0, 1.0]])
    on = _from_braked(np.array([0.3, 0.01, 1.0]), path)  # braked 0.3 m on along the new path's way
    np.testing.assert_allclose(on, [[0.3, 0.01, 1.0], [2.0, 0.0, 1.0], [2.0, 2.0, 1.0]])
    back = _from_braked(np.array([-0.3, 0.0, 1.0]), path)  # the new path turns away: back to its start first
    np.testing.assert_allclose(back, np.vstack([[[-0.3, 0.0, 1.0]], path]))
    assert _from_braked(path[0], path) is path
