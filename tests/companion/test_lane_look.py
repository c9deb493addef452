"""Looking along a lost mover's lane before crossing it."""

from __future__ import annotations

import numpy as np

from companion.lane_look import in_lane, lane_ahead, look_schedule
from companion.setpoint_stream import Reference
from companion.tracking import ObstacleTracker
from mapping.sensor_wire import Detection
from planners.trajectory import time_parametrise


def _tracked_then_lost():
    """A sphere crossing the x axis northwards at x = 6, seen for 1 s, then out of view."""
    tracker = ObstacleTracker()
    for i in range(15):
        t = i / 15
        tracker.update(t, [Detection(7, np.array([6.0, 3.0 + 0.8 * t, 1.3]), 0.5)])
    return tracker


def test_a_mover_out_of_view_leaves_its_lane_behind():
    tracker = _tracked_then_lost()
    assert tracker.lost_lanes(1.0, 60.0) == []  # still in view
    tracker.update(4.0, [])  # forgotten as a track 2 s after it was last seen
    assert 7 not in tracker.tracks
    (lane,) = tracker.lost_lanes(4.0, 60.0)
    assert lane.id == 7 and abs(lane.speed_m_s - 0.8) < 1e-6
    np.testing.assert_allclose(np.abs(lane.direction), [0.0, 1.0], atol=1e-9)
    assert in_lane(lane, np.array([[6.0, -2.0, 1.3]]), 0.3, 0.3)[0]  # anywhere along its line
    assert not in_lane(lane, np.array([[4.0, 3.0, 1.3]]), 0.3, 0.3)[0]
    assert not in_lane(lane, np.array([[6.0, 3.0, 3.5]]), 0.3, 0.3)[0]  # well above where it went
    assert tracker.lost_lanes(70.0, 60.0) == []  # forgotten after the lane memory


def test_a_path_into_the_lane_stops_for_it_but_not_one_already_inside_or_looked_along():
    tracker = _tracked_then_lost()
    (lane,) = tracker.lost_lanes(5.0, 60.0)
    ahead = np.column_stack([np.linspace(3.0, 5.5, 26), np.full(26, 5.0), np.full(26, 1.3)])
    assert lane_ahead(ahead, ahead[0], [lane], 0.3, 0.3, {}, 5.0) is lane
    assert lane_ahead(ahead, ahead[0], [lane], 0.3, 0.3, {7: 9.0}, 5.0) is None  # looked along lately
    inside = ahead + [2.5, 0.0, 0.0]
    assert lane_ahead(inside, inside[0], [lane], 0.3, 0.3, {}, 5.0) is None  # in it: go on through
    away = ahead[::-1] - [1.0, 0.0, 0.0]
    assert lane_ahead(away, away[0], [lane], 0.3, 0.3, {}, 5.0) is None


def test_the_look_turns_along_the_lane_both_ways_and_back_through_ahead():
    tracker = _tracked_then_lost()
    (lane,) = tracker.lost_lanes(5.0, 60.0)
    schedule = look_schedule(10.0, 0.0, lane)  # facing east, the lane runs north-south
    yaws = [y for _, y in schedule]
    assert sorted({round(y) for y in yaws}) == [-90, 0, 90]
    assert yaws[0] == 0.0 and yaws[-1] == 0.0
    times = [t for t, _ in schedule]
    assert times == sorted(times) and 5.0 < times[-1] - 10.0 < 7.0
    # A held reference turns through it (the setpoint's yaw), the short way round.
    path = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    held = Reference(time_parametrise(path, 1.0, 1.0, 1.0), 0.0, frozen_at_s=0.0, yaw_deg=0.0, yaw_track=schedule)
    assert abs(held.setpoint(10.0)[2]) < 1e-9
    peak = schedule[1][0]
    assert abs(abs(held.setpoint(peak)[2]) - 90.0) < 1e-6
    wrapped = Reference(hold_point_m=np.zeros(3), yaw_track=((0.0, 170.0), (1.0, 190.0)))
    assert abs(abs(wrapped.setpoint(0.5)[2]) - 180.0) < 1e-6  # through 180, not back through 0
    assert abs(wrapped.setpoint(0.25)[2] - 175.0) < 1e-6
