"""How well the vehicle followed its setpoints: error along and across the path, by phase.

Pure: it takes the flight log's setpoints and the positions read back when each went
out, and says how far the vehicle was from what it was asked, split into the phases
where autopilots differ (cruising straight, turning, climbing, held or stopping). This
is what sizes the tracking margin and tells one autopilot from another.
"""

from __future__ import annotations

import numpy as np

MOVING_ABOVE_M_S = 0.2  # a setpoint slower than this is a hold or a stop
TURN_ABOVE_DEG_S = 20.0  # the setpoint's heading turning faster than this is a turn
CLIMB_ABOVE_M_S = 0.3  # vertical setpoint speed above this is a climb or a descent

FOLLOW, FROZEN, HOLD = 0, 1, 2  # the reference's kind, as `FlightLog.setpoints` records it


def _stats(values: np.ndarray, prefix: str) -> dict:
    if not len(values):
        return {f"{prefix}_p50_m": None, f"{prefix}_p95_m": None, f"{prefix}_max_m": None}
    return {f"{prefix}_p50_m": round(float(np.percentile(values, 50)), 3),
            f"{prefix}_p95_m": round(float(np.percentile(values, 95)), 3),
            f"{prefix}_max_m": round(float(np.max(values)), 3)}


def tracking_errors(setpoints, track) -> dict:
    """`setpoints` (N, 8): t, setpoint xyz, velocity xyz, kind; `track` (N, 4): t, xyz, the
    position read when each setpoint went out. Distances in metres; "along" is positive
    ahead of the setpoint, negative behind it."""
    sp = np.asarray(setpoints, dtype=float).reshape(-1, 8)
    tr = np.asarray(track, dtype=float).reshape(-1, 4)
    n = min(len(sp), len(tr))
    if n < 2:
        return {"samples": n}
    sp, tr = sp[:n], tr[:n]
    ok = np.isfinite(sp[:, 1:7]).all(axis=1) & np.isfinite(tr[:, 1:]).all(axis=1)
    sp, tr = sp[ok], tr[ok]
    t, position_sp, velocity_sp, kind = sp[:, 0], sp[:, 1:4], sp[:, 4:7], sp[:, 7].astype(int)
    error = tr[:, 1:] - position_sp
    distance = np.linalg.norm(error, axis=1)
    speed = np.linalg.norm(velocity_sp, axis=1)
    moving = (kind == FOLLOW) & (speed > MOVING_ABOVE_M_S)
    unit = np.zeros_like(velocity_sp)
    unit[moving] = velocity_sp[moving] / speed[moving, None]
    along = np.einsum("ij,ij->i", error, unit)
    across = np.linalg.norm(error - along[:, None] * unit, axis=1)
    # Heading rate of the horizontal setpoint velocity (deg/s), for the turns.
    heading = np.unwrap(np.arctan2(velocity_sp[:, 1], velocity_sp[:, 0]))
    dt = np.maximum(np.gradient(t), 1e-3)
    turn_rate = np.degrees(np.abs(np.gradient(heading) / dt))
    horizontal = np.linalg.norm(velocity_sp[:, :2], axis=1) > MOVING_ABOVE_M_S
    turning = moving & horizontal & (turn_rate > TURN_ABOVE_DEG_S)
    climbing = moving & (np.abs(velocity_sp[:, 2]) > CLIMB_ABOVE_M_S)
    straight = moving & ~turning & ~climbing
    held = ~moving
    out = {"samples": int(len(t)), **_stats(distance, "error"), **_stats(distance[moving], "moving_error"),
           **_stats(across[moving], "across"),
           "along_p5_m": round(float(np.percentile(along[moving], 5)), 3) if moving.any() else None,
           "along_p95_m": round(float(np.percentile(along[moving], 95)), 3) if moving.any() else None}
    for name, mask in (("straight", straight), ("turn", turning), ("climb", climbing), ("held", held)):
        out[f"{name}_share"] = round(float(mask.mean()), 3)
        out.update(_stats(distance[mask], name))
    return out


class TrackingMonitor:
    """The vehicle's recent distance from its setpoints, as it flies: what the planning
    margin must cover on this autopilot. Appended from the setpoint stream's thread
    (a deque append is atomic), read on the decision loop."""

    def __init__(self, window_s: float = 20.0, max_samples: int = 4000):
        from collections import deque

        self.window_s = window_s
        self._samples: "deque[tuple[float, float, float]]" = deque(maxlen=max_samples)

    def add(self, t_s: float, setpoint_m, position_m, speed_m_s: float = 0.0) -> None:
        """One sample: the distance from the setpoint, and the setpoint's speed then."""
        distance = float(np.linalg.norm(np.asarray(position_m, dtype=float) - np.asarray(setpoint_m, dtype=float)))
        if np.isfinite(distance):
            self._samples.append((t_s, distance, float(speed_m_s) if np.isfinite(speed_m_s) else 0.0))

    def percentile_m(self, now_s: float, q: float = 95.0, min_samples: int = 20, window_s: float | None = None,
                     speeds_m_s: tuple[float, float] | None = None) -> float | None:
        """The q-th percentile of the distance over the last `window_s` (default: the
        monitor's), of samples whose setpoint speed is within `speeds_m_s` [lo, hi) if
        given; None with fewer than `min_samples`."""
        window = self.window_s if window_s is None else window_s
        lo, hi = speeds_m_s if speeds_m_s is not None else (-np.inf, np.inf)
        recent = [d for t, d, v in list(self._samples) if now_s - t <= window and lo <= v < hi]
        if len(recent) < min_samples:
            return None
        return float(np.percentile(recent, q))

    def slowing_helps(self, now_s: float, cruise_m_s: float, window_s: float = 60.0, min_samples: int = 40,
                      by: float = 0.85) -> bool:
        """Whether this vehicle tracks closer when its setpoint moves slower: the p95 error
        while moving at 0.2 m/s to 70% of the cruise speed is under `by` times the one at
        85% of it and above. True until both are measured (the cautious answer).

        Measured: PX4 SIH's error does not shrink with speed (p95 0.41 m at 0.4-0.7 m/s,
        0.40 m at 0.9-1.5 m/s, 40 flights), its estimate's drift is; slowing it near walls
        cost time and bought no clearance."""
        slow = self.percentile_m(now_s, window_s=window_s, min_samples=min_samples,
                                 speeds_m_s=(MOVING_ABOVE_M_S, 0.7 * cruise_m_s))
        fast = self.percentile_m(now_s, window_s=window_s, min_samples=min_samples,
                                 speeds_m_s=(0.85 * cruise_m_s, np.inf))
        return slow is None or fast is None or slow < by * fast


class SetpointCorrector:
    """The position to send so that the autopilot's own position loop pulls harder toward
    the setpoint: the setpoint moved on by `gain` times the vehicle's error plus a bounded
    integral of it, at most `max_m` in all.

    Why: PX4's position loop (MPC_XY_P 0.95 /s) leaves its estimate 0.5-0.6 m (p95) from a
    fixed setpoint in SIH, because the estimate keeps moving under it; the companion sees the
    same estimate and closes an outer loop on it. Measured on `companion.response`'s
    sequence, one PX4 SIH run per gain 0 / 1 / 2 (no integral): hover p95 0.59 / 0.50 /
    0.37 m, cruise 0.53 / 0.33 / 0.44 m, after a dead stop 1.09 / 0.56 / 0.42 m, but a 2 m
    position step overshoots 0.15 / 0.34 / 0.65 m; the companion's gain is 1.5. The
    wander is slow (periods of 5-10 s), which the proportional push alone leaves half in
    place: two runs each at gain 1.5 without / with an integral of 0.6 /s gave hover p95
    0.51, 0.35 / 0.32, 0.34 m and overshoot after a dead stop 0.79, 0.64 / 0.66, 0.43 m. The integral is
    bounded and starts again when the error jumps past `reset_above_m` (a new hold point,
    a new plan), so a lag that was meant is not carried into the next thing flown.

    While the setpoint moves (its velocity given, above `MOVING_ABOVE_M_S`), only the error
    across its direction is integrated. The lag along the path is the autopilot's response,
    not wander; integrated, it wound up along the leg and then pushed the vehicle off the
    path after the turn that ended the leg. Measured on PX4 SIH (indoor-unstructured-3d, at
    ffd9bca): after a leg east, the integral still pushed 0.15 m east as the path turned
    north, the vehicle came 0.13-0.22 m east of the path, and it met the shelf there. Nor
    is what one leg took in across pushed along the next: on PX4 SIH (indoor-unstructured-3d,
    at 6d47a29) the integral from a leg east pushed 0.2 m ahead along the last leg north to
    a goal 1 m from the north face, and the vehicle stopped 0.33 m past the goal, toward it."""

    def __init__(self, gain: float, integral_gain: float = 0.0, max_m: float = 0.5, integral_max_m: float = 0.3,
                 reset_above_m: float = 1.0):
        self.gain, self.integral_gain = gain, integral_gain
        self.max_m, self.integral_max_m, self.reset_above_m = max_m, integral_max_m, reset_above_m
        self._integral = np.zeros(3)
        self._last_t: float | None = None

    def __call__(self, t_s: float, setpoint_m, position_m, setpoint_velocity_m_s=None) -> np.ndarray:
        setpoint = np.asarray(setpoint_m, dtype=float)
        error = setpoint - np.asarray(position_m, dtype=float)
        if not np.all(np.isfinite(error)) or (self.gain <= 0 and self.integral_gain <= 0):
            return setpoint
        dt = 0.0 if self._last_t is None else float(np.clip(t_s - self._last_t, 0.0, 0.2))
        self._last_t = t_s
        if np.linalg.norm(error) > self.reset_above_m:
            self._integral[:] = 0.0
        elif self.integral_gain > 0:
            integrated = error
            if setpoint_velocity_m_s is not None:
                velocity = np.asarray(setpoint_velocity_m_s, dtype=float)
                speed = float(np.linalg.norm(velocity))
                if np.isfinite(speed) and speed > MOVING_ABOVE_M_S:
                    along = velocity / speed
                    integrated = error - float(error @ along) * along
                    # What an earlier leg took in across is along this one: dropped too.
                    self._integral -= float(self._integral @ along) * along
            self._integral += self.integral_gain * integrated * dt
            norm = float(np.linalg.norm(self._integral))
            if norm > self.integral_max_m:
                self._integral *= self.integral_max_m / norm
        push = self.gain * error + self._integral
        norm = float(np.linalg.norm(push))
        if norm > self.max_m:
            push *= self.max_m / norm
        return setpoint + push


class VelocityBiasEstimator:
    """How fast the autopilot's position estimate moves beyond its own velocity estimate,
    over the last `window_s`: the feed-forward to take off the velocity sent.

    Why: PX4's velocity loop holds its *velocity* estimate at the setpoint, while GPS
    corrections move its *position* estimate on their own. Read from a PX4 SIH ULog of a
    whole flight (indoor-unstructured-3d, default parameters), d/dt(position) - velocity of
    `vehicle_local_position` had a std of 0.19-0.23 m/s, p95 0.37-0.42 m/s per horizontal
    axis, and an autocorrelation of 0.8-0.9 at 1 s: a slow drift that PX4's position loop
    (MPC_XY_P 0.95 /s) leaves as 0.4 m of error and more, and that telemetry shows (the
    position and the velocity are both in LOCAL_POSITION_NED). Sending the velocity
    feed-forward less this drift makes the estimate move as asked. Samples are taken at
    the companion's clock; unchanged positions (no new telemetry) are skipped.
    """

    def __init__(self, window_s: float = 1.0, max_m_s: float = 0.6, max_samples: int = 400):
        from collections import deque

        self.window_s, self.max_m_s = window_s, max_m_s
        self._samples: "deque[tuple[float, np.ndarray, np.ndarray]]" = deque(maxlen=max_samples)

    def add(self, t_s: float, position_m, velocity_m_s) -> None:
        p, v = np.asarray(position_m, dtype=float), np.asarray(velocity_m_s, dtype=float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return
        if self._samples:
            last_t, last_p, _ = self._samples[-1]
            if t_s <= last_t or np.array_equal(p, last_p):
                return
        self._samples.append((float(t_s), p.copy(), v.copy()))

    def bias_m_s(self, now_s: float) -> np.ndarray:
        """d/dt(position) - velocity over the window, at most `max_m_s`; zero until the
        window is half full, or when telemetry has stopped."""
        recent = [s for s in list(self._samples) if now_s - s[0] <= self.window_s]
        if len(recent) < 4 or recent[-1][0] - recent[0][0] < 0.5 * self.window_s:
            return np.zeros(3)
        t = np.array([s[0] for s in recent])
        p = np.array([s[1] for s in recent])
        v = np.array([s[2] for s in recent])
        span = t[-1] - t[0]
        moved = (p[-1] - p[0]) / span
        flown = np.trapezoid(v, t, axis=0) / span
        bias = moved - flown
        norm = float(np.linalg.norm(bias))
        if not np.isfinite(norm):
            return np.zeros(3)
        return bias * (self.max_m_s / norm) if norm > self.max_m_s else bias
