"""The planner interface: subclasses implement `_search`, the base does the rest.

`Planner.plan(problem)` validates the endpoints, runs the search under the time budget,
post-processes the raw path (switchable off), and re-checks the final path against the
grid, so no planner can return a path through an obstacle as a success.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod

import numpy as np

from planners import postprocess
from planners.problem import PlanningError, PlanResult, PlanStatus, Problem


class Deadline:
    """Monotonic-clock budget; planners poll it between chunks of work."""

    def __init__(self, seconds: float, clock=time.perf_counter):
        self._clock = clock
        self.start = clock()
        self.seconds = seconds

    @property
    def elapsed_s(self) -> float:
        return self._clock() - self.start

    @property
    def remaining_s(self) -> float:
        return max(self.seconds - self.elapsed_s, 0.0)

    def expired(self) -> bool:
        return self.elapsed_s >= self.seconds


class Planner(ABC):
    """A path planner. Parameters are keyword arguments given to `planners.create`."""

    name: str = ""
    #: False for planners whose result depends on thread timing (documented per planner).
    deterministic: bool = True

    #: Post-processing settings common to every planner (set through `planners.create`).
    smooth: bool = True
    corner_radius_m: float = postprocess.DEFAULT_CORNER_RADIUS_M

    @abstractmethod
    def _search(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        """Return the raw path (N, dims) in metres from start to goal and an iteration count.

        Raise `PlanningError(NO_PATH | TIMEOUT, ...)` when there is none.
        """

    def plan(self, problem: Problem) -> PlanResult:
        deadline = Deadline(problem.time_limit_s)
        problem.check_endpoints()
        raw, iterations = self._search(problem, deadline)
        raw = np.asarray(raw, dtype=float)
        raw[0], raw[-1] = problem.start, problem.goal
        if not problem.path_free(raw):
            raise PlanningError(PlanStatus.NO_PATH, f"{self.name} produced a path that crosses an obstacle; rejected")
        path = postprocess.refine(problem, raw, self.corner_radius_m) if self.smooth else raw
        if not problem.path_free(path):  # refine falls back to free polylines; this is the guard
            raise PlanningError(PlanStatus.NO_PATH, f"{self.name}: smoothed path crosses an obstacle; rejected")
        return PlanResult(
            planner=self.name,
            path=path,
            raw_path=raw,
            plan_time_s=deadline.elapsed_s,
            iterations=iterations,
            smoothed=self.smooth,
        )
