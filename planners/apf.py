"""Artificial potential field with the dissertation's improvements (Sec. 4.4.1).

- improved repulsion (Eqs. 4.15-4.19, after Lifen et al.): repulsion scaled by the
  distance to the target, so the target is the potential's global minimum;
- bidirectional search (Alg. 10): descend from the goal toward the start until a local
  minimum, then from the start toward the last point of that descent;
- straight-line finish when the target is in line of sight (end of Sec. 4.4.1);
- local-minimum escape: where the dissertation's line-of-sight escape (Alg. 11) leaves
  the choice of points open, a stuck descent floods its basin best-first by potential
  until it finds a lower cell and continues from there. That keeps APF's character (it
  follows the field) while making it complete on the grid, e.g. out of concave traps.

Distances inside are in cells; `influence_m` is converted with the resolution.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planners import kernels
from planners.base import Deadline, Planner
from planners.problem import PlanningError, PlanStatus, Problem
from planners.registry import register


@register("apf", "artificial potential field: improved repulsion, bidirectional, basin escape")
class ArtificialPotentialField(Planner):
    name = "apf"

    def __init__(self, k_att: float = 1.0, eta: float = 2.0, influence_m: float = 1.5, goal_power: float = 1.0,
                 bidirectional: bool = True, los_every: int = 4):
        self.k_att = float(k_att)
        self.eta = float(eta)
        self.influence_m = float(influence_m)
        self.goal_power = float(goal_power)
        self.bidirectional = bool(bidirectional)
        self.los_every = int(los_every)

    def _descend(self, problem, clear, src, dst, allow_escape, stamp, parent, max_steps):
        influence = max(self.influence_m / problem.resolution_m, 1.0)
        cells, status = kernels.apf_descend(
            problem.grid3, clear, *src, *dst, self.k_att, self.eta, influence, self.goal_power,
            allow_escape, self.los_every, max_steps, stamp, parent, kernels._OFFSETS, kernels._VIA, kernels._VIA_COUNT,
        )
        return cells, status

    def _search(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        grid = problem.grid3
        # Clearance in cells from the configuration-space obstacles (q in Eq. 4.19).
        clear = ndimage.distance_transform_edt(grid == 0).astype(np.float64) if grid.any() \
            else np.full(grid.shape, 1e9)
        pad = (0,) if problem.dims == 2 else ()
        start = problem.cell_index(problem.start) + pad
        goal = problem.cell_index(problem.goal) + pad
        stamp = np.zeros(1 + grid.size, dtype=np.int64)
        parent = np.full(grid.size, -1, dtype=np.int64)
        max_steps = 4 * grid.size
        iterations = 0

        if self.bidirectional:
            # Alg. 10, first half: from the goal toward the start, no escape.
            c1, status = self._descend(problem, clear, goal, start, False, stamp, parent, max_steps)
            iterations += len(c1)
            if status == 1:
                return problem.cell_center(c1[::-1]), iterations
            meet = tuple(int(v) for v in c1[-1])
        else:
            c1, meet = None, goal
        # Second half: from the start toward where the first descent stopped, escaping minima.
        c2, status = self._descend(problem, clear, start, meet, True, stamp, parent, max_steps)
        iterations += len(c2)
        if status == 2:
            raise PlanningError(PlanStatus.NO_PATH, "apf: the start's free region does not reach the goal")
        if status != 1:
            raise PlanningError(PlanStatus.TIMEOUT, "apf: step budget spent before reaching the goal")
        cells = c2 if c1 is None else np.vstack([c2, c1[::-1][1:]])
        if deadline.expired():
            raise PlanningError(PlanStatus.TIMEOUT, f"apf: over the {deadline.seconds} s budget")
        return problem.cell_center(cells), iterations
