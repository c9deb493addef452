"""Time parametrisation: a path in metres becomes a trajectory a vehicle can follow.

Speed along the path is limited by the cruise speed, by the tangential acceleration
(forward and backward passes, so the vehicle starts and stops at rest) and by the
lateral acceleration in curves (v <= sqrt(a_lat / curvature)). This is what lets the
companion stream continuous setpoints instead of stopping at every waypoint, the weak
point of the dissertation's real flights (Sec. 6, Tables 6.12-6.13).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

DEFAULT_SPEED_M_S = 1.0
DEFAULT_ACCEL_M_S2 = 0.5
DEFAULT_LATERAL_ACCEL_M_S2 = 0.5


@dataclass(frozen=True)
class TrajectorySample:
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    yaw_deg: float  # ENU heading of the velocity: 0 = east, 90 = north
    acceleration_m_s2: np.ndarray | None = None  # None: the trajectory carries none


@dataclass(frozen=True)
class Trajectory:
    """Positions, velocities and accelerations at increasing times; linear interpolation
    between them. The accelerations are the feed-forward an autopilot needs to hold a turn
    without lagging outside it."""

    times_s: np.ndarray  # (N,)
    positions_m: np.ndarray  # (N, dims)
    velocities_m_s: np.ndarray  # (N, dims)
    accelerations_m_s2: np.ndarray | None = None  # (N, dims)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    def sample(self, t_s: float) -> TrajectorySample:
        t = float(np.clip(t_s, 0.0, self.duration_s))
        i = int(np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0, len(self.times_s) - 2)) \
            if len(self.times_s) > 1 else 0
        acc_table = self.accelerations_m_s2
        if len(self.times_s) == 1:
            pos, vel = self.positions_m[0], self.velocities_m_s[0]
            acc = None if acc_table is None else acc_table[0]
        else:
            t0, t1 = self.times_s[i], self.times_s[i + 1]
            a = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
            pos = (1 - a) * self.positions_m[i] + a * self.positions_m[i + 1]
            vel = (1 - a) * self.velocities_m_s[i] + a * self.velocities_m_s[i + 1]
            acc = None if acc_table is None else (1 - a) * acc_table[i] + a * acc_table[i + 1]
        # Heading from the path direction, so it stays defined while starting or stopping.
        j = min(i + 1, len(self.positions_m) - 1)
        direction = self.positions_m[j] - self.positions_m[max(j - 1, 0)]
        yaw = float(np.degrees(np.arctan2(direction[1], direction[0]))) if np.linalg.norm(direction[:2]) > 1e-9 else 0.0
        return TrajectorySample(np.array(pos), np.array(vel), yaw, None if acc is None else np.array(acc))

    def ahead(self, t_s: float) -> tuple[np.ndarray, np.ndarray, int]:
        """The path from time `t_s` on: its points (the sample at `t_s`, then every stored
        point after it), their arc lengths from the first, and the index in `positions_m`
        of the second (the first stored one)."""
        first = int(np.searchsorted(self.times_s, t_s, side="right"))
        pts = np.vstack([self.sample(t_s).position_m, self.positions_m[first:]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        return pts, s, first


MAX_STEP_M = 0.1


def _densify(points: np.ndarray, max_step_m: float) -> np.ndarray:
    """Split every segment longer than `max_step_m` evenly; existing points are kept."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    if seg.max() <= max_step_m:
        return points
    out = [points[:1]]
    for a, b, length in zip(points[:-1], points[1:], seg):
        n = max(int(np.ceil(length / max_step_m)), 1)
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.vstack(out)


def _curvature(points: np.ndarray) -> np.ndarray:
    """Discrete curvature at each point (1/m) from the circle through its neighbours."""
    n = len(points)
    kappa = np.zeros(n)
    if n < 3:
        return kappa
    a = points[1:-1] - points[:-2]
    b = points[2:] - points[1:-1]
    c = points[2:] - points[:-2]
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
    if points.shape[1] == 2:
        cross = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    else:
        cross = np.linalg.norm(np.cross(a, b), axis=1)
    denom = la * lb * lc
    kappa[1:-1] = np.where(denom > 1e-12, 2.0 * cross / np.maximum(denom, 1e-12), 0.0)
    return kappa


def time_parametrise(
    path_m: np.ndarray,
    speed_m_s: float = DEFAULT_SPEED_M_S,
    accel_m_s2: float = DEFAULT_ACCEL_M_S2,
    lateral_accel_m_s2: float = DEFAULT_LATERAL_ACCEL_M_S2,
    start_speed_m_s: float = 0.0,
    speed_cap: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Trajectory:
    """A trajectory along `path_m` within the speed and acceleration limits, ending at rest.

    It starts at rest, or at `start_speed_m_s` (capped by the limits) when it continues a
    motion, as a replan spliced into a flight does. `speed_cap`: a further limit per point
    (points (N, 3) in, speeds (N,) out), such as a slower speed near obstacles.
    """
    if speed_m_s <= 0 or accel_m_s2 <= 0 or lateral_accel_m_s2 <= 0:
        raise ValueError("speed and acceleration limits must be positive")
    pts = np.asarray(path_m, dtype=float)
    if len(pts) > 1:  # drop repeated points, which have no direction
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        pts = pts[keep]
    if len(pts) == 1:
        return Trajectory(np.zeros(1), pts.copy(), np.zeros_like(pts), np.zeros_like(pts))
    pts = _densify(pts, MAX_STEP_M)  # speed is profiled per point: long segments need points
    ds = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    kappa = _curvature(pts)
    v_max = np.minimum(speed_m_s, np.sqrt(lateral_accel_m_s2 / np.maximum(kappa, 1e-9)))
    if speed_cap is not None:
        v_max = np.minimum(v_max, np.maximum(np.asarray(speed_cap(pts), dtype=float), 1e-3))
    # A point where the path turns back (by more than 90 degrees) is a stop: the curvature
    # of three nearly collinear points that reverse is ~0, which would pass it at speed.
    steps = np.diff(pts, axis=0) / ds[:, None]
    v_max[1:-1][np.einsum("ij,ij->i", steps[:-1], steps[1:]) < 0.0] = 0.0
    v = v_max.copy()
    v[0] = min(max(start_speed_m_s, 0.0), v_max[0])
    v[-1] = 0.0
    for i in range(1, len(v)):  # accelerate
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * accel_m_s2 * ds[i - 1]))
    for i in range(len(v) - 2, 0, -1):  # brake (the start speed is given, not chosen)
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * accel_m_s2 * ds[i]))
    # Uniform acceleration between the points' speeds; a segment between two stops (a path
    # that hooks back and forth, each turn a stop) has no such speed, and took 1e8 s: the
    # vehicle parked there. It is flown accelerating and braking over its length instead.
    dt = np.minimum(2.0 * ds / np.maximum(v[:-1] + v[1:], 1e-9), 2.0 * np.sqrt(ds / accel_m_s2))
    times = np.concatenate([[0.0], np.cumsum(dt)])
    tangents = np.gradient(pts, axis=0)
    norms = np.linalg.norm(tangents, axis=1, keepdims=True)
    tangents = np.where(norms > 1e-12, tangents / np.maximum(norms, 1e-12), 0.0)
    velocities = tangents * v[:, None]
    # The derivative of the velocity profile: along the path within `accel_m_s2`, across it
    # v^2 * curvature within `lateral_accel_m_s2` (the speed limit above saw to both); the
    # clip only trims what the discrete derivative adds at the ends and at sharp corners.
    accelerations = np.gradient(velocities, times, axis=0) if len(times) > 2 else np.zeros_like(velocities)
    accelerations[-1] = 0.0  # at rest at the end
    limit = math.hypot(accel_m_s2, lateral_accel_m_s2)
    size = np.linalg.norm(accelerations, axis=1, keepdims=True)
    accelerations = np.where(size > limit, accelerations * (limit / np.maximum(size, 1e-12)), accelerations)
    return Trajectory(times, pts, velocities, accelerations)


def splice(old: Trajectory, from_s: float, until_s: float, new: Trajectory) -> Trajectory:
    """`old` from its time `from_s` to `until_s`, then `new`, as one trajectory whose time 0
    is `old`'s `from_s`.

    A replan starts where the old trajectory will be when the plan is ready; until then
    the vehicle keeps following the old one, instead of its setpoint jumping ahead to the
    new start and waiting there. `new` should start at `old.sample(until_s)`.
    """
    if until_s <= from_s:
        return new
    inside = (old.times_s > from_s) & (old.times_s < until_s)
    head = [old.sample(from_s), *(old.sample(t) for t in old.times_s[inside])]
    times = np.concatenate([[from_s], old.times_s[inside]]) - from_s
    dims = old.positions_m.shape[1]

    def accel(sample):
        return np.zeros(dims) if sample.acceleration_m_s2 is None else sample.acceleration_m_s2

    new_acc = new.accelerations_m_s2 if new.accelerations_m_s2 is not None else np.zeros_like(new.positions_m)
    return Trajectory(
        np.concatenate([times, new.times_s + (until_s - from_s)]),
        np.vstack([[s.position_m for s in head], new.positions_m]),
        np.vstack([[s.velocity_m_s for s in head], new.velocities_m_s]),
        np.vstack([[accel(s) for s in head], new_acc]),
    )
