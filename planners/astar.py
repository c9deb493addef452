"""Grid A* (Eq. 4.1), 8-connected in 2D and 26-connected in 3D, with the risk-zone cost.

The search runs in a compiled kernel in chunks of expansions, so the time budget is
checked between chunks without a Python loop per node.
"""

from __future__ import annotations

import numpy as np

from planners import kernels
from planners.base import Deadline, Planner
from planners.problem import PlanningError, PlanStatus, Problem
from planners.registry import register

_CHUNK = 200_000


@register("astar", "grid A*, 8/26-connected, octile heuristic, risk-zone cost")
class AStar(Planner):
    name = "astar"
    handles_risk = True
    exhaustive = True

    def _search(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        # Pad by one blocked cell (z only in 3D) so the kernel needs no bounds checks.
        pad = ((1, 1), (1, 1), (1, 1) if problem.dims == 3 else (0, 0))
        blocked = np.pad(problem.grid3, pad, constant_values=1)
        use_risk = problem.has_risk
        risk = np.pad(problem.risk3, pad, constant_values=0) if use_risk else np.zeros((1, 1, 1), np.float32)
        offset = np.array([1, 1, 1 if problem.dims == 3 else 0])
        start_cell = np.array(problem.cell_index(problem.start) + ((0,) if problem.dims == 2 else ())) + offset
        goal_cell = np.array(problem.cell_index(problem.goal) + ((0,) if problem.dims == 2 else ())) + offset
        start = int(np.ravel_multi_index(tuple(start_cell), blocked.shape))
        goal = int(np.ravel_multi_index(tuple(goal_cell), blocked.shape))
        deltas, via_mask, step_cost = kernels.flat_moves(blocked.shape, 26 if problem.dims == 3 else 8)
        shape = np.array(blocked.shape, dtype=np.int64)
        max_risk = float(problem.risk_cost.max()) if use_risk else 0.0
        n_buckets = kernels.bucket_count(int(step_cost.max() * (1.0 + max_risk)) + 2)
        start_h = int(kernels._octile_milli(*(goal_cell - start_cell)))
        # the padded copy becomes the kernel's flags array in place (no second copy)
        flags, g, parent, heads, pool_cell, pool_next, state = kernels.astar_init(
            blocked.ravel(), start, start_h, n_buckets)
        flat_risk = risk.ravel()
        total = 0
        while True:
            status, pool_cell, pool_next, expanded = kernels.astar_run(
                flags, flat_risk, use_risk, shape, goal, g, parent, heads, pool_cell, pool_next, state,
                _CHUNK, deltas, via_mask, step_cost,
            )
            total += expanded
            if status == kernels.SEARCH_FOUND:
                break
            if status == kernels.SEARCH_EXHAUSTED:
                raise PlanningError(PlanStatus.NO_PATH, f"astar: goal unreachable ({total} cells explored)",
                                    exhaustive=True)
            if deadline.expired():
                raise PlanningError(PlanStatus.TIMEOUT, f"astar: no path within {deadline.seconds} s ({total} cells explored)")
        flat = kernels.trace_moves(parent, deltas, goal)
        cells = np.column_stack(np.unravel_index(flat, blocked.shape)) - offset
        return problem.cell_center(cells), total
