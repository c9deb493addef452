"""The SITL's estimate error: a vehicle that flies on a position estimate standing off and
wandering from its truth as PX4 SIH's does, applied at the MAVLink edge."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl.autopilot import Autopilot
from sitl.estimate_error import ESTIMATE_ERRORS, PX4_SIH_ESTIMATE, EstimateError
from sitl.mavlink_endpoint import MavlinkEndpoint
from sitl.vehicle import RESPONSES


def test_the_wander_spreads_and_moves_as_px4s_estimate_did():
    error = EstimateError(PX4_SIH_ESTIMATE, np.random.default_rng(1))
    dt, samples = 0.04, []
    for _ in range(100000):  # 67 min: many correlation times
        error.step(dt)
        samples.append(error.wander_m.copy())
    w = np.array(samples)
    # PX4 SIH, about the flight means (16 flights): std 0.17 / 0.19 / 0.36 m
    np.testing.assert_allclose(w.std(axis=0), [0.18, 0.18, 0.38], rtol=0.2)

    def change_p95(lag_s, axes):
        k = int(round(lag_s / dt))
        return float(np.percentile(np.linalg.norm(w[k:, axes] - w[:-k, axes], axis=1), 95))

    # ... within 1 s: 0.18 across, 0.19 up; within 5 s: 0.43-0.63 across, 0.72 up (p95)
    assert 0.13 < change_p95(1.0, [0, 1]) < 0.24 and 0.14 < change_p95(1.0, [2]) < 0.26
    assert 0.40 < change_p95(5.0, [0, 1]) < 0.65 and 0.55 < change_p95(5.0, [2]) < 0.85
    assert ESTIMATE_ERRORS["none"].is_zero and not PX4_SIH_ESTIMATE.is_zero


def _endpoint(offset):
    ap = Autopilot(np.array([2.0, 3.0, 0.0]), RESPONSES["px4"])
    error = EstimateError(ESTIMATE_ERRORS["none"], np.random.default_rng(0))
    error.boot_offset_m = np.asarray(offset, dtype=float)
    return ap, MavlinkEndpoint(ap, (47.0, 8.0, 400.0), estimate_error=error)


def test_the_vehicle_reports_its_estimate_and_flies_setpoints_on_it():
    ap, endpoint = _endpoint([0.3, -0.2, 0.5])
    parser = mavlink.MAVLink(None)
    local = parser.decode(bytearray(endpoint.message("LOCAL_POSITION_NED")))
    # ENU (2.3, 2.8, 0.5) as NED
    np.testing.assert_allclose([local.x, local.y, local.z], [2.8, 2.3, -0.5], atol=1e-6)
    sender = mavlink.MAVLink(None, srcSystem=255)
    msg = sender.set_position_target_local_ned_encode(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                      5.0, 4.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)
    endpoint.receive(msg.pack(sender), "peer")
    # the setpoint N 5, E 4, up 2 in the estimate's frame is flown at ENU (4, 5, 2) less the error
    np.testing.assert_allclose(ap._offboard_sp.position_m, [3.7, 5.2, 1.5], atol=1e-9)
