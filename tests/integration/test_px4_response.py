"""Trilha's SITL, with its default response, follows the same setpoints the way PX4 SIH does.

The same manoeuvre sequence (`companion.response`: hover, 2 m position step, a cruise at
1 m/s that stops dead, a turn at speed, a climb and a descent) goes through PX4 SIH and
through Trilha's SITL; their distances from the setpoint must agree within the tolerances
below, and the old ideal response must not (so the comparison can fail). PX4 is found as
`tests/integration/px4_runner.py` says.

Tolerances (PX4 SIH's own run-to-run spread on this sequence is about 2x per phase, and
its step's 90% rise time was 2.38, 2.38 and 3.18 s in three runs, the start wandering under it):
- the 2 m position step's 90% rise time within 1.0 s of PX4's (its position loop gain: a
  gain twice PX4's rises in about 1.2 s);
- the mean over phases of the p95 distance from the setpoint within 0.5x-2x of PX4's.
"""

from __future__ import annotations

import numpy as np

from companion.response import PHASES, fly_with
from tests.integration.px4_runner import require_runner


def _mean_p95(analysis: dict) -> float:
    return float(np.mean([analysis[p]["p95_m"] for p in PHASES]))


def test_sitl_responds_like_px4_and_the_ideal_response_does_not():
    require_runner("the PX4 response comparison")
    px4 = fly_with("px4")
    sitl = fly_with("sitl", seed=1, sitl_speed=3.0)
    ideal = fly_with("sitl-ideal", sitl_speed=3.0)
    detail = {"px4": px4, "sitl": sitl}
    assert px4["step_rise_90_s"] is not None and sitl["step_rise_90_s"] is not None, detail
    assert abs(sitl["step_rise_90_s"] - px4["step_rise_90_s"]) <= 1.0, detail
    ratio = _mean_p95(sitl) / _mean_p95(px4)
    assert 0.5 <= ratio <= 2.0, (ratio, detail)
    assert _mean_p95(ideal) < 0.5 * _mean_p95(px4), (ideal, px4)
