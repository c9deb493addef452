"""Compile (or load from numba's cache) every grid kernel before a time budget starts.

The first call of a numba kernel compiles it (seconds on a fresh install; ~0.2 s to load
from the cache after that). Done inside a plan, that would eat the plan's budget: a
one-second plan could time out on its first run. `Planner.plan` calls `warm_up()` first,
once per process, on a tiny problem that takes every code path the real ones take.
"""

from __future__ import annotations

import numpy as np

_done = False


def warm_up() -> None:
    global _done
    if _done:
        return
    _done = True  # set first: the planners below call plan(), which calls warm_up()
    from planners.apf import ArtificialPotentialField
    from planners.astar import AStar
    from planners.problem import PlanningError, Problem
    from planners.qlearning import QLearning
    from planners.swarm import PSO

    occupied = np.zeros((8, 8, 4), dtype=bool)
    occupied[4, :6, :] = True
    risk = np.where(np.roll(occupied, 1, axis=0), 1.0, 0.0).astype(np.float32)
    for dims in (3, 2):
        occ = occupied if dims == 3 else occupied[:, :, 0]
        rsk = risk if dims == 3 else risk[:, :, 0]
        start, goal = np.full(dims, 0.5), np.array([7.5, 0.5, 0.5][:dims])
        for risk_cost in (None, rsk):
            problem = Problem(occ, np.zeros(dims), 1.0, start, goal, risk_cost=risk_cost, time_limit_s=60.0)
            for planner in (AStar(), ArtificialPotentialField(), PSO(iterations=2), QLearning(episodes=200)):
                try:
                    planner.plan(problem)
                except PlanningError:  # compiled either way; the tiny problem's answer does not matter
                    pass
