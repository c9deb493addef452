"""The tracking-error measure, the outer loop's correction, the margin monitor and the guard (pure parts)."""

from __future__ import annotations

import numpy as np
import pytest

from companion import guard
from companion.response import analyse, manoeuvres
from companion.tracking_error import SetpointCorrector, TrackingMonitor, tracking_errors
from mapping.voxel_map import VoxelMap


def test_tracking_errors_split_along_and_across():
    t = np.arange(0, 10, 0.05)
    sp = np.zeros((len(t), 8))
    sp[:, 0] = t
    sp[:, 1] = t  # moving east at 1 m/s
    sp[:, 4] = 1.0
    track = np.column_stack([t, t - 0.3, np.full_like(t, 0.2), np.zeros_like(t)])  # 0.3 behind, 0.2 aside
    out = tracking_errors(sp, track)
    assert abs(out["along_p5_m"] + 0.3) < 1e-3
    assert abs(out["across_p95_m"] - 0.2) < 1e-3
    assert abs(out["error_p95_m"] - np.hypot(0.3, 0.2)) < 1e-3
    assert out["straight_share"] == 1.0 and out["held_share"] == 0.0


def test_monitor_gives_the_recent_p95_only():
    m = TrackingMonitor(window_s=5.0)
    for i in range(200):
        m.add(i * 0.05, [0, 0, 0], [1.0 if i < 100 else 0.1, 0, 0])  # far, then close
    assert m.percentile_m(10.0) < 0.2  # the far half is older than the window
    assert TrackingMonitor().percentile_m(0.0) is None


def _monitor_with(error_at_speed) -> TrackingMonitor:
    m = TrackingMonitor()
    for i in range(1200):  # 60 s at 20 Hz, speeds cycling from 0 to 1.2 m/s
        speed = (i % 60) / 50.0
        m.add(i * 0.05, [0, 0, 0], [error_at_speed(speed), 0, 0], speed)
    return m


def test_slowing_helps_only_a_vehicle_whose_error_shrinks_with_speed():
    now = 60.0
    assert _monitor_with(lambda v: 0.1 + 0.4 * v).slowing_helps(now, cruise_m_s=1.0)
    assert not _monitor_with(lambda v: 0.4).slowing_helps(now, cruise_m_s=1.0)  # PX4's drift: the same at any speed
    assert TrackingMonitor().slowing_helps(now, cruise_m_s=1.0)  # unmeasured: slow down, to be safe
    assert _monitor_with(lambda v: 0.4).percentile_m(now, speeds_m_s=(2.0, 3.0)) is None
    a_fifth_less_when_slow = _monitor_with(lambda v: 0.32 if v < 0.85 else 0.4)
    assert a_fifth_less_when_slow.slowing_helps(now, 1.0, by=0.85)  # (slowing on: it stays on)
    assert not a_fifth_less_when_slow.slowing_helps(now, 1.0, by=0.7)  # (off: it stays off)


def test_correction_leads_the_setpoint_by_the_error_bounded():
    def correct_setpoint(setpoint, position, gain, max_m=0.5):  # the proportional part alone
        return SetpointCorrector(gain, 0.0, max_m=max_m, reset_above_m=np.inf)(0.0, setpoint, position)

    assert np.allclose(correct_setpoint([1, 0, 0], [0.8, 0, 0], 1.5), [1.3, 0, 0])
    far = correct_setpoint([5, 0, 0], [0, 0, 0], 1.5, max_m=0.5)
    assert np.allclose(far, [5.5, 0, 0])
    assert np.allclose(correct_setpoint([1, 0, 0], [np.nan] * 3, 1.5), [1, 0, 0])


def _wall_map():
    m = VoxelMap((0, 0, 0), (5, 5, 3), 0.1)
    m.add_prior(np.array([[2.01, y, z] for y in np.arange(0, 5, 0.05) for z in np.arange(0, 3, 0.05)]))
    return m


def test_guard_trips_heading_into_a_wall_and_pushes_away():
    m = _wall_map()
    centres = m.occupied_centres_near((1.6, 2.5, 1.5), 1.5)
    verdict = guard.check((1.6, 2.5, 1.5), (1.0, 0, 0), centres, 0.1, 0.3, 0.25, 0.4, 0.5)
    assert verdict.escape_point_m is not None
    assert verdict.escape_point_m[0] <= 2.0 - 0.3 - 0.4 + 1e-6  # out to radius + hold margin
    # Flying along the wall at a safe distance, or away from it: no trip.
    assert guard.check((1.2, 2.5, 1.5), (0, 1.0, 0), centres, 0.1, 0.3, 0.25, 0.4, 0.5).escape_point_m is None
    assert guard.check((1.6, 2.5, 1.5), (-1.0, 0, 0), m.occupied_centres_near((1.6, 2.5, 1.5), 1.5),
                       0.1, 0.3, 0.1, 0.4, 0.5).escape_point_m is None


def test_occupied_centres_near_reads_only_the_window():
    m = _wall_map()
    assert len(m.occupied_centres_near((0.5, 2.5, 1.5), 0.5)) == 0
    near = m.occupied_centres_near((1.9, 2.5, 1.5), 0.5)
    assert len(near) and np.all(np.abs(near[:, 0] - 2.05) < 1e-9)
    assert len(m.occupied_centres_near((np.nan, 0, 0), 1.0)) == 0


def test_response_analysis_of_a_perfect_follower_is_zero():
    seq = manoeuvres()
    out = analyse(seq, seq.t_s, seq.position_m)
    assert out["cruise"]["p95_m"] == 0.0 and out["turn"]["max_m"] == 0.0
    assert out["dead_stop_overshoot_m"] <= 1e-9 and out["step_settle_s"] == 0.0


def test_corrector_integral_removes_a_standing_error_and_resets_on_a_jump():
    from companion.tracking_error import SetpointCorrector

    c = SetpointCorrector(gain=0.0, integral_gain=1.0, integral_max_m=0.3)
    for i in range(100):  # a vehicle that stays 0.2 m short for 5 s
        out = c(i * 0.05, [1.0, 0, 0], [0.8, 0, 0])
    assert abs(out[0] - 1.3) < 1e-9  # the integral grew to its bound
    out = c(5.05, [5.0, 0, 0], [0.8, 0, 0])  # a new hold point far away: start again
    assert np.allclose(out, [5.0, 0, 0])


def test_corrector_integral_leaves_the_lag_along_a_moving_setpoint_and_takes_the_error_across_it():
    """Along a leg east the vehicle trails 0.2 m and sits 0.1 m south: the integral takes
    the 0.1 m across the leg, not the lag, so the turn north that ends the leg is not
    followed by a push east off the new path."""
    from companion.tracking_error import SetpointCorrector

    c = SetpointCorrector(gain=0.0, integral_gain=1.0, integral_max_m=0.3)
    for i in range(40):  # 2 s east at 1 m/s
        t = i * 0.05
        out = c(t, [t, 0.0, 1.0], [t - 0.2, -0.1, 1.0], [1.0, 0.0, 0.0])
    assert abs(out[0] - 1.95) < 1e-9  # nothing along the leg
    assert 0.05 < out[1] < 0.3  # across it, the integral grows towards the path
    # Turned north: the first setpoint of the new leg gets no push east.
    out = c(2.0, [1.95, 0.05, 1.0], [1.95, -0.05, 1.0], [0.0, 1.0, 0.0])
    assert abs(out[0] - 1.95) < 1e-9
    # Nor is what the leg east took in across (north) pushed along the leg north: at the
    # stop that ends it, that push would carry the vehicle past (PX4 SIH: 0.33 m past a goal).
    assert abs(out[1] - 0.05) < 1e-9
    # A setpoint at rest (or one whose velocity is not given) integrates all of the error.
    hold = SetpointCorrector(gain=0.0, integral_gain=1.0, integral_max_m=0.3)
    for i in range(20):
        out = hold(i * 0.05, [1.0, 0.0, 1.0], [0.8, 0.0, 1.0], [0.0, 0.0, 0.0])
    assert out[0] > 1.15


def test_velocity_bias_is_the_drift_of_the_position_beyond_the_velocity():
    from companion.tracking_error import VelocityBiasEstimator

    est = VelocityBiasEstimator(window_s=1.0, max_m_s=0.6)
    assert np.allclose(est.bias_m_s(0.0), 0.0)  # nothing heard yet
    # The velocity says 1 m/s east; the position moves 1.2 m/s east and 0.1 m/s north.
    for i in range(40):
        t = i * 0.03
        est.add(t, [1.2 * t, 0.1 * t, 2.0], [1.0, 0.0, 0.0])
        est.add(t + 0.01, [1.2 * t, 0.1 * t, 2.0], [1.0, 0.0, 0.0])  # no new telemetry: skipped
    assert np.allclose(est.bias_m_s(1.17), [0.2, 0.1, 0.0], atol=1e-6)
    # A jump of the position estimate is bounded, and stale telemetry gives no bias at all.
    est.add(1.2, [10.0, 0.0, 2.0], [1.0, 0.0, 0.0])
    assert np.linalg.norm(est.bias_m_s(1.2)) == pytest.approx(0.6)
    assert np.allclose(est.bias_m_s(5.0), 0.0)
    est.add(5.1, [np.nan, 0, 0], [0, 0, 0])  # a broken sample is ignored
    assert np.allclose(est.bias_m_s(5.1), 0.0)


def test_the_flight_slows_near_walls_only_when_slowing_shrinks_the_error():
    from tests.companion.test_failsafes import make_flight

    path = np.array([[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]])
    wall = np.column_stack([np.linspace(1, 9, 161), np.full(161, 1.6), np.full(161, 1.0)])  # 0.6 m beside it
    for error_at_speed, slows in ((lambda v: 0.1 + 0.4 * v, True), (lambda v: 0.45, False)):
        f, _ = make_flight()
        f.map.add_prior(wall)
        f.tracking = _monitor_with(error_at_speed)
        cap = f._near_obstacle_speed_cap(path, now=60.0)
        if slows:
            assert cap is not None and cap(path[:1])[0] < f.config.speed_m_s
        else:
            assert cap is None and any("not slowing near obstacles" in e for e in f.log.events)



def test_a_guard_hold_pushed_back_for_the_braking_leaves_room_for_its_overshoot():
    """At 1.3 m/s toward a wall 0.45 m ahead, with a post 1.6 m behind: the hold pushed back
    for the braking must keep room where the vehicle overshoots it on the way back, not only
    at the hold point itself.

    Why: generated forest seed 7 (Trilha's SITL, PX4-calibrated response, x2, at 3185e39): a
    hold pushed 1 m straight back, 0.49 m from a trunk behind (from the vehicle's centre),
    was overshot by 0.22 m on the way back, into that trunk."""
    def boxes(xs, ys):
        return np.array([[x, y, z] for x in xs for y in ys for z in np.arange(0.55, 2.5, 0.1)])

    here, velocity = np.array([5.0, 5.0, 1.5]), np.array([1.3, 0.0, 0.0])
    centres = np.vstack([boxes([5.5], np.arange(4.05, 6.0, 0.1)), boxes([3.32], [4.95, 5.05])])
    point = guard.pushed_out(here, centres, 0.1, 0.6, velocity_m_s=velocity)
    move = point - here
    assert move[0] < -0.1, point  # pushed back from the wall ...
    past = point + guard.HOLD_OVERSHOOT_M * move / np.linalg.norm(move)
    room, _ = guard.box_distances(np.array([point, past]), centres, 0.05)
    assert room.min() >= 0.3 + 0.15, (point, room)  # ... with room for the robot where it overshoots
