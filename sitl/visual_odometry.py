"""A visual-inertial odometry camera for a followed PX4 SIH vehicle (pure, sync).

Indoors a multicopter does not fly on GPS: it flies on visual(-inertial) odometry (a
tracking camera, or VIO on the companion), which reaches the autopilot as MAVLink
ODOMETRY and which EKF2 fuses as external vision (`EKF2_EV_CTRL`). PX4 SIH flies on its
simulated GPS, whose estimate stands a median 0.44 m and p95 1.1 m off the truth (mostly
in height): more than the room beside the goal in indoor-unstructured-3d. This module is
the missing sensor: it turns SIH's ground truth into the odometry such a camera reports,
with the error such a camera has. That error is not white: VIO drifts, and its drift
grows with the distance flown (a random walk in position, of `drift_m_per_sqrt_m` per
axis per square root of metre flown), plus a little white noise on every sample.
Defaults: 0.02 m/sqrt(m) (0.14 m per axis, 1 sigma, after 50 m, about 0.3 % of the
distance; published VIO drifts on drones run 0.1-1 %), 0.01 m and 0.03 m/s of noise.

The odometry is in the autopilot's local NED frame (its origin where it booted, north
aligned), so EKF2 takes it without a frame rotation (MAV_FRAME_LOCAL_NED). PX4 fuses it
once booted with `companion.px4_sitl.VISION_PARAMETERS`; `sitl.follow_server` puts it on
the wire as MAVLink ODOMETRY.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.frames import enu_to_ned

@dataclass(frozen=True)
class OdometryErrorParams:
    drift_m_per_sqrt_m: float = 0.02
    position_noise_m: float = 0.01
    velocity_noise_m_s: float = 0.03


@dataclass(frozen=True)
class OdometrySample:
    """One odometry sample in the autopilot's local NED frame."""
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    quaternion_wxyz: tuple[float, float, float, float]  # body FRD to local NED
    position_variance_m2: float
    velocity_variance_m2_s2: float


class VisualOdometry:
    """Truth in, drifting odometry out: `sample(truth_local_enu, velocity_enu, quaternion)`."""

    def __init__(self, rng: np.random.Generator, params: OdometryErrorParams = OdometryErrorParams()):
        self.rng, self.params = rng, params
        self.drift_enu_m = np.zeros(3)
        self.distance_m = 0.0
        self._last_truth: np.ndarray | None = None

    def sample(self, truth_local_enu_m, truth_velocity_enu_m_s, quaternion_wxyz) -> OdometrySample:
        truth = np.asarray(truth_local_enu_m, dtype=float)
        if self._last_truth is not None:
            step_m = float(np.linalg.norm(truth - self._last_truth))
            self.distance_m += step_m
            self.drift_enu_m += self.rng.normal(0.0, self.params.drift_m_per_sqrt_m * math.sqrt(step_m), 3)
        self._last_truth = truth
        p = self.params
        position = truth + self.drift_enu_m + self.rng.normal(0.0, p.position_noise_m, 3)
        velocity = np.asarray(truth_velocity_enu_m_s, dtype=float) + self.rng.normal(0.0, p.velocity_noise_m_s, 3)
        # What the camera says of its own uncertainty: the noise and the drift so far (1 sigma).
        drift_sigma_m = p.drift_m_per_sqrt_m * math.sqrt(self.distance_m)
        return OdometrySample(enu_to_ned(position), enu_to_ned(velocity), tuple(float(q) for q in quaternion_wxyz),
                              position_variance_m2=max(p.position_noise_m, 0.01) ** 2 + drift_sigma_m ** 2,
                              velocity_variance_m2_s2=max(p.velocity_noise_m_s, 0.01) ** 2)
