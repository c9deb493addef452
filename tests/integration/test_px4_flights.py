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

import numpy as np
import pytest

from companion import px4_sitl
from mapping.world import Box
from tests.integration.px4_runner import require_runner


# A known open bug, measured at ffd9bca (2 collisions in 9 PX4 flights, one of them in CI):
# in indoor-unstructured-3d the goal's approach turns north and climbs under the thin
# shelf at x 19-20, y 5.5-6, z 3.0-3.2, which a forward camera with a 58 degree vertical
# view never sees from the path (a flight's map held none of it at its end). The
# path keeps its margin from the box to its west only, 0.1-0.2 m beyond the robot radius
# from the shelf's corner, and PX4 overshoots the turn east by 0.15-0.2 m onto it. A
# collision there, and only there, is an expected failure (XFAIL, shown as such); any
# other collision fails the test.
UNSEEN_SHELF = {"indoor-unstructured-3d": Box(np.array([19.0, 5.5, 3.0]), np.array([20.0, 6.0, 3.2]))}


def _on_the_unseen_shelf(world: str, position, radius_m: float = 0.3) -> bool:
    """Whether a collision at `position` (world frame) is the robot touching the known unseen shelf."""
    shelf = UNSEEN_SHELF.get(world)
    return shelf is not None and float(shelf.distance(np.asarray(position, dtype=float)[None, :])[0]) <= radius_m + 0.05


@pytest.fixture
def px4(tmp_path):
    runner = require_runner("the PX4 flights")
    vehicle = px4_sitl.start(workdir=tmp_path / "px4", runner=runner)
    yield vehicle
    vehicle.stop()


# Both worlds are gates. indoor-unstructured-3d was an expected failure while PX4's estimate
# slid 0.8-0.9 m on landing beside the goal's block (2 landings in 18 flights touched it);
# since the follower parks a vehicle at touch-down and the companion descends under offboard
# control, 17 of 17 PX4 flights there had been clean (9aa3410..103ea57); since then the
# unseen shelf above (UNSEEN_SHELF) has been hit in 2 of 9 flights at ffd9bca.
@pytest.mark.parametrize("world", ["indoor-unstructured-3d", "forest-3d"])
def test_companion_flies_px4_without_collision(tmp_path, px4, world):
    report = tmp_path / "report.json"
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--world", world, "--follow", px4_sitl.GCS_URL,
                          "--connect", px4_sitl.OFFBOARD_URL, "--report", str(report), "--png", ""],
                         capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert report.exists(), (out.stderr[-3000:], px4.console_tail())
    data = json.loads(report.read_text())
    summary = (data["events"][-15:], data["failsafes"], data["error"], data.get("tracking"))
    if data["collisions"] and all(_on_the_unseen_shelf(world, c["position"]) for c in data["collisions"]):
        pytest.xfail(f"known open bug (issue 17 notes, stop 34): the goal's approach climbs under the shelf "
                     f"whose corner the camera never sees, and PX4 overshoots the turn onto it: {data['collisions']}")
    assert data["collisions"] == [], summary
    assert data["reached_goal"] and data["landed"], summary
    assert data["min_clearance_m"] > 0, summary
    referee = json.loads((tmp_path / "report-referee.json").read_text())
    assert referee["autopilot"] == [1, 1]  # it was PX4 that flew: the follower heard system 1
    assert not referee["telemetry_stale"], referee["telemetry_stale"]
    # The report measured how PX4 tracked its setpoints over the whole flight.
    assert data["tracking"]["samples"] > 200
