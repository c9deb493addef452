"""A problem knows whether its grid joins start and goal, and planners act on it."""

from __future__ import annotations

import numpy as np

from planners import create
from planners.problem import Problem


def _problem(occupied, start, goal, risk=None) -> Problem:
    return Problem(occupied=occupied, origin_m=np.zeros(occupied.ndim), resolution_m=1.0,
                   start=np.asarray(start, float), goal=np.asarray(goal, float), robot_radius_m=0.1,
                   risk_cost=risk, time_limit_s=2.0)


def test_joined_over_faces_or_all_neighbours():
    grid = np.ones((3, 3), dtype=bool)
    grid[0, 0] = grid[1, 1] = grid[2, 2] = False  # a diagonal squeeze only
    p = _problem(grid, [0.5, 0.5], [2.5, 2.5])
    assert p.joined(diagonal=True) and not p.joined(diagonal=False)
    grid[1, 1] = True
    assert not _problem(grid, [0.5, 0.5], [2.5, 2.5]).joined(diagonal=True)


def test_a_risk_zone_that_closes_every_way_is_not_searched_closed(monkeypatch):
    """The risk zone (soft) fills the only gap in a wall: the strict search (zone blocked)
    has no route, so it is not run, and the plain one crosses the zone."""
    occupied = np.zeros((20, 10, 5), dtype=bool)
    occupied[10, :, :] = True
    occupied[10, 4:6, 2] = False  # the gap
    risk = np.zeros(occupied.shape, dtype=np.float32)
    risk[9:12, 3:7, 1:4] = 1.0
    risk[occupied] = 0.0
    p = _problem(occupied, [2.5, 5.0, 2.5], [17.5, 5.0, 2.5], risk)
    planner = create("rrtconnect")
    searched = []
    real = planner._search
    monkeypatch.setattr(planner, "_search", lambda problem, deadline: searched.append(problem) or real(problem, deadline))
    result = planner.plan(p)
    assert len(searched) == 1 and searched[0] is p, "the strict grid, with no route, was searched"
    assert np.allclose(result.path[-1], p.goal)
