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


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ledges_hang_over_the_climb_round_the_start(seed):
    from mapping.generate import generate

    w = generate("ledges", seed)
    start, goal = np.array(w["start"]), np.array(w["goal"])
    assert goal[2] - start[2] >= 1.5 - 1e-9  # the vehicle has to climb
    hanging = [o for o in w["obstacles"] if o.get("tag") == "hanging"]
    assert all(start[2] < o["min"][2] < goal[2] + 1.0 for o in hanging)
    # at least one block hangs within 2.5 m (sideways) of the start, above it
    near = [o for o in hanging
            if np.hypot(*(np.clip(start[:2], o["min"][:2], o["max"][:2]) - start[:2])) <= 2.5]
    assert near


@pytest.mark.parametrize("make", [switchback, dense_forest])
def test_generated_worlds_have_a_way_through(tmp_path, make):
    path = tmp_path / "w.json"
    path.write_text(json.dumps(make(0)))
    out = subprocess.run([sys.executable, "-m", "companion", "plan", "--world", str(path), "--planner", "astar",
                          "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["status"] == "ok"


@pytest.mark.parametrize("family", sorted(__import__("mapping.generate", fromlist=["FAMILIES"]).FAMILIES))
def test_every_family_keeps_its_promise_by_its_own_check_and_by_a_planner(family):
    """Seeded, valid, start and goal free; reachable families have a route A* finds,
    sealed ones have none that A* finds either."""
    import dataclasses

    from companion.planning import problem_from_world
    from mapping.generate import FAMILIES, LEAST_MARGIN_M, ROUTE_MARGIN_M, generate, route_exists
    from mapping.raster import inflate, rasterise
    from mapping.world import parse_world
    from planners import PlanningError, create

    for seed in (0, 1, 2):
        data = generate(family, seed)
        assert data == generate(family, seed) and data["name"] == f"{family}-{seed}"
        world = parse_world(data)
        margin = ROUTE_MARGIN_M if FAMILIES[family].reachable else LEAST_MARGIN_M
        assert route_exists(world, margin) == (True, True, FAMILIES[family].reachable)
        # planned with the margin promised (sealed: with the least, and still no way)
        grid = inflate(rasterise(world), world.robot_radius_m + margin)
        problem = dataclasses.replace(problem_from_world(world, time_limit_s=20.0), occupied=grid.occupied)
        if FAMILIES[family].reachable:
            path = create("astar").plan(problem).path
            assert (world.clearance(path) > world.robot_radius_m).all()
        else:
            with pytest.raises(PlanningError):
                create("astar").plan(problem)


def test_the_generate_command_writes_a_checked_world_and_refuses_bad_options(tmp_path):
    out = tmp_path / "w.json"
    run = subprocess.run([sys.executable, "-m", "companion", "world", "generate", "sealed", "--seed", "3",
                          "--size", "16,8,4", "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "no route" in run.stdout
    world = load_world(str(out))
    assert world.bounds_max.tolist() == [16.0, 8.0, 4.0] and "no route" in world.source
    for argv, says in ((["forest", "--size", "3,3"], "X,Y,Z"), (["forest", "--density", "-1"], "non-negative"),
                       (["maze", "--size", "2,2,2"], "too small"), (["teleport"], "invalid choice")):
        bad = subprocess.run([sys.executable, "-m", "companion", "world", "generate", *argv, "-o", str(out)],
                             capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2 and says in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
