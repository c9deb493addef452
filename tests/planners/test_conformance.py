"""Every registered planner on the same worlds, checked by a collision test of its own.

The check is independent of the planners' grid: the returned path is sampled every
2 cm and each sample's distance to the world's real obstacle geometry must exceed the
robot radius (the world format's definition of a collision), inside the bounds.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from companion.planning import problem_from_world
from mapping import parse_world
from planners import PlanningError, PlanStatus, available, create
from tests.conftest import problem, scenario_names, world

# Static worlds, plus one open field from the dynamic set (its static part).
_ALL = scenario_names()
STATIC = [n for n in _ALL if not world(n).dynamic_obstacles] + [n for n in _ALL if world(n).dynamic_obstacles][:1]
PLANNERS = available()


def densify(path: np.ndarray, step_m: float = 0.02) -> np.ndarray:
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step_m)), 1)
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.vstack(out)


def assert_collision_free(w, path):
    dense = densify(np.asarray(path))
    assert w.in_bounds(dense).all(), "path leaves the world's bounds"
    clearance = w.clearance(dense)
    worst = int(np.argmin(clearance))
    assert clearance[worst] > w.robot_radius_m, (
        f"path point {dense[worst].round(3).tolist()} is {clearance[worst]:.3f} m from an obstacle "
        f"(robot radius {w.robot_radius_m} m)"
    )


def test_registry_has_the_classical_planners():
    assert {"astar", "apf", "prm", "rrt", "rrtconnect", "rrtstar", "informed_rrtstar", "bitstar"} <= set(PLANNERS)


@pytest.mark.parametrize("scenario", STATIC)
@pytest.mark.parametrize("planner", PLANNERS)
def test_planner_finds_a_collision_free_path(planner, scenario):
    w = world(scenario)
    p = problem(scenario)
    result = create(planner).plan(p)
    assert result.status == PlanStatus.OK
    for path in (result.raw_path, result.path):
        np.testing.assert_allclose(path[0], w.start, atol=1e-9)
        np.testing.assert_allclose(path[-1], w.goal, atol=1e-9)
        assert_collision_free(w, path)
    straight = float(np.linalg.norm(w.goal - w.start))
    assert result.length_m >= straight - 1e-6
    # post-processing shortens; moving a corner out of an obstacle's way, where that is
    # quicker to fly, may add a little
    assert result.length_m <= 1.01 * result.raw_length_m + 1e-6
    json.dumps(result.to_json())  # serialisable


@pytest.mark.parametrize("planner", PLANNERS)
@pytest.mark.parametrize("scenario", ["small-unstructured-2d", "indoor-unstructured-3d"])
def test_same_seed_same_path(planner, scenario):
    first = create(planner).plan(problem(scenario, seed=7))
    second = create(planner).plan(problem(scenario, seed=7))
    np.testing.assert_array_equal(first.raw_path, second.raw_path)
    np.testing.assert_array_equal(first.path, second.path)


def _sealed(dims: int):
    """A world whose goal sits inside a closed shell of walls."""
    if dims == 2:
        walls = [
            {"type": "box", "min": [36, 36], "max": [44, 37]},
            {"type": "box", "min": [36, 43], "max": [44, 44]},
            {"type": "box", "min": [36, 36], "max": [37, 44]},
            {"type": "box", "min": [43, 36], "max": [44, 44]},
        ]
        lo, hi, start, goal, res = [0, 0], [50, 50], [2, 2], [40, 40], 1.0
    else:
        walls = [
            {"type": "box", "min": [6, 2, 0], "max": [10, 2.3, 4]},
            {"type": "box", "min": [6, 5.7, 0], "max": [10, 6, 4]},
            {"type": "box", "min": [6, 2, 0], "max": [6.3, 6, 4]},
            {"type": "box", "min": [9.7, 2, 0], "max": [10, 6, 4]},
            {"type": "box", "min": [6, 2, 3.7], "max": [10, 6, 4]},
        ]
        lo, hi, start, goal, res = [0, 0, 0], [12, 8, 4], [1, 1, 1], [8, 4, 1.5], 0.1
    return parse_world({
        "format": "trilha-world/1", "name": f"sealed-{dims}d", "dims": dims,
        "bounds": {"min": lo, "max": hi}, "resolution": res, "robot_radius": 0.3,
        "start": start, "goal": goal, "obstacles": walls,
    }, "sealed")


@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("planner", PLANNERS)
def test_sealed_goal_fails_within_budget(planner, dims):
    budget = 1.0
    p = problem_from_world(_sealed(dims), time_limit_s=budget)
    t0 = time.perf_counter()
    with pytest.raises(PlanningError) as info:
        create(planner).plan(p)
    elapsed = time.perf_counter() - t0
    assert info.value.status in (PlanStatus.NO_PATH, PlanStatus.TIMEOUT)
    # A generous margin: this checks that the budget is honoured, not how fast.
    assert elapsed < budget + 3.0
    # The grid shows no route: every planner says so for sure, so no caller tries another.
    assert info.value.status == PlanStatus.NO_PATH and info.value.exhaustive, info.value


@pytest.mark.parametrize("planner", PLANNERS)
def test_invalid_endpoints_are_reported(planner):
    w = world("small-simple-2d")
    inside = next(o for o in w.obstacles)
    centre = (inside.min + inside.max) / 2
    with pytest.raises(PlanningError) as info:
        create(planner).plan(problem_from_world(w, start=centre))
    assert info.value.status == PlanStatus.INVALID_START
    with pytest.raises(PlanningError) as info:
        create(planner).plan(problem_from_world(w, goal=np.array([60.0, 10.0])))
    assert info.value.status == PlanStatus.INVALID_GOAL


def test_apf_escapes_the_concave_trap():
    """The trap in large-unstructured-2d-2 stops plain gradient descent; APF must still arrive."""
    p = problem("large-unstructured-2d-2")
    plain = create("apf", bidirectional=False)
    result = plain.plan(p)
    assert_collision_free(world("large-unstructured-2d-2"), result.path)


@pytest.mark.parametrize("planner", PLANNERS)
def test_start_at_the_goal(planner):
    w = world("indoor-simple-3d")
    result = create(planner).plan(problem_from_world(w, goal=w.start + 0.02))
    assert result.length_m < 0.05
    np.testing.assert_allclose(result.path[-1], w.start + 0.02)
