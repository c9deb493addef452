"""The companion flies PX4's own SITL (SIH physics) through the follower, and the referee finds no collision.

Judged where the vehicle really is (SIH's ground truth), as a vehicle flies indoors: PX4's
EKF2 on the visual odometry that the follower makes from the truth, drifting with the
distance flown (`sitl.visual_odometry`), GPS not fused. The camera sees from the truth and
the companion places what it sees at PX4's estimate. On SIH's simulated GPS instead, the
estimate stands 0.9-1.1 m (p95) off the truth, more than the room beside
indoor-unstructured-3d's goal, and 9 of 40 flights judged at the truth touched something
(docs/results/flights-px4-x1-truth-grid-738bf66/): that is measured by `trilha bench flights
--autopilot px4 --position-source gps`, not gated here.

PX4 is started for each flight through its runner (`tests/integration/px4_runner.py` says
how it is found, and what happens where there is none).
"""

from __future__ import annotations

import json
import sys

import pytest

from companion.bench_flights import fly_on_px4
from tests.integration.px4_runner import require_runner


# (Judged at PX4's estimate, as this test was until the follower gave PX4 visual odometry,
# 17 of 17 indoor-unstructured-3d flights had been clean since the blind sweep,
# `companion.blind_sweep`: the estimate's own frame hid what the truth hits.)
# indoor-unstructured-3d is an expected failure, reported as such (never a silent pass):
# the hanging block over its start area, which the camera below it has not fully seen when
# the vehicle climbs beside it, was hit in 2 of 16 flights on visual odometry (d9e1872..,
# the estimate within 0.1-0.3 m; issue 17). Since the blind-climb rule (f9adfad) it was not
# hit in 9 flights, but the shelf by the goal was hit once in 4 flights of an earlier form
# of the rule (b65a2a0): too few flights to make it a gate. forest-3d is a gate.
@pytest.mark.parametrize("world", [
    pytest.param("indoor-unstructured-3d", marks=pytest.mark.xfail(
        reason="overhangs the camera sees late: the hanging block hit in 2 of 16 PX4 flights at d9e1872, "
               "0 of 9 at f9adfad; the shelf by the goal once in 4 at b65a2a0", strict=False)),
    "forest-3d"])
def test_companion_flies_px4_on_visual_odometry_without_collision_at_the_truth(tmp_path, world):
    require_runner("the PX4 flights")
    report = tmp_path / "report.json"
    demo = [sys.executable, "-m", "companion", "demo", "--world", world, "--report", str(report), "--png", ""]
    data = fly_on_px4(demo, 1.0, report, timeout_s=600, judge="truth", position_source="vision")
    assert report.exists(), data.get("error")
    summary = (data["events"][-15:], data["failsafes"], data["error"], data.get("tracking"))
    assert data["judged_at"] == "truth", data["judged_at"]
    assert data["collisions"] == [], summary
    assert data["reached_goal"] and data["landed"], summary
    assert data["min_clearance_m"] > 0, summary
    # PX4 flew on the odometry: its estimate within the camera's drift of the truth, not GPS's metre.
    assert data["estimate_error_m"]["p95"] < 0.6, data["estimate_error_m"]
    referee = json.loads((tmp_path / "report-referee.json").read_text())
    assert referee["autopilot"] == [1, 1]  # it was PX4 that flew: the follower heard system 1
    assert referee["visual_odometry"]["sent"] > 500, referee["visual_odometry"]  # 25 Hz over the flight
    assert not referee["telemetry_stale"], referee["telemetry_stale"]
    # The report measured how PX4 tracked its setpoints over the whole flight.
    assert data["tracking"]["samples"] > 200
