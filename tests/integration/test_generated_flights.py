"""End to end on worlds nobody wrote down (`trilha world generate`): a switchback under a
low ceiling is flown to its goal without touching anything, the floor included; a sealed
goal is given up as sealed, and the vehicle lands, touching nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from tests.integration.sim_speed import sim_speed


def _generate(tmp_path, family: str, seed: int):
    world = tmp_path / f"{family}-{seed}.json"
    out = subprocess.run([sys.executable, "-m", "companion", "world", "generate", family, "--seed", str(seed),
                          "-o", str(world)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return world


def _fly(tmp_path, world, speed: float = 2.0):
    report = tmp_path / "report.json"
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--world", str(world), "--speed", str(sim_speed(speed)),
                          "--report", str(report), "--png", ""],
                         capture_output=True, text=True, timeout=900, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert report.exists(), out.stderr[-3000:]
    assert "Traceback" not in out.stderr, out.stderr[-3000:]
    return out, json.loads(report.read_text())


def test_a_generated_switchback_is_flown_to_its_goal_touching_nothing(tmp_path):
    out, data = _fly(tmp_path, _generate(tmp_path, "switchback", 0))
    assert data["collisions"] == [], (data["outcome"], data["failsafes"][-5:])
    assert data["reached_goal"] and data["landed"] and data["success"], (data["outcome"], data["events"][-10:])
    assert data["min_clearance_m"] > 0  # from the walls, the ceiling and the floor
    assert data["replans_per_minute_max"] <= 20
    assert not data["unreachable"]
    # after the take-off and before the landing (which goes down to the floor under the
    # companion's own setpoints)
    landing_t = min(float(e[2:e.index("s:")]) for e in data["events"] if "landing: down at" in e)
    low = min(p[3] for p in data["track"][len(data["track"]) // 10:] if p[0] < landing_t)
    assert low > 0.3, f"flew {low:.2f} m above the floor, within the robot radius"


def test_a_generated_sealed_goal_is_given_up_as_sealed_and_the_vehicle_lands(tmp_path):
    out, data = _fly(tmp_path, _generate(tmp_path, "sealed", 1))
    assert data["collisions"] == [], (data["outcome"], data["failsafes"][-5:])
    assert data["unreachable"] and data["unreachable_reason"] == "sealed", (data["outcome"], data["events"][-10:])
    assert data["landed"] and not data["reached_goal"]
    assert "sealed off" in data["outcome"]
    assert out.returncode == 1  # a goal not reached is not a success
