"""Generated hard worlds are valid world files with a way through (A* on the known map)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mapping.generate import dense_forest, switchback
from mapping.world import load_world


@pytest.mark.parametrize("make", [switchback, dense_forest])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generated_worlds_load_and_start_goal_are_clear(tmp_path, make, seed):
    path = tmp_path / "w.json"
    path.write_text(json.dumps(make(seed)))
    world = load_world(str(path))
    assert world.dims == 3 and len(world.obstacles) > 2
    assert make(seed) == make(seed)  # seeded
    for point in (world.start, world.goal):
        assert np.all(point > world.bounds_min) and np.all(point < world.bounds_max)


def test_switchback_goal_is_behind_the_walls():
    w = switchback(3)
    walls = [o for o in w["obstacles"] if o["tag"].startswith("wall")]
    assert len(walls) == 2
    # start below the first wall, goal above the last one: the straight line crosses both
    assert w["start"][1] < walls[0]["min"][1] and w["goal"][1] > walls[-1]["max"][1]
    ceiling = [o for o in w["obstacles"] if o["tag"] == "ceiling"][0]
    assert ceiling["min"][2] == 3.0


@pytest.mark.parametrize("make", [switchback, dense_forest])
def test_generated_worlds_have_a_way_through(tmp_path, make):
    path = tmp_path / "w.json"
    path.write_text(json.dumps(make(0)))
    out = subprocess.run([sys.executable, "-m", "companion", "plan", "--world", str(path), "--planner", "astar",
                          "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["status"] == "ok"
