"""Coarser copies of a planning problem, for planners that need a small grid (seeds, Q-learning)."""

from __future__ import annotations

import dataclasses

import numpy as np

from planners.problem import Problem


def factor_for(problem: Problem, max_cells: int) -> int:
    """The smallest power-of-two factor that leaves at most `max_cells` cells."""
    factor = 1
    while np.prod(np.ceil(np.array(problem.shape) / factor)) > max_cells:
        factor *= 2
    return factor


def coarsen(problem: Problem, factor: int) -> Problem | None:
    """`problem` on cells `factor` times larger, or None if an endpoint's coarse cell is blocked.

    A coarse cell is blocked when any of its cells is, so a path that is free on the
    coarse grid (moves without corner cutting) is free on the fine one too.
    """
    if factor == 1:
        return dataclasses.replace(problem, risk_cost=None, time_limit_s=max(problem.time_limit_s / 4, 0.05))
    occ = problem.occupied
    pad = [(0, (-n) % factor) for n in occ.shape]
    occ = np.pad(occ, pad, constant_values=True)
    new_shape = []
    for n in occ.shape:
        new_shape += [n // factor, factor]
    pooled = occ.reshape(new_shape).any(axis=tuple(range(1, 2 * occ.ndim, 2)))
    coarse = dataclasses.replace(problem, occupied=pooled, resolution_m=problem.resolution_m * factor,
                                 risk_cost=None, time_limit_s=max(problem.time_limit_s / 4, 0.05))
    if not (coarse.points_free(problem.start)[0] and coarse.points_free(problem.goal)[0]):
        return None
    return coarse
