"""The companion flies PX4's own SITL (SIH physics) through the follower, and the referee finds no collision.

Judged at PX4's estimate (the follower renders and referees there, as a vehicle whose
estimate is right). Judged at SIH's ground truth (`trilha bench flights --autopilot px4`,
its default `--judge truth`), where the estimate the companion flies on is 0.8-1.2 m (p95)
off the truth, 8 flights at a4497da hit no obstacle but 2 touched a face of the operating
area, which no camera sees (docs/results/flights-px4-truth-keyframes-a4497da/, issue 17):
not yet a gate.

PX4 is started for each flight through its runner (`tests/integration/px4_runner.py` says
how it is found, and what happens where there is none).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from companion import px4_sitl
from tests.integration.px4_runner import require_runner


@pytest.fixture
def px4(tmp_path):
    runner = require_runner("the PX4 flights")
    vehicle = px4_sitl.start(workdir=tmp_path / "px4", runner=runner)
    yield vehicle
    vehicle.stop()


# Both worlds are gates. indoor-unstructured-3d was an expected failure while PX4's estimate
# slid 0.8-0.9 m on landing beside the goal's block (2 landings in 18 flights touched it);
# since the follower parks a vehicle at touch-down and the companion descends under offboard
# control, 17 of 17 PX4 flights there had been clean (9aa3410..103ea57). Then a thin shelf
# by the goal, which the camera never had in view from a turn that climbed under it, was
# hit in 2 of 9 flights at ffd9bca (an expected failure until the blind sweep,
# `companion.blind_sweep`: 8 of 8 clean since, 0.13-1.36 m from the shelf).
@pytest.mark.parametrize("world", ["indoor-unstructured-3d", "forest-3d"])
def test_companion_flies_px4_without_collision(tmp_path, px4, world):
    report = tmp_path / "report.json"
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--world", world, "--follow", px4_sitl.GCS_URL,
                          "--connect", px4_sitl.OFFBOARD_URL, "--report", str(report), "--png", ""],
                         capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert report.exists(), (out.stderr[-3000:], px4.console_tail())
    data = json.loads(report.read_text())
    summary = (data["events"][-15:], data["failsafes"], data["error"], data.get("tracking"))
    assert data["collisions"] == [], summary
    assert data["reached_goal"] and data["landed"], summary
    assert data["min_clearance_m"] > 0, summary
    referee = json.loads((tmp_path / "report-referee.json").read_text())
    assert referee["autopilot"] == [1, 1]  # it was PX4 that flew: the follower heard system 1
    assert not referee["telemetry_stale"], referee["telemetry_stale"]
    # The report measured how PX4 tracked its setpoints over the whole flight.
    assert data["tracking"]["samples"] > 200
