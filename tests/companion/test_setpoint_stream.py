"""The setpoint stream's thread: what it samples, and what it does when the decision loop is silent."""

from __future__ import annotations

import threading
import time

import numpy as np

from companion.setpoint_stream import Reference, SetpointStream
from planners.trajectory import time_parametrise


class WallClock:
    """The vehicle's clock at real time (the SITL at --speed 1)."""

    rate = 1.0

    def __init__(self):
        self._t0 = time.perf_counter()

    def now(self):
        return time.perf_counter() - self._t0


def straight(length_m=20.0):
    return time_parametrise(np.array([[0.0, 0.0, 1.0], [length_m, 0.0, 1.0]]), speed_m_s=1.0)


def collect(n=10):
    sent, enough = [], threading.Event()

    def send(p, v, yaw, a):
        sent.append((time.perf_counter(), np.array(p), np.array(v), yaw, np.array(a)))
        if len(sent) >= n:
            enough.set()

    return sent, enough, send


def test_reference_samples_follow_hold_and_frozen():
    traj = straight()
    follow = Reference(traj, t0_s=10.0, yaw_deg=45.0)
    p, v, yaw = follow.setpoint(15.0)
    np.testing.assert_allclose(p, traj.sample(5.0).position_m)
    assert v[0] > 0 and yaw == traj.sample(5.0).yaw_deg
    frozen = follow.frozen(15.0)
    p2, v2, _ = frozen.setpoint(99.0)
    np.testing.assert_allclose(p2, p)
    assert np.allclose(v2, 0)
    hold = Reference(hold_point_m=np.array([1.0, 2.0, 3.0]), yaw_deg=10.0)
    p3, v3, yaw3 = hold.setpoint(0.0)
    np.testing.assert_allclose(p3, [1, 2, 3])
    assert np.allclose(v3, 0) and yaw3 == 10.0
    assert hold.frozen(5.0) is hold


def test_stream_sends_the_published_reference_at_its_rate():
    sent, enough, send = collect(n=12)
    clock = WallClock()
    logged = []
    stream = SetpointStream(send, clock, rate_hz=50.0, on_sent=lambda w, t, r: logged.append(r))
    reference = Reference(straight(), t0_s=0.0)
    stream.publish(reference)
    stream.start()
    try:
        for _ in range(40):  # keep the loop "alive" while the stream runs
            stream.publish(reference)
            if enough.wait(0.01):
                break
    finally:
        stream.stop()
    assert len(sent) >= 12 and stream.sent == len(sent) and stream.send_errors == 0
    assert all(r is reference for r in logged)
    xs = [s[1][0] for s in sent]
    assert all(b > a for a, b in zip(xs, xs[1:]))  # it follows the trajectory forward
    assert not stream.running


def test_silent_decision_loop_holds_the_trajectory_then_resumes_from_there():
    sent, _, send = collect()
    clock = WallClock()
    stream = SetpointStream(send, clock, rate_hz=100.0, silent_after_min_s=0.05)
    traj = straight()
    stream.publish(Reference(traj, t0_s=0.0))
    stream.start()
    try:
        time.sleep(0.4)  # the loop says nothing for 0.4 s
        held_s = stream.held_for_s()
        during = [s for s in sent if s[0] > sent[0][0] + 0.2]
    finally:
        stream.stop()
    assert stream.loop_silences == 1
    assert held_s > 0.2
    assert len(during) > 5
    assert all(np.allclose(s[2], 0) for s in during)  # held: no velocity
    assert np.ptp([s[1][0] for s in during]) < 1e-9  # ... and no motion
    stream.publish(Reference(traj, t0_s=held_s))
    assert stream.held_for_s() == 0.0


def test_refused_setpoints_are_counted_not_raised():
    def refuse(p, v, yaw, a):
        raise RuntimeError("offboard: NO_SYSTEM")

    stream = SetpointStream(refuse, WallClock(), rate_hz=100.0)
    stream.publish(Reference(hold_point_m=np.zeros(3)))
    stream.start()
    time.sleep(0.1)
    stream.stop()
    assert stream.send_errors > 0 and stream.sent == 0
    assert "NO_SYSTEM" in stream.last_error
