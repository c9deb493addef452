"""The metaheuristic and learning planners' own parts: cost, kernels, variants, honesty."""

from __future__ import annotations

import numpy as np
import pytest

from planners import PlanningError, PlanStatus, create, kernels
from planners.swarm import PathCost, densify_waypoints
from tests.conftest import problem


def test_segment_cost_counts_exactly_what_the_collision_check_rejects():
    p = problem("small-unstructured-2d")
    rng = np.random.default_rng(0)
    a = rng.uniform(p.bounds_min, p.bounds_max - 1e-6, (400, 2))
    b = rng.uniform(p.bounds_min, p.bounds_max - 1e-6, (400, 2))
    cost = PathCost(p)
    blocked, _ = kernels.segments_cost(p.grid3, cost.depth, cost.risk, False, p.to_cells3(a), p.to_cells3(b))
    free = np.array([p.segment_free(x, y) for x, y in zip(a, b)])
    assert free.any() and (~free).any()
    np.testing.assert_array_equal(blocked == 0, free)  # no gap an optimiser could slip through


def test_path_cost_is_the_length_for_free_paths_and_more_through_walls():
    p = problem("small-simple-2d")
    cost = PathCost(p)
    free = densify_waypoints(create("astar", smooth=False).plan(p).raw_path, 4, 10.0)
    straight = np.linspace(p.start, p.goal, 6)[1:-1]  # through the obstacles
    c_free, blocked_free = cost(free[None])
    c_wall, blocked_wall = cost(straight[None])
    length = np.linalg.norm(np.diff(np.vstack([p.start, free, p.goal]), axis=0), axis=1).sum()
    assert c_free[0] == pytest.approx(length) and blocked_free[0] == 0
    assert blocked_wall[0] > 0 and c_wall[0] > c_free[0]


@pytest.mark.parametrize("name", ["pso", "gwo", "gso"])
def test_the_dissertations_random_start_is_honest(name):
    """Random initialisation (Alg. 6-8 as written): a path only if it is free, else NO_PATH
    flagged as a rejected colliding optimum."""
    outcomes = []
    for seed in range(4):
        try:
            result = create(name, init="random", iterations=60).plan(problem("small-unstructured-2d", seed=seed))
            assert result.info["init"] == "random" and not result.info["raw_optimum_collided"]
            outcomes.append("ok")
        except PlanningError as exc:
            assert exc.status in (PlanStatus.NO_PATH, PlanStatus.TIMEOUT)
            outcomes.append("collided" if exc.raw_collided else exc.status.value)
    assert set(outcomes) <= {"ok", "collided", "no_path", "timeout"}


def test_swarm_refuses_bad_parameters():
    with pytest.raises(ValueError, match="init"):
        create("pso", init="guess")
    with pytest.raises(ValueError, match="does not take"):
        create("gwo", inertia=3)


def test_qlearning_says_when_it_trained_on_a_coarser_grid():
    result = create("qlearning").plan(problem("indoor-unstructured-3d"))
    assert result.info["grid_factor"] > 1 and result.info["cell_m"] == pytest.approx(0.1 * result.info["grid_factor"])
    two_d = create("qlearning").plan(problem("small-unstructured-2d"))
    assert two_d.info["grid_factor"] == 1 and two_d.info["episodes"] >= 1


def test_qlearning_keeps_a_window_open_that_its_coarse_grid_would_close():
    """The only way through is a 1.2 m window: the default coarse grid (0.8 m cells here)
    closes it, so training moves to a finer grid that keeps it open, as A* does."""
    from companion.planning import problem_from_world
    from mapping import parse_world

    w = parse_world({
        "format": "trilha-world/1", "name": "window-room", "dims": 3, "bounds": {"min": [0, 0, 0], "max": [20, 10, 5]},
        "resolution": 0.1, "robot_radius": 0.3, "start": [2, 5, 1.5], "goal": [18, 5, 1.5],
        "obstacles": [{"type": "box", "min": [10, 0, 0], "max": [10.3, 4.4, 5]},
                      {"type": "box", "min": [10, 5.6, 0], "max": [10.3, 10, 5]},
                      {"type": "box", "min": [10, 4.4, 0], "max": [10.3, 5.6, 1.2]},
                      {"type": "box", "min": [10, 4.4, 2.4], "max": [10.3, 5.6, 5]}]})
    for seed in (0, 1):
        planner = create("qlearning")
        result = planner.plan(problem_from_world(w, seed=seed, time_limit_s=30.0))
        assert (w.clearance(result.path) > w.robot_radius_m).all()
        assert planner.last_info["cell_m"] < 0.8  # finer than the default for this room
