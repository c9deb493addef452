"""Moving-obstacle tracking and conflict prediction (pure)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.tracking import ObstacleTracker
from mapping.sensor_wire import Detection
from planners.trajectory import time_parametrise


def _feed(tracker, start, velocity, times, ident=1, radius=0.4):
    for t in times:
        tracker.update(t, [Detection(ident, np.asarray(start) + np.asarray(velocity) * t, radius)])


def test_velocity_estimate_and_prediction():
    tracker = ObstacleTracker()
    _feed(tracker, [5.0, 0.0, 1.0], [0.0, 0.8, 0.0], np.arange(0, 1.0, 0.1))
    track = tracker.tracks[1]
    np.testing.assert_allclose(track.velocity_m_s, [0.0, 0.8, 0.0], atol=1e-9)
    np.testing.assert_allclose(track.predict(3.0), [5.0, 2.4, 1.0], atol=1e-9)


def test_conflict_when_the_obstacle_crosses_the_timed_path_only():
    # the vehicle flies east along y = 5 at 1 m/s; an obstacle moves north across x = 5
    traj = time_parametrise(np.array([[0.0, 5.0, 1.0], [10.0, 5.0, 1.0]]), speed_m_s=1.0, accel_m_s2=10.0)
    crossing, late, elsewhere = ObstacleTracker(), ObstacleTracker(), ObstacleTracker()
    _feed(crossing, [5.0, 0.0, 1.0], [0.0, 1.0, 0.0], np.arange(0, 0.5, 0.1))  # at y = 5 when t = 5
    _feed(late, [5.0, -20.0, 1.0], [0.0, 1.0, 0.0], np.arange(0, 0.5, 0.1))  # gets there at t = 25
    _feed(elsewhere, [5.0, 0.0, 4.0], [0.0, 1.0, 0.0], np.arange(0, 0.5, 0.1))  # 3 m above the path
    assert crossing.conflict(traj, 0.0, now_s=3.0, robot_radius_m=0.3, margin_m=0.3) is not None
    assert late.conflict(traj, 0.0, now_s=3.0, robot_radius_m=0.3, margin_m=0.3) is None
    assert elsewhere.conflict(traj, 0.0, now_s=3.0, robot_radius_m=0.3, margin_m=0.3) is None


def test_tracks_are_forgotten_when_out_of_view():
    tracker = ObstacleTracker(forget_after_s=1.0)
    _feed(tracker, [0, 0, 0], [1, 0, 0], [0.0, 0.1, 0.2])
    tracker.update(5.0, [])
    assert not tracker.tracks


def test_an_obstacle_coming_at_a_holding_vehicle_is_a_threat_and_a_crossing_one_is_not():
    at = np.array([5.0, 5.0, 1.5])
    head_on, passing = ObstacleTracker(), ObstacleTracker()
    _feed(head_on, [12.0, 5.0, 1.5], [-0.8, 0.0, 0.0], np.arange(0, 0.5, 0.1))
    _feed(passing, [8.0, 0.0, 1.5], [0.0, 0.8, 0.0], np.arange(0, 0.5, 0.1))  # crosses x = 8, 3 m away
    assert head_on.threatens(at, 0.4, 0.3, 0.3, lookahead_s=10.0) is not None
    assert head_on.threatens(at, 0.4, 0.3, 0.3, lookahead_s=4.0) is None  # too far to matter yet
    assert passing.threatens(at, 0.4, 0.3, 0.3, lookahead_s=10.0) is None


def test_evasion_targets_clear_the_obstacle_line_by_the_clearance():
    from companion.tracking import evasion_targets

    tracker = ObstacleTracker()
    _feed(tracker, [12.0, 5.0, 1.5], [-0.8, 0.0, 0.0], np.arange(0, 0.5, 0.1))
    track = tracker.tracks[1]
    vehicle = np.array([5.0, 5.2, 1.5])  # slightly north of the obstacle's line
    targets = evasion_targets(track, vehicle, 0.4, clearance_m=1.3)
    assert len(targets) == 4
    first = targets[0]
    assert first[1] > 5.0 + 1.29 and abs(first[0] - 5.0) < 1e-6  # north side first, same x
    for t in targets:  # every one is the clearance away from the obstacle's line (y = 5, z = 1.5)
        assert np.hypot(t[1] - 5.0, t[2] - 1.5) >= 1.3 - 1e-6


def test_evasion_targets_come_soonest_reached_first_and_keep_a_side_once_taken():
    """A vehicle crossing a mover's lane, just short of its line, is sent on across (its
    momentum carries it there sooner), not back to the side it is still on; a side taken
    a moment ago comes first while it is offered."""
    from companion.tracking import evasion_targets, reach_time_s

    tracker = ObstacleTracker()
    _feed(tracker, [9.5, 0.0, 1.2], [0.0, 0.8, 0.0], np.arange(0, 0.5, 0.1))  # paces north along x = 9.5
    track = tracker.tracks[1]
    vehicle = np.array([9.3, 3.0, 1.2])  # 0.2 m short of the line, flying east at 0.9 m/s
    still = evasion_targets(track, vehicle, 0.4, clearance_m=1.5)
    assert still[0][0] < 9.5, "without a velocity: its own side first"
    moving = evasion_targets(track, vehicle, 0.4, clearance_m=1.5, velocity_m_s=np.array([0.9, 0.0, 0.0]),
                             accel_m_s2=1.5)
    assert moving[0][0] == pytest.approx(9.5 + 1.5), "flying east: the east side first"
    kept = evasion_targets(track, vehicle, 0.4, clearance_m=1.5, velocity_m_s=np.array([0.9, 0.0, 0.0]),
                           accel_m_s2=1.5, prefer_direction=np.array([-1.0, 0.0, 0.0]))
    assert kept[0][0] < 9.5, "the side taken a moment ago first"
    assert sorted(map(tuple, kept)) == sorted(map(tuple, moving)), "the same targets, reordered"
    # from rest, 1.5 m at 1.5 m/s^2: sqrt(2 d / a) = 1.41 s; at 1 m/s the other way it first
    # turns round (2 v / a), then goes as if it had started at 1 m/s towards it
    step = np.array([1.5, 0.0, 0.0])
    assert reach_time_s(step, np.zeros(3), 1.5) == pytest.approx(2 ** 0.5)
    assert reach_time_s(step, np.array([-1.0, 0, 0]), 1.5) == \
        pytest.approx(reach_time_s(step, np.array([1.0, 0, 0]), 1.5) + 2 * 1.0 / 1.5)


def test_moving_obstacle_sweep_is_marked_occupied():
    from companion.planning import with_moving_obstacles
    from mapping import OccupancyGrid

    grid = OccupancyGrid(np.zeros((100, 50, 20), dtype=bool), np.zeros(3), 0.1)
    tracker = ObstacleTracker()
    _feed(tracker, [8.0, 2.5, 1.0], [-1.0, 0.0, 0.0], np.arange(0, 0.5, 0.1))
    swept = tracker.swept(0.4, horizon_s=2.0)
    marked = with_moving_obstacles(grid, swept)
    assert not grid.occupied.any()  # the map itself is untouched
    cell = lambda p: tuple(np.floor(np.asarray(p) / 0.1).astype(int))
    assert marked.occupied[cell([7.6, 2.5, 1.0])] and marked.occupied[cell([5.7, 2.5, 1.0])]  # along the sweep
    assert not marked.occupied[cell([7.6, 3.2, 1.0])] and not marked.occupied[cell([4.5, 2.5, 1.0])]


def test_a_tracked_movers_voxels_and_trail_are_taken_out_of_the_plan_map():
    from companion.planning import with_moving_obstacles
    from mapping import OccupancyGrid

    occupied = np.zeros((100, 50, 20), dtype=bool)
    occupied[40:44, 10:30, 0:20] = True  # a static wall
    occupied[75:85, 20:30, 5:15] = True  # where the mover was seen
    tracker = ObstacleTracker()
    _feed(tracker, [8.0, 2.5, 1.0], [0.0, 0.0, 0.0], np.arange(0, 0.5, 0.1), radius=0.5)
    cleaned = with_moving_obstacles(OccupancyGrid(occupied, np.zeros(3), 0.1), clear=tracker.current(0.5))
    assert not cleaned.occupied[75:85, 20:30, 5:15].any()  # the mover's own voxels are gone
    assert cleaned.occupied[40:44, 10:30, 0:20].all()  # the wall stays
    assert occupied[75:85, 20:30, 5:15].all()  # and the map itself is untouched


def _patch(centre, half=(0.05, 0.25, 0.25), step=0.05):
    axes = [np.arange(c - h, c + h + 1e-9, step) for c, h in zip(centre, half)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def test_a_movers_trail_is_cleared_but_a_wall_seen_again_since_stays():
    from companion.planning import with_moving_obstacles
    from mapping import VoxelMap

    vmap = VoxelMap([0, 0, 0], [10, 5, 2], 0.1)
    eye = [1.0, 2.5, 1.0]
    vmap.insert_points(_patch([6.0, 2.5, 1.0]), eye)  # frame 1: the mover, seen at x = 6
    tracker = ObstacleTracker(forget_after_s=1.0)
    tracker.update(0.0, [Detection(7, np.array([6.0, 2.5, 1.0]), 0.3)], map_frame=vmap.frames_integrated)
    wall = _patch([6.0, 2.95, 1.0], half=(0.25, 0.05, 0.25))  # a wall beside where the mover stood
    vmap.insert_points(wall, eye)  # frame 2: seen after the mover was there
    tracker.update(5.0, [])  # the mover is long gone: its track is forgotten, its trail is not
    assert not tracker.current(5.0) and len(tracker.trail()) == 1

    grid = vmap.occupied_grid()
    cell = lambda p: tuple(np.floor(np.asarray(p) / 0.1).astype(int))  # noqa: E731
    mover_cell, wall_cell = cell([5.98, 2.5, 1.0]), cell([6.0, 2.95, 1.0])
    assert grid.occupied[mover_cell] and grid.occupied[wall_cell]
    snap = tracker.snapshot(5.0)
    cleaned = with_moving_obstacles(grid, clear=snap.now, trail=snap.trail, last_hit=vmap.last_hit_frames())
    assert not cleaned.occupied[mover_cell]  # the mover's own voxels: its trail
    assert cleaned.occupied[wall_cell]  # the wall, which returned since: kept
    blind = with_moving_obstacles(grid, clear=[(p, r) for p, r, _ in snap.trail])
    assert not blind.occupied[wall_cell]  # clearing the trail regardless would have erased it


def test_a_trail_needs_the_maps_stamps():
    from companion.planning import with_moving_obstacles
    from mapping import OccupancyGrid

    grid = OccupancyGrid(np.zeros((10, 10, 10), dtype=bool), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="last-hit frames"):
        with_moving_obstacles(grid, trail=[(np.array([0.5, 0.5, 0.5]), 0.2, 3)])


def test_a_new_tracks_trail_reaches_back_along_its_velocity():
    """Its near surface was in the depth frames before its centre came into view."""
    tracker = ObstacleTracker()
    for k, t in enumerate(np.arange(0, 0.3, 0.1)):
        tracker.update(t, [Detection(3, np.array([5.0, 9.0 - t, 1.0]), 1.5)], map_frame=40 + k)
    trail = tracker.trail()
    back = [(p, f) for p, _, f in trail if p[1] > 9.0 + 1e-9]
    assert back and max(p[1] for p, _ in back) == pytest.approx(9.0 + 2.0, abs=0.3)  # 2 s back at 1 m/s
    assert all(f == 40 for _, f in back)  # valid up to the first detection's map frame
    assert all(abs(p[0] - 5.0) < 1e-6 for p, _ in back)


def test_a_movers_lane_costs_where_the_robot_would_meet_it_and_nowhere_else():
    from companion.planning import mover_lane_cost

    trail = [(np.array([5.0, y, 1.0]), 0.5, 3) for y in np.arange(0.0, 5.0, 0.25)]  # it walked along x = 5
    cost = mover_lane_cost((100, 50, 30), np.zeros(3), 0.1, trail, robot_radius_m=0.3, cost_per_m=2.0)
    assert cost.dtype == np.float32 and cost.shape == (100, 50, 30)
    assert cost[50, 25, 10] == 2.0 and cost[52, 25, 0] == 2.0  # its lane, floor to ceiling
    assert 0.0 < cost[56, 25, 10] < 2.0  # graded to its edge, 0.5 + 0.3 m out
    assert cost[59, 25, 10] == 0.0 and cost[20, 25, 10] == 0.0
    near_start = mover_lane_cost((100, 50, 30), np.zeros(3), 0.1, trail, 0.3, 2.0, start_m=[5.0, 1.0, 1.0])
    assert near_start[50, 10, 10] == 0.0 and near_start[50, 40, 10] == 2.0  # free where the vehicle is
    assert mover_lane_cost((100, 50, 30), np.zeros(3), 0.1, [], 0.3, 2.0) is None


def test_a_plan_crosses_a_movers_lane_rather_than_following_it():
    from companion.tracking import Movers
    from tests.companion.test_failsafes import make_flight

    f, _ = make_flight()
    f.goal = np.array([9.0, 1.0, 1.0])
    start = np.array([1.0, 1.0, 1.0])
    # A mover walked the straight line from start to goal (and has been forgotten since).
    lane = [(np.array([x, 1.0, 1.0]), 0.4, 1) for x in np.arange(2.0, 8.01, 0.25)]
    path = f._plan_sync(start, "astar", movers=Movers(now=[], trail=lane)).path
    plain = f._plan_sync(start, "astar").path

    def in_lane_m(p):
        dense = np.vstack([a + (b - a) * s for a, b in zip(p[:-1], p[1:]) for s in np.linspace(0, 1, 20)])
        near = np.abs(dense[:, 1] - 1.0) < 0.4 + 0.3
        return near.mean() * float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    assert in_lane_m(plain) > 6.0  # without the lane: straight along it
    assert in_lane_m(path) < 0.5 * in_lane_m(plain), (in_lane_m(path), in_lane_m(plain))


def test_a_held_trajectory_is_predicted_to_resume_within_the_acceleration_limit():
    """A mover comes across 2 m ahead. A trajectory taken to go on at full speed at once
    passes before it; one resuming from a stop, as the flight resumes a hold, does not."""
    from companion.tracking import ObstacleTracker
    from mapping.sensor_wire import Detection
    from planners.trajectory import time_parametrise

    traj = time_parametrise(np.array([[0.0, 0.0, 1.0], [8.0, 0.0, 1.0]]), 1.0, 1.5, 1.5)
    tracker = ObstacleTracker()
    for i in range(5):
        tracker.update(i / 10, [Detection(1, np.array([2.0, -3.0 + 0.6 * i / 10, 1.0]), 0.5)])
    assert tracker.conflict(traj, 0.4, 0.4, 0.3, 0.3) is None
    track = tracker.conflict(traj, 0.4, 0.4, 0.3, 0.3, resume_from_rate=0.0, ramp_s=1 / 1.5)
    assert track is not None and track.id == 1


def test_moving_off_a_hold_waits_for_a_mover_that_would_meet_a_slow_start():
    """Resuming, the vehicle may be anywhere between where it is and where the trajectory
    says: a mover crossing 1 m ahead in 3.5 s is a conflict for a vehicle held there, even
    though the trajectory, on its clock, would be past by then."""
    from companion.tracking import ObstacleTracker
    from mapping.sensor_wire import Detection
    from planners.trajectory import time_parametrise

    traj = time_parametrise(np.array([[0.0, 0.0, 1.0], [8.0, 0.0, 1.0]]), 1.0, 1.5, 1.5)
    tracker = ObstacleTracker()
    for i in range(5):
        tracker.update(i / 10, [Detection(1, np.array([1.0, -2.8 + 0.8 * i / 10, 1.0]), 0.5)])
    kwargs = dict(resume_from_rate=1.0, ramp_s=0.0)
    assert tracker.conflict(traj, -3.0, 0.4, 0.3, 0.3, **kwargs) is None  # the trajectory is 3.4 s in: past
    assert tracker.conflict(traj, -3.0, 0.4, 0.3, 0.3, anywhere_up_to=True, **kwargs) is None  # it is past
    assert tracker.conflict(traj, 0.4, 0.4, 0.3, 0.3, **kwargs) is None  # held at x = 0: on its clock, past
    held = tracker.conflict(traj, 0.4, 0.4, 0.3, 0.3, anywhere_up_to=True, **kwargs)
    assert held is not None


def _flight_with_a_mover_coming_north(at_x: float, now: float, speed: float = 0.8):
    """A flight (the fake vehicle of test_failsafes) and a sphere (r 0.4) tracked moving north
    along x = `at_x`, due at y = 2.5 about 2 s after `now`."""
    from tests.companion.test_failsafes import make_flight

    f, link = make_flight()
    for k in range(5):
        t = now - 0.4 + 0.1 * k
        f.tracker.update(t, [Detection(1, np.array([at_x, 2.5 - speed * (now + 2.0 - t), 1.0]), 0.4)], map_frame=3)
    return f, link


def test_a_hold_point_a_mover_is_coming_at_is_left_across_its_way():
    now = 10.0
    f, link = _flight_with_a_mover_coming_north(5.0, now)
    f.clock.t = now
    link.position_m = np.array([5.0, 2.5, 1.0])
    f.trajectory, f.hold_point = None, np.array([5.0, 2.5, 1.0])
    p, _, _ = f._setpoint()
    assert abs(p[0] - 5.0) >= 0.4 + f.config.robot_radius_m + f._moving_margin(now), p  # off the mover's line
    assert f.tracker.threatens(p, now, f.config.robot_radius_m, f._moving_margin(now)) is None
    assert any("coming at the hold point" in e for e in f.log.events)
    # A hold point the mover passes well clear of stays where it is.
    g, glink = _flight_with_a_mover_coming_north(8.5, now)
    g.clock.t = now
    g.trajectory, g.hold_point = None, np.array([5.0, 2.5, 1.0])
    assert np.allclose(g._setpoint()[0], [5.0, 2.5, 1.0])


def test_a_hold_is_not_stepped_into_a_mapped_obstacle():
    now = 10.0
    f, link = _flight_with_a_mover_coming_north(5.0, now)
    f.clock.t = now
    wall = np.array([[x, y, z] for x in np.arange(5.7, 7.5, 0.05) for y in np.arange(1.5, 3.5, 0.05)
                     for z in np.arange(0.0, 3.0, 0.05)])  # a block east of the hold point
    f.map.add_prior(wall)
    f.trajectory, f.hold_point = None, np.array([5.0, 2.5, 1.0])
    p, _, _ = f._setpoint()
    assert p[0] < 5.0 - 0.4 - f.config.robot_radius_m, p  # aside to the west, the free side


def test_a_hold_steps_aside_across_the_trail_another_mover_left():
    """The voxels a mover left where it passed are no wall for a side-step either: with a block
    to the west, the way out across the lane is east, across where mover 2 went north a few
    seconds before (the map still holds its surface there, no return since); with the trail
    read as a wall, the hold went up over the mover's line instead."""
    now = 10.0
    f, link = _flight_with_a_mover_coming_north(5.0, now)
    f.clock.t = now
    block = np.array([[x, y, z] for x in np.arange(3.0, 4.2, 0.05) for y in np.arange(1.5, 3.5, 0.05)
                      for z in np.arange(0.0, 3.0, 0.05)])
    f.map.add_prior(block)
    east = 5.0 + 0.4 + f.config.robot_radius_m + f._moving_margin(now) + 0.3  # where the step lands
    ring = np.array([[5.75 + 0.3 * np.cos(a), 2.5 + 0.3 * np.sin(a), z] for a in np.linspace(0, 2 * np.pi, 40)
                     for z in np.arange(0.75, 1.3, 0.1)])
    f.map.insert_points(ring, origin_world=[5.75, 0.5, 1.0])  # mover 2's surface, seen at map frame 1
    for k in range(5):  # ... which went north through there, and is now well north of the hold point
        t = now - 4.0 + 0.1 * k
        f.tracker.update(t, [Detection(2, np.array([5.75, 2.5 + 1.5 * (t - (now - 4.0)), 1.0]), 0.3)], map_frame=1)
    f.tracker.update(now - 0.1, [Detection(2, np.array([5.75, 8.0, 1.0]), 0.3),
                                 Detection(1, np.array([5.0, 2.5 - 0.8 * 2.1, 1.0]), 0.4)], map_frame=2)
    f.trajectory, f.hold_point = None, np.array([5.0, 2.5, 1.0])
    p, _, _ = f._setpoint()
    assert p[0] > 5.0 + 0.4 + f.config.robot_radius_m, (p, east)  # stepped east, across the trail
    assert any("coming at the hold point" in e for e in f.log.events)


def test_a_movers_trail_does_not_slow_the_vehicle_as_a_wall_would():
    """The voxels a mover left where it passed are no wall: the speed cap near obstacles
    must not read them as one (the vehicle crawled across a lane and was hit from the side)."""
    from tests.companion.test_failsafes import make_flight
    from tests.companion.test_tracking_guard import _monitor_with

    path = np.array([[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]])
    f, _ = make_flight()
    f.tracking = _monitor_with(lambda v: 0.1 + 0.4 * v)  # a vehicle that tracks better slower: it slows near walls
    ghost = np.array([[5.0 + 0.4 * np.cos(a), 1.6 + 0.4 * np.sin(a), 1.0] for a in np.linspace(0, 2 * np.pi, 60)])
    f.map.insert_points(ghost, origin_world=[5.0, 0.2, 1.0])  # the surface of a sphere seen passing the path
    for k in range(5):  # ... tracked as a mover going north through there, up to a later map frame
        f.tracker.update(50.0 + 0.1 * k, [Detection(1, np.array([5.0, 1.2 + 0.2 * k, 1.0]), 0.4)],
                         map_frame=f.map.frames_integrated + 2)
    slowed = f._near_obstacle_speed_cap(path, now=60.0)
    assert slowed is not None and slowed(np.array([[5.0, 1.0, 1.0]]))[0] < f.config.speed_m_s  # read as a wall
    cap = f._near_obstacle_speed_cap(path, now=60.0, movers=f.tracker.snapshot(60.0))
    assert cap is None or cap(np.array([[5.0, 1.0, 1.0]]))[0] == pytest.approx(f.config.speed_m_s)


def test_a_mover_inside_the_area_is_predicted_to_turn_back_at_its_faces():
    bounded = ObstacleTracker(bounds_m=(np.zeros(3), np.array([20.0, 10.0, 4.0])))
    _feed(bounded, [5.0, 8.0, 1.0], [0.0, 1.0, 0.0], np.arange(0, 0.5, 0.1), radius=0.5)  # north, 0.5 m/s
    track = bounded.tracks[1]
    # At y = 8.4 going north at 1 m/s, its near side reaches the north face (y = 10) after 1.1 s:
    # 2 s later it is 0.9 m back from there, not 1.1 m beyond.
    np.testing.assert_allclose(track.predict(0.4 + 2.0), [5.0, 9.5 - 0.9, 1.0], atol=1e-9)
    # A vehicle holding in its lane behind it is threatened by the way back.
    assert bounded.threatens(np.array([5.0, 6.5, 1.0]), 0.5, 0.25, 0.3, lookahead_s=4.0) is not None
    unbounded = ObstacleTracker()
    _feed(unbounded, [5.0, 8.0, 1.0], [0.0, 1.0, 0.0], np.arange(0, 0.5, 0.1), radius=0.5)
    assert unbounded.threatens(np.array([5.0, 6.5, 1.0]), 0.5, 0.25, 0.3, lookahead_s=4.0) is None
    # One outside the area goes on as it goes.
    outside = ObstacleTracker(bounds_m=(np.zeros(3), np.array([20.0, 10.0, 4.0])))
    _feed(outside, [25.0, 8.0, 1.0], [0.0, 1.0, 0.0], np.arange(0, 0.5, 0.1), radius=0.5)
    np.testing.assert_allclose(outside.tracks[1].predict(2.4), [25.0, 10.4, 1.0], atol=1e-9)


def test_a_track_out_of_view_is_kept_and_one_that_should_be_in_view_is_dropped():
    seen_there = {"in view": False}

    def in_view(point, radius):
        return seen_there["in view"]

    tracker = ObstacleTracker(forget_after_s=2.0, out_of_view_s=8.0)
    _feed(tracker, [5.0, 0.0, 1.0], [0.0, 0.8, 0.0], np.arange(0, 0.5, 0.1))
    tracker.update(4.0, [], in_view=in_view)  # 3.6 s unseen, where the camera could not see it
    assert 1 in tracker.tracks and tracker.threatens(np.array([5.0, 4.0, 1.0]), 4.0, 0.25, 0.3) is not None
    assert all(np.linalg.norm(p - [5.0, 3.2, 1.0]) > 0.5 for p, _ in tracker.current(4.0))  # (not taken out of the map)
    seen_there["in view"] = True
    tracker.update(4.1, [], in_view=in_view)  # the camera looks where it should be: not there
    assert 1 not in tracker.tracks
    kept = ObstacleTracker(forget_after_s=2.0, out_of_view_s=8.0)
    _feed(kept, [5.0, 0.0, 1.0], [0.0, 0.8, 0.0], np.arange(0, 0.5, 0.1))
    kept.update(9.0, [], in_view=lambda p, r: False)  # never in view, but 8.6 s unseen: dropped
    assert 1 not in kept.tracks
    plain = ObstacleTracker(forget_after_s=2.0)
    _feed(plain, [5.0, 0.0, 1.0], [0.0, 0.8, 0.0], np.arange(0, 0.5, 0.1))
    plain.update(4.0, [])  # without a view: dropped as before
    assert 1 not in plain.tracks


def test_the_flight_says_a_mover_is_in_view_only_where_its_camera_looks_and_sees_past():
    from mapping import look_at
    from mapping.sensor_wire import DepthFrame
    from tests.companion.test_failsafes import make_flight

    f, _ = make_flight()
    T = look_at([0.0, 0.0, 1.0], [5.0, 0.0, 1.0])  # looks east
    depth = np.zeros((240, 320), dtype=np.float32)  # nothing in range
    f._recent_frames.append(DepthFrame(0.0, depth, (160.0, 160.0, 159.5, 119.5), T, 0.3, 8.0))
    assert f._mover_in_view(np.array([4.0, 0.0, 1.0]), 0.5)  # ahead
    assert not f._mover_in_view(np.array([0.0, 4.0, 1.0]), 0.5)  # to the north: beside the view
    assert not f._mover_in_view(np.array([-4.0, 0.0, 1.0]), 0.5)  # behind
    assert not f._mover_in_view(np.array([7.8, 0.0, 1.0]), 0.5)  # partly beyond the range
    depth[:, :] = 2.0  # a wall 2 m ahead hides what is behind it
    assert not f._mover_in_view(np.array([4.0, 0.0, 1.0]), 0.5)
    assert f._mover_in_view(np.array([1.8, 0.0, 1.0]), 0.3)  # ... not what is in front of it


def test_a_vehicle_held_for_a_stall_side_steps_a_mover_coming_at_it():
    """A stall (here: the sensors fell silent) holds the trajectory where it is, and the
    conflict check along the trajectory does not run then; a mover coming at the held
    vehicle is side-stepped all the same."""
    now = 10.0
    f, link = _flight_with_a_mover_coming_north(5.0, now)
    f.clock.t = now
    link.position_m = np.array([5.0, 2.5, 1.0])
    f._last_frame_t = now - 5.0  # no depth frame for 5 s: held
    f._setpoint()
    assert f._detour_pending and f._moving_plan[0] == "evade", f.log.events
    assert any("coming at the held vehicle" in e for e in f.log.events)
    g, glink = _flight_with_a_mover_coming_north(8.5, now)  # passing well clear: held, no side-step
    g.clock.t = now
    glink.position_m = np.array([5.0, 2.5, 1.0])
    g._last_frame_t = now - 5.0
    g._setpoint()
    assert not g._detour_pending
