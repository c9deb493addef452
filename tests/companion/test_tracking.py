"""Moving-obstacle tracking and conflict prediction (pure)."""

from __future__ import annotations

import numpy as np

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
