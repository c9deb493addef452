"""Where the SITL vehicle believes it is, against where it is: PX4's estimate error (pure, seeded).

A real vehicle flies on its estimate. PX4 SIH's estimate (EKF2 on simulated GPS, baro and
IMU) stands off SIH's ground truth by a median 0.4-0.6 m in flight, and it wanders: 0.7 m
(p95) of change within 5 s, mostly vertical. Trilha's SITL without this model reports its
truth, so a companion that places its map by the estimate can never be caught out on it.

The model, per ENU axis: a boot offset (the estimator settling before take-off, constant for
the flight) plus a first-order Gauss-Markov wander seen through a first-order low-pass (PX4's
estimate is smooth over a second: a bare Gauss-Markov process with the same spread moved
twice as far within 1 s, and kicked the vehicle about). Fitted on 16 PX4 SIH flights judged
at the truth (docs/results/flights-px4-truth, `truth_track`: estimate minus truth, whole
flights): flight means std 0.14 / 0.20 / 0.24 m (east / north / up); around them std 0.17 /
0.19 / 0.36 m, change within 1 s 0.18 m across (p95, both axes) and 0.19 m up, within 5 s
0.43-0.63 m across and 0.72 m up. The model gives std 0.18 / 0.18 / 0.39 m, 1 s 0.18 / 0.20 m,
5 s 0.49 / 0.68 m (`tests/sitl/test_estimate_error.py`).

The SITL applies it at its MAVLink edge, as an autopilot's estimator would stand between its
controller and the world: positions reported are truth + error, position setpoints are flown
at setpoint - error, and depth frames are stamped with the estimated camera pose while they
are rendered from the true one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EstimateErrorParams:
    boot_offset_std_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wander_std_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wander_tau_s: tuple[float, float, float] = (5.0, 5.0, 5.0)
    smoothing_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the low-pass's time constant (0: none)

    @property
    def is_zero(self) -> bool:
        return not any(self.boot_offset_std_m) and not any(self.wander_std_m)

    @property
    def horizontal_accuracy_m(self) -> float:
        """What an autopilot would report as the estimate's horizontal accuracy (GPS_RAW_INT
        h_acc): three standard deviations of the worse horizontal axis of the error this model
        makes (the boot offset and the low-passed wander, whose variance the low-pass cuts by
        tau / (tau + smoothing)). PX4 SIH reports 0.9 m; `PX4_SIH_ESTIMATE` gives 0.80 m."""
        spreads = []
        for axis in (0, 1):
            tau = max(self.wander_tau_s[axis], 1e-3)
            kept = tau / (tau + max(self.smoothing_s[axis], 0.0))
            spreads.append(self.boot_offset_std_m[axis] ** 2 + self.wander_std_m[axis] ** 2 * kept)
        return 3.0 * max(spreads) ** 0.5


PX4_SIH_ESTIMATE = EstimateErrorParams(boot_offset_std_m=(0.14, 0.20, 0.24),
                                       wander_std_m=(0.20, 0.20, 0.45),  # of the process before the low-pass
                                       wander_tau_s=(4.0, 4.0, 5.5),
                                       smoothing_s=(1.0, 1.0, 2.0))
ESTIMATE_ERRORS = {"none": EstimateErrorParams(), "px4": PX4_SIH_ESTIMATE}


class EstimateError:
    """The estimate's error (estimate minus truth, ENU m) at the time of the last `step`."""

    def __init__(self, params: EstimateErrorParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng
        self._std = np.asarray(params.wander_std_m, dtype=float)
        self._tau = np.maximum(np.asarray(params.wander_tau_s, dtype=float), 1e-3)
        self.boot_offset_m = rng.standard_normal(3) * np.asarray(params.boot_offset_std_m, dtype=float)
        self._smoothing = np.asarray(params.smoothing_s, dtype=float)
        self._process_m = rng.standard_normal(3) * self._std  # stationary from the start
        self.wander_m = self._process_m.copy()

    @property
    def offset_m(self) -> np.ndarray:
        return self.boot_offset_m + self.wander_m

    def step(self, dt_s: float) -> None:
        """Advance the wander by `dt_s` (exact discretisation of the Gauss-Markov process)."""
        if dt_s <= 0 or self.params.is_zero:
            return
        a = np.exp(-dt_s / self._tau)
        self._process_m = a * self._process_m + self._std * np.sqrt(1.0 - a * a) * self.rng.standard_normal(3)
        b = np.exp(-dt_s / np.maximum(self._smoothing, 1e-9))
        self.wander_m = b * self.wander_m + (1.0 - b) * self._process_m
