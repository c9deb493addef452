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

import numpy as np
import pytest

from tests.integration.sim_speed import sim_speed


@pytest.mark.parametrize("world,speed", [("indoor-simple-3d", 3.0), ("indoor-unstructured-3d", 2.0),
                                         ("indoor-dynamic-3d", 2.0)])
def test_demo_flies_to_the_goal_without_collision(tmp_path, world, speed):
    report = tmp_path / "report.json"
    png = tmp_path / "flight.png"
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--world", world, "--speed", str(sim_speed(speed)),
                          "--report", str(report), "--png", str(png)],
                         capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert report.exists(), out.stderr[-3000:]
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


def test_side_steps_an_obstacle_flying_straight_at_it(tmp_path):
    """Waiting would be hit: the sphere flies along the vehicle's path towards it."""
    world = os.path.join(os.path.dirname(__file__), "..", "data", "head-on-3d.json")
    report = tmp_path / "report.json"
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--world", world, "--speed", str(sim_speed(2.0)),
                          "--report", str(report), "--png", ""],
                         capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert report.exists(), out.stderr[-3000:]
    data = json.loads(report.read_text())
    assert out.returncode == 0, (out.stdout[-2000:], data["events"], data["error"])
    assert data["collisions"] == [] and data["reached_goal"]
    assert any("side-stepping" in e for e in data["events"])
    assert data["min_clearance_m"] > 0.1


def test_demo_flies_a_two_waypoint_mission(tmp_path):
    mission = tmp_path / "dogleg.json"
    mission.write_text(json.dumps({"format": "trilha-mission/1", "name": "dogleg",
                                   "waypoints": [[10.0, 2.0, 1.5], [18.0, 8.0, 2.0]], "end": "land"}))
    report = tmp_path / "report.json"
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--world", "indoor-simple-3d", "--speed", str(sim_speed(3.0)),
                          "--mission", str(mission), "--report", str(report), "--png", ""],
                         capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert report.exists(), out.stderr[-3000:]
    data = json.loads(report.read_text())
    assert out.returncode == 0, (out.stdout[-2000:], data["events"], data["error"])
    assert any("waypoint 0 reached" in e for e in data["events"])
    assert data["collisions"] == [] and data["landed"]
    # Landed under the last waypoint, or where the companion moved the landing to (a column
    # with room for its tracking error, within `landing_search_m`; on a slow machine, whose
    # holds grow that error, it moved 0.9 m), and said so.
    last, spot = np.array(data["track"][-1][1:3]), np.array((data["landing_spot_m"] or [18.0, 8.0])[:2])
    assert np.linalg.norm(last - spot) < 0.6, (last, spot)
    moved = float(np.linalg.norm(spot - [18.0, 8.0]))
    assert moved <= 3.0 + 0.05, spot
    assert moved < 0.6 or any("landing: down at" in e for e in data["events"]), data["events"][-10:]


def test_demo_refuses_a_bad_mission(tmp_path):
    mission = tmp_path / "bad.json"
    mission.write_text(json.dumps({"format": "trilha-mission/1", "waypoints": [[1, 2]], "speed_m_s": 0}))
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--mission", str(mission)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "waypoints[0]" in out.stderr and "speed_m_s" in out.stderr and "Traceback" not in out.stderr


def test_the_map_frame_holds_a_wandering_height_on_the_ground(tmp_path):
    """The SITL vehicle flies on an estimate that stands off and wanders from its truth as
    PX4 SIH's does (`--estimate-error px4`): the camera sees from the truth, the companion
    places what it sees by the estimate, the referee judges the truth. The height of the
    map's frame (estimate + offset) stays on the truth's, where the estimate's does not.
    (Collisions are not asserted here: the horizontal wander is not corrected, see issue 17.)"""
    report = tmp_path / "report.json"
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--world", "indoor-simple-3d",
                          "--speed", str(sim_speed(3.0)), "--estimate-error", "px4", "--seed", "1", "--report", str(report), "--png", ""],
                         capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert report.exists(), out.stderr[-3000:]
    data = json.loads(report.read_text())
    referee = json.loads((tmp_path / "report-referee.json").read_text())
    assert referee["judged_at"] == "truth"
    assert data["frame_alignment"]["aligned_frames"] > 100, data["frame_alignment"]
    track = np.array(referee["truth_track"], dtype=float)
    offsets = np.array(data["frame_offsets"], dtype=float)
    airborne = track[track[:, 3] > 0.5]
    t = airborne[:, 0]
    height_error = airborne[:, 6] - airborne[:, 3]  # estimate less truth
    offset_z = np.interp(t, offsets[:, 0], offsets[:, 3])
    late = t > offsets[0, 0] + 2.0  # once the first offsets are in
    assert np.median(np.abs(height_error[late])) > 0.15, "the estimate did not wander: nothing was tested"
    assert np.median(np.abs(height_error[late] + offset_z[late])) < 0.1
    assert np.percentile(np.abs(height_error[late] + offset_z[late]), 95) < 0.3
