"""Pure path planning: `Problem` -> `PlanResult`. numpy / scipy / numba / ompl only.

    from planners import Problem, create
    result = create("astar").plan(problem)
"""

from planners.base import Deadline, Planner
from planners.problem import PlanningError, PlanResult, PlanStatus, Problem, path_length
from planners.registry import available, create, describe, register

__all__ = [
    "Deadline",
    "PlanResult",
    "PlanStatus",
    "Planner",
    "PlanningError",
    "Problem",
    "available",
    "create",
    "describe",
    "path_length",
    "register",
]
