"""A* against an independent shortest-path solver, and the risk zone's effect on routes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from companion.planning import problem_from_world
from mapping import parse_world
from planners import PlanningError, Problem, create, path_length


def _reference_cost(occ: np.ndarray, start, goal) -> float:
    """Dijkstra (scipy) over the same moves: 8/26-connected, no corner cutting."""
    grid = occ if occ.ndim == 3 else occ[:, :, None]
    shape = np.array(grid.shape)
    ids = np.arange(grid.size).reshape(grid.shape)
    rows, cols, weights = [], [], []
    moves = [m for m in itertools.product((-1, 0, 1), repeat=3) if any(m)]
    for move in moves:
        move = np.array(move)
        if grid.shape[2] == 1 and move[2]:
            continue
        lo = np.maximum(0, -move)
        hi = shape - np.maximum(0, move)
        src = tuple(slice(a, b) for a, b in zip(lo, hi))
        ok = ~grid[src]
        # every cell of the box the move spans must be free
        for sub in itertools.product(*[(0, m) if m else (0,) for m in move]):
            sub = np.array(sub)
            if not sub.any():
                continue
            shifted = tuple(slice(a + d, b + d) for a, b, d in zip(lo, hi, sub))
            ok &= ~grid[shifted]
        a_ids = ids[src][ok]
        b_ids = ids[tuple(slice(a + d, b + d) for a, b, d in zip(lo, hi, move))][ok]
        rows.append(a_ids)
        cols.append(b_ids)
        weights.append(np.full(len(a_ids), np.linalg.norm(move)))
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(grid.size, grid.size)).tocsr()
    s = ids[tuple(start) + ((0,) if occ.ndim == 2 else ())]
    g = ids[tuple(goal) + ((0,) if occ.ndim == 2 else ())]
    return float(dijkstra(graph, indices=s)[g])


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("dims", [2, 3])
def test_astar_matches_dijkstra(seed, dims):
    rng = np.random.default_rng(seed)
    shape = (30, 30) if dims == 2 else (16, 16, 8)
    occ = rng.random(shape) < 0.25
    start = (0,) * dims
    goal = tuple(n - 1 for n in shape)
    occ[start] = occ[goal] = False
    reference = _reference_cost(occ, start, goal)
    problem = Problem(occ, np.zeros(dims), 1.0, np.array(start) + 0.5, np.array(goal) + 0.5)
    planner = create("astar", smooth=False)
    if not np.isfinite(reference):
        with pytest.raises(PlanningError):
            planner.plan(problem)
        return
    result = planner.plan(problem)
    assert path_length(result.raw_path) == pytest.approx(reference, rel=1e-4)


def _two_routes_world():
    """A short route through a gap between two blocks, and a longer one in the open."""
    return parse_world({
        "format": "trilha-world/1", "name": "two-routes", "dims": 2,
        "bounds": {"min": [0, 0], "max": [30, 22]}, "resolution": 0.25, "robot_radius": 0.3,
        "start": [2, 10], "goal": [28, 10],
        "obstacles": [
            {"type": "box", "min": [14, 0], "max": [16, 9.0]},
            {"type": "box", "min": [14, 11.0], "max": [16, 17]},
        ],
    })


def test_risk_zone_keeps_paths_away_when_there_is_room():
    w = _two_routes_world()
    direct = create("astar").plan(problem_from_world(w))
    careful = create("astar").plan(problem_from_world(w, risk_zone_m=1.0))
    assert direct.length_m < 27  # through the 2 m gap
    assert careful.length_m > direct.length_m + 2  # around the top, away from the blocks
    # the gap leaves 1.0 m of clearance; the open route stays outside the zone (0.3 + 1.0 m)
    assert w.clearance(direct.path).min() < 1.05
    assert w.clearance(careful.path).min() > 1.2


def test_risk_zone_is_entered_when_nothing_else_works():
    w = _two_routes_world()
    sealed = parse_world({**_raw(w), "obstacles": _raw(w)["obstacles"] + [
        {"type": "box", "min": [14, 17], "max": [16, 22]}]}, "sealed-top")
    result = create("astar").plan(problem_from_world(sealed, risk_zone_m=1.0))
    assert result.length_m < 28  # had to use the gap


def _raw(w):
    return {
        "format": "trilha-world/1", "name": w.name, "dims": 2,
        "bounds": {"min": w.bounds_min.tolist(), "max": w.bounds_max.tolist()},
        "resolution": w.resolution_m, "robot_radius": w.robot_radius_m,
        "start": w.start.tolist(), "goal": w.goal.tolist(),
        "obstacles": [{"type": "box", "min": o.min.tolist(), "max": o.max.tolist()} for o in w.obstacles],
    }


@pytest.mark.parametrize("planner", ["apf", "rrtconnect", "prm", "rrtstar"])
def test_planners_blind_to_costs_avoid_the_zone_when_they_can(planner):
    w = _two_routes_world()
    result = create(planner).plan(problem_from_world(w, risk_zone_m=1.0))
    assert w.clearance(result.path).min() > 1.2  # never through the gap's zone
    sealed = parse_world({**_raw(w), "obstacles": _raw(w)["obstacles"] + [
        {"type": "box", "min": [14, 17], "max": [16, 22]}]}, "sealed-top")
    forced = create(planner).plan(problem_from_world(sealed, risk_zone_m=1.0, time_limit_s=4.0))
    assert sealed.clearance(forced.path).min() > sealed.robot_radius_m


def test_a_goal_on_a_cell_corner_beside_blocked_cells_is_reached_from_its_cell():
    """Round numbers from a shifted origin land a goal in its cell's corner (1.0 m from a
    0.3 m origin at 0.1 m is 6.99999 cells); the exact walk from the cell's centre to it
    touches the blocked neighbours across the corner. The plan ends at the centre instead,
    within a cell of the goal, rather than being rejected."""
    import numpy as np

    from planners import Problem, create

    occ = np.zeros((12, 12, 14), dtype=bool)
    goal = np.array([1.0, 1.0, 1.0])
    cell = np.floor((goal - [0.3, 0.3, 0.0]) / 0.1).astype(int)
    block = occ[cell[0]:cell[0] + 2, cell[1]:cell[1] + 2, cell[2] - 1:cell[2] + 1]
    block[:] = True
    block[0, 0, 1] = False  # the goal's own cell
    p = Problem(occ, np.array([0.3, 0.3, 0.0]), 0.1, start=np.array([0.45, 0.45, 0.55]), goal=goal)
    result = create("astar").plan(p)
    assert p.path_free(result.path)
    assert np.linalg.norm(result.path[-1] - goal) <= 0.1
