"""End to end: the SITL process and the companion fly a world they do not share.

The companion only knows the operating area's bounds and the goal; it maps from the
SITL's depth stream, plans, replans and streams setpoints over MAVSDK. The SITL's referee
decides: goal reached, landed, no collision.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


@pytest.mark.parametrize("world,speed", [("indoor-simple-3d", 3.0), ("indoor-unstructured-3d", 2.0)])
def test_demo_flies_to_the_goal_without_collision(tmp_path, world, speed):
    report = tmp_path / "report.json"
    png = tmp_path / "flight.png"
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--world", world, "--speed", str(speed),
                          "--report", str(report), "--png", str(png)],
                         capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    data = json.loads(report.read_text())
    assert out.returncode == 0, (out.stdout[-2000:], data["events"], data["error"])
    assert data["success"] and data["reached_goal"] and data["landed"]
    assert data["collisions"] == []
    assert data["min_clearance_m"] > 0
    assert data["flown_length_m"] > 15
    assert len(data["plan_times_s"]) >= 1
    assert png.stat().st_size > 10_000
    referee = json.loads((tmp_path / "report-referee.json").read_text())
    assert not referee["crashed"]
