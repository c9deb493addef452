"""`trilha plan` as a user runs it: a separate process, its stdout, stderr and exit code."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TRILHA = [sys.executable, "-m", "companion"]


def trilha(*args, cwd=None):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([*TRILHA, *args], capture_output=True, text=True, timeout=300, cwd=cwd, env=env)


def test_plan_json_on_a_builtin_world(tmp_path):
    png = tmp_path / "plan.png"
    out = trilha("plan", "--world", "indoor-unstructured-3d", "--planner", "astar", "--json", "--png", str(png))
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["planner"] == "astar" and data["status"] == "ok"
    path = np.array(data["path"])
    assert path.shape[1] == 3 and len(path) > 2
    np.testing.assert_allclose(path[0], [2, 4, 1], atol=1e-3)
    np.testing.assert_allclose(path[-1], [19, 9, 3], atol=1e-3)
    assert 17.5 < data["length_m"] <= data["raw_length_m"]
    assert data["plan_time_s"] > 0
    assert png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_from_a_file_in_2d_with_options(tmp_path):
    world = Path(__file__).resolve().parents[2] / "mapping" / "scenarios" / "small-simple-2d.json"
    out = trilha("plan", "--world", str(world), "--planner", "rrtconnect", "--seed", "3", "--no-smooth",
                 "--risk-zone", "1", "--time-limit", "5", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["length_m"] == data["raw_length_m"]
    assert all(len(p) == 2 for p in data["path"])


def test_no_path_exits_3(tmp_path):
    world = {
        "format": "trilha-world/1", "dims": 2, "bounds": {"min": [0, 0], "max": [20, 20]},
        "resolution": 0.5, "robot_radius": 0.3, "start": [2, 2], "goal": [18, 18],
        "obstacles": [{"type": "box", "min": [10, 0], "max": [11, 20]}],
    }
    file = tmp_path / "wall.json"
    file.write_text(json.dumps(world))
    out = trilha("plan", "--world", str(file), "--planner", "astar", "--json")
    assert out.returncode == 3
    assert json.loads(out.stdout)["status"] == "no_path"
    out = trilha("plan", "--world", str(file), "--planner", "rrt", "--time-limit", "0.5")
    assert out.returncode == 3
    assert "Traceback" not in out.stderr


@pytest.mark.parametrize(
    "args,words",
    [
        (["--world", "nowhere-world"], "neither a file nor a built-in world"),
        (["--world", "small-simple-2d", "--planner", "nope"], "unknown planner 'nope'"),
        (["--world", "small-simple-2d", "--resolution", "-1"], "--resolution must be a positive number"),
        (["--world", "small-simple-2d", "--start", "1,2,3"], "--start needs 2 coordinates"),
        (["--world", "small-simple-2d", "--start", "14,15"], "start [14.0, 15.0] is in an obstacle"),
        (["--world", "small-simple-2d", "--param", "eta"], "--param expects KEY=VALUE"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, words):
    out = trilha("plan", *args)
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, out.stderr
    assert words in lines[0]
    assert "Traceback" not in out.stderr


def test_malformed_world_file(tmp_path):
    file = tmp_path / "bad.json"
    file.write_text(json.dumps({"format": "trilha-world/1", "dims": 2, "bounds": {"min": [0, 0], "max": [5, 5]},
                                "resolution": 1, "robot_radius": 0.2, "start": [1, 1], "goal": [4, 4],
                                "obstacles": [{"type": "blob"}]}))
    out = trilha("plan", "--world", str(file))
    assert out.returncode == 2
    assert out.stderr.strip() == f"trilha plan: {file}: obstacles[0].type: unknown obstacle type 'blob' (known: box, cylinder, sphere)"


def test_world_and_planner_listings():
    out = trilha("world", "list")
    assert out.returncode == 0 and "indoor-unstructured-3d" in out.stdout
    out = trilha("planners")
    assert out.returncode == 0 and "rrtconnect" in out.stdout
    out = trilha("world", "check", "forest-3d")
    assert out.returncode == 0 and "ok" in out.stdout
