"""The setpoint stream: a thread of its own sending the decision loop's reference at a fixed rate.

Why a thread: on the event loop the 20 Hz stream shared its turns with MAVSDK's telemetry
callbacks, frame decoding and the hand-offs of the mapping and planning workers, and its
period jittered by up to 49 ms (p99) in real-time flights. Here a thread sleeps to absolute
deadlines and calls MAVSDK's blocking setter (a ctypes call that releases the GIL), so a
tick waits at most for the GIL, which worker threads hand back every millisecond.

The decision loop stays the only writer of the flight's state: it publishes an immutable
`Reference` (follow this trajectory, hold it at this time, or hold this point) and the
thread samples it at the vehicle's "now". If the loop falls silent (blocked, or dead), the
thread holds the trajectory where it is rather than fly on along a path nobody checks.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from planners.trajectory import Trajectory

_ZERO = np.zeros(3)
_YAW_FROM_PATH_ABOVE_M_S = 0.2  # below this ground speed the path's direction is noise: keep the yaw


@dataclass(frozen=True)
class Reference:
    """What the setpoints follow until the decision loop publishes the next one.

    `trajectory` with `frozen_at_s` None: follow it, trajectory time = vehicle time - `t0_s`.
    `trajectory` with `frozen_at_s`: hold it at that trajectory time (waiting, stalled).
    No trajectory: hold `hold_point_m`. `answers_frame_wall` is the arrival (perf_counter)
    of the depth frame whose blockage this trajectory answers, for the replan latency.
    """

    trajectory: Trajectory | None = None
    t0_s: float = 0.0
    frozen_at_s: float | None = None
    hold_point_m: np.ndarray | None = None
    yaw_deg: float = 0.0
    answers_frame_wall: float | None = None
    # Slowed down (`rate` < 1): from vehicle time `anchor_s` on, trajectory time runs at
    # `rate` (the vehicle flies into space it has not seen yet).
    rate: float = 1.0
    anchor_s: float | None = None
    # Held (frozen or at a hold point): the yaw to turn through, ((vehicle time s, yaw deg),
    # ...) in order, interpolated the short way round between them (a look along a lane).
    yaw_track: tuple = ()

    def _held_yaw(self, now_s: float) -> float:
        if not self.yaw_track:
            return self.yaw_deg
        times = np.array([t for t, _ in self.yaw_track], dtype=float)
        yaws = np.unwrap(np.radians([y for _, y in self.yaw_track]))
        return float((np.degrees(np.interp(now_s, times, yaws)) + 180.0) % 360.0 - 180.0)

    def trajectory_time(self, now_s: float) -> float:
        if self.anchor_s is None or self.rate == 1.0:
            return now_s - self.t0_s
        return (self.anchor_s - self.t0_s) + (now_s - self.anchor_s) * self.rate

    def setpoint(self, now_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(position m, velocity feed-forward m/s, yaw deg), ENU, at vehicle time `now_s`."""
        return self.setpoint_with_acceleration(now_s)[:3]

    def setpoint_with_acceleration(self, now_s: float) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """The setpoint and its acceleration feed-forward (m/s^2, ENU; zero while holding)."""
        if self.trajectory is None:
            return self.hold_point_m, _ZERO, self._held_yaw(now_s), _ZERO
        if self.frozen_at_s is not None:
            return self.trajectory.sample(self.frozen_at_s).position_m, _ZERO, self._held_yaw(now_s), _ZERO
        tau = self.trajectory_time(now_s)
        sample = self.trajectory.sample(tau)
        velocity = sample.velocity_m_s * self.rate
        acceleration = _ZERO if sample.acceleration_m_s2 is None else sample.acceleration_m_s2 * self.rate ** 2
        yaw = self.yaw_deg
        if np.linalg.norm(velocity[:2]) > _YAW_FROM_PATH_ABOVE_M_S:
            yaw = _yaw_ahead_deg(self.trajectory, tau, sample)
        return sample.position_m, velocity, yaw, acceleration

    def frozen(self, now_s: float) -> "Reference":
        """This reference held where it is at `now_s`."""
        if self.trajectory is None or self.frozen_at_s is not None:
            return self
        _, _, yaw = self.setpoint(now_s)
        return dataclasses.replace(self, frozen_at_s=self.trajectory_time(now_s), yaw_deg=yaw)


YAW_LOOKAHEAD_S = 1.0  # the camera faces where the path will be, so it sees a turn before it


def _yaw_ahead_deg(trajectory: Trajectory, tau: float, sample) -> float:
    """Heading towards the path `YAW_LOOKAHEAD_S` ahead (the path's own direction if that
    point is too close to tell)."""
    ahead = trajectory.sample(tau + YAW_LOOKAHEAD_S).position_m - sample.position_m
    if np.linalg.norm(ahead[:2]) < 0.2:
        return sample.yaw_deg
    return float(np.degrees(np.arctan2(ahead[1], ahead[0])))


class SetpointStream:
    """Sends `reference.setpoint_with_acceleration(clock.now())` through
    `send(position, velocity, yaw, acceleration)` every `1 / rate_hz` vehicle seconds, and
    at least that often in wall seconds.

    `on_sent(wall_s, vehicle_s, reference)` is called after each successful send (for logs);
    it runs on this thread, so it must only append to lists.
    """

    def __init__(self, send: Callable[[np.ndarray, np.ndarray, float, np.ndarray], None], clock, rate_hz: float,
                 on_sent: Callable[[float, float, Reference], None] | None = None,
                 silent_after_periods: float = 4.0, silent_after_min_s: float = 0.1):
        self._send = send
        self._clock = clock
        self.period_s = 1.0 / rate_hz
        self._on_sent = on_sent
        self._silent_periods = silent_after_periods
        self._silent_min_s = silent_after_min_s
        self._reference = Reference()
        self._published_wall = time.perf_counter()
        self._frozen: tuple[float, Reference] | None = None  # (vehicle time, held reference)
        self._lock = threading.Lock()  # publish vs the thread's read: reference and freeze together
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0
        self.send_errors = 0
        self.last_error: str | None = None
        self.loop_silences = 0  # times the decision loop fell silent and the stream held

    # --- from the decision loop ------------------------------------------------------

    def publish(self, reference: Reference) -> None:
        with self._lock:
            self._published_wall = time.perf_counter()
            self._reference = reference
            self._frozen = None

    def held_for_s(self) -> float:
        """Vehicle seconds the stream has been holding on its own for a silent loop (0 if not):
        the loop shifts its trajectory by this much before it publishes again, so the
        vehicle resumes from where it held instead of jumping ahead."""
        with self._lock:
            frozen = self._frozen
        return 0.0 if frozen is None else max(self._clock.now() - frozen[0], 0.0)

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="setpoint-stream", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- the thread ------------------------------------------------------------------

    def _vehicle_period_wall_s(self) -> float:
        """One period of vehicle time, in wall seconds."""
        return self.period_s / max(self._clock.rate, 1e-3)

    def _wall_period_s(self) -> float:
        # Never slower than `period_s` of wall time: an autopilot takes OFFBOARD only while
        # setpoints arrive, and an underestimated rate must not starve it.
        return min(self._vehicle_period_wall_s(), self.period_s)

    def _current(self, now_s: float) -> Reference:
        silent_s = max(self._silent_periods * self._vehicle_period_wall_s(), self._silent_min_s)
        with self._lock:
            if time.perf_counter() - self._published_wall <= silent_s:
                return self._reference
            if self._frozen is None:
                if self._reference.trajectory is not None:
                    self.loop_silences += 1
                self._frozen = (now_s, self._reference.frozen(now_s))
            return self._frozen[1]

    def _run(self) -> None:
        next_due = time.perf_counter()
        while not self._stop.is_set():
            now_s = self._clock.now()
            reference = self._current(now_s)
            try:
                self._send(*reference.setpoint_with_acceleration(now_s))
            except Exception as exc:  # MAVSDK's OffboardError, a closed link: counted, reported
                self.send_errors += 1
                self.last_error = str(exc)
            else:
                self.sent += 1
                if self._on_sent is not None:
                    self._on_sent(time.perf_counter(), now_s, reference)
            # A fixed rate: the next tick is due one period after the last one was due, not
            # after this one's work; a tick missed by a whole period is dropped.
            period = self._wall_period_s()
            next_due += period
            delay = next_due - time.perf_counter()
            if delay < -period:
                next_due, delay = time.perf_counter(), 0.0
            if delay > 0:
                self._stop.wait(delay)
