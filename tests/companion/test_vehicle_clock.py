"""The vehicle clock: estimated from frame stamps that arrive late, in bursts, or not at all."""

from __future__ import annotations

import numpy as np
import pytest

from companion.sensor_link import VehicleClock


class Wall:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _stream(clock, wall, speed, frames_hz, seconds, jitter_s=0.0, rng=None):
    """Frames stamped at `frames_hz` of vehicle time, the vehicle at `speed` x wall,
    each read up to `jitter_s` late."""
    t0_vehicle = clock.now() if clock.started else 0.0
    start_wall = wall.t
    for k in range(int(seconds * speed * frames_hz)):
        stamp = t0_vehicle + k / frames_hz
        wall.t = max(wall.t, start_wall + k / frames_hz / speed + (rng.uniform(0, jitter_s) if rng else 0.0))
        clock.observe(stamp)
    return stamp


@pytest.mark.parametrize("speed", [0.5, 1.0, 3.0, 5.0])
def test_the_rate_follows_the_vehicle_with_late_frames(speed):
    wall, rng = Wall(), np.random.default_rng(0)
    clock = VehicleClock(wall=wall)
    _stream(clock, wall, speed, frames_hz=10, seconds=8, jitter_s=0.08, rng=rng)
    assert clock.rate == pytest.approx(speed, rel=0.1)


def test_a_burst_after_a_stall_does_not_run_the_clock_ahead():
    """The CI failure: the loop stalled 1.5 s, then read 30 queued frames in 5 ms; the
    old estimate (the last 30 arrivals) said the vehicle ran ~600x the wall clock."""
    wall = Wall()
    clock = VehicleClock(wall=wall)
    last = _stream(clock, wall, 2.0, frames_hz=10, seconds=5)
    stall_start = wall.t
    wall.t += 1.5  # nothing read for 1.5 s; 30 frames (at x2, 10 Hz) queue up
    for k in range(1, 31):
        wall.t += 0.005 / 30
        clock.observe(last + k / 10)
    truth_now = last + (wall.t - stall_start) * 2.0
    assert clock.rate == pytest.approx(2.0, rel=0.25)
    wall.t += 0.5
    assert clock.now() == pytest.approx(truth_now + 1.0, abs=0.3)


def test_now_never_goes_back_and_a_reboot_restarts_it():
    wall = Wall()
    clock = VehicleClock(wall=wall)
    _stream(clock, wall, 1.0, frames_hz=10, seconds=8)
    seen = [clock.now()]
    wall.t += 0.5
    seen.append(clock.now())
    clock.observe(seen[0] + 0.1)  # a late frame, older than the extrapolation
    seen.append(clock.now())
    assert seen == sorted(seen)
    clock.observe(1.0)  # the vehicle rebooted: its clock starts again
    assert clock.now() == pytest.approx(1.0, abs=0.01)


def test_nonsense_stamps_are_ignored():
    wall = Wall()
    clock = VehicleClock(wall=wall)
    clock.observe(float("nan"))
    clock.observe(float("inf"))
    assert not clock.started and clock.now() == 0.0


def test_read_from_another_thread_while_frames_arrive():
    """The setpoint stream reads the clock on its own thread while the loop observes."""
    import threading

    clock = VehicleClock()
    stop, errors = threading.Event(), []

    def read():
        try:
            while not stop.is_set():
                clock.now()
        except Exception as exc:  # noqa: BLE001 - the failure this test looks for
            errors.append(exc)

    reader = threading.Thread(target=read)
    reader.start()
    for k in range(20000):
        clock.observe(k * 1e-3)
    stop.set()
    reader.join()
    assert not errors


def test_the_autopilot_stamps_outrank_late_frames():
    """Frames queued behind a starved sensor process arrive 20 s late; the autopilot's
    telemetry stamps keep the clock on the vehicle's time."""
    wall = Wall()
    clock = VehicleClock(wall=wall)
    for k in range(400):  # 10 s at x2: the autopilot at 40 Hz wall, frames 20 s behind it
        wall.t = 100.0 + k * 0.025
        clock.observe_autopilot(2.0 * (wall.t - 100.0) + 30.0)
        if k % 4 == 0:
            clock.observe(2.0 * (wall.t - 100.0) + 10.0)
    assert clock.source == "autopilot"
    assert clock.now() == pytest.approx(2.0 * (wall.t - 100.0) + 30.0, abs=0.1)
    assert clock.rate == pytest.approx(2.0, rel=0.05)
    wall.t += 5.0  # the autopilot falls silent: frames are the clock again
    clock.observe(2.0 * (wall.t - 100.0) + 29.9)
    assert clock.source == "frames"
