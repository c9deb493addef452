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
    #: True when the search itself weighs `Problem.risk_cost` (A*). Other planners get
    #: the risk zone as a hard constraint first and as free space only if that fails.
    handles_risk: bool = False
    #: True when the search itself proves "no path" by covering all it can reach (A*);
    #: others are told so first by labelling the grid (`Problem.joined`).
    exhaustive: bool = False
    #: The share of the budget the strict search (risk zone blocked) may take first.
    strict_budget_share: float = 0.5

    #: Post-processing settings common to every planner (set through `planners.create`).
    smooth: bool = True
    corner_radius_m: float = postprocess.DEFAULT_CORNER_RADIUS_M

    @abstractmethod
    def _search(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        """Return the raw path (N, dims) in metres from start to goal and an iteration count.

        Raise `PlanningError(NO_PATH | TIMEOUT, ...)` when there is none.
        """

    def _search_with_risk(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        """Enter the risk zone only when nothing else works (Sec. 5.6).

        For planners blind to costs, first search with the zone blocked, on
        `strict_budget_share` of the budget; if that finds nothing (or the start or goal lies in the zone), search the
        plain grid with the time that is left.
        """
        if self.handles_risk or not problem.has_risk:
            return self._search(problem, deadline)
        strict = problem.with_risk_zone_blocked()
        # A strict grid with no face route is not searched: a sampling planner cannot tell
        # "none" from "not yet" and spent its half budget on it (1.2-2.6 s in three of the
        # four 3D shared worlds, where the plain search then took 1 ms).
        if strict is not None and strict.joined(diagonal=False):
            share = Deadline(problem.time_limit_s * self.strict_budget_share)
            try:
                return self._search(strict, share)
            except PlanningError as exc:
                if exc.status not in (PlanStatus.NO_PATH, PlanStatus.TIMEOUT):
                    raise
        return self._search(problem, deadline)

    def plan(self, problem: Problem) -> PlanResult:
        from planners.warmup import warm_up

        warm_up()  # compiled kernels ready before the budget starts
        deadline = Deadline(problem.time_limit_s)
        problem.check_endpoints()
        if problem.cell_index(problem.start) == problem.cell_index(problem.goal) \
                and problem.segment_free(problem.start, problem.goal):
            # Already there (same cell): some planners (OMPL's informed samplers) fail on it.
            raw, iterations = np.vstack([problem.start, problem.goal]), 0
        elif not self.exhaustive and not problem.joined(diagonal=True):
            raise PlanningError(PlanStatus.NO_PATH, f"{self.name}: no free cells join the start to the goal",
                                exhaustive=True)
        else:
            raw, iterations = self._search_with_risk(problem, deadline)
        raw = np.asarray(raw, dtype=float)
        snapped = raw.copy()
        snapped[0], snapped[-1] = problem.start, problem.goal
        if problem.path_free(snapped) or len(raw) < 2:
            raw = snapped
        else:
            # Grid planners end at cell centres; the line from the one before the last to the
            # goal itself may cross a cell that the line to the goal's centre does not.
            raw = np.vstack([problem.start, raw, problem.goal])
        if not problem.path_free(raw) and len(raw) > 3:
            # A start or goal on a cell boundary (round numbers: 19.0 m at 0.1 m cells is
            # 186.99999 cells from a 0.3 m origin) lies in its cell's corner, and the exact
            # walk from the cell's centre to it touches the neighbours: end at the centre
            # instead, within a cell of the point (measured: every A* plan to
            # indoor-unstructured-3d's goal (19, 9, 3) rejected, the fallback flying instead).
            trimmed = raw
            if not problem.segment_free(trimmed[-2], trimmed[-1]):
                trimmed = trimmed[:-1]
            if not problem.segment_free(trimmed[0], trimmed[1]):
                trimmed = trimmed[1:]
            if problem.path_free(trimmed) and np.linalg.norm(trimmed[-1] - problem.goal) <= problem.resolution_m \
                    and np.linalg.norm(trimmed[0] - problem.start) <= problem.resolution_m:
                raw = trimmed
        if not problem.path_free(raw):
            # counted apart from "found nothing": the dissertation's collision-prevention column
            blocked = next((i for i in range(len(raw) - 1) if not problem.segment_free(raw[i], raw[i + 1])), None)
            where = "" if blocked is None else \
                f" (segment {blocked} of {len(raw) - 1}: {np.round(raw[blocked], 3).tolist()} -> " \
                f"{np.round(raw[blocked + 1], 3).tolist()})"
            raise PlanningError(PlanStatus.NO_PATH, f"{self.name} produced a path that crosses an obstacle{where}; "
                                                    f"rejected", raw_collided=True)
        path = postprocess.refine(problem, raw, self.corner_radius_m) if self.smooth else raw
        fallback = None
        if not problem.path_free(path):
            # refine keeps to free polylines, but a curve it judged free by its segment risks
            # was once not, by this check: every plan of a flight's first 13 s failed so on
            # PX4 (indoor-dynamic-3d), the vehicle hovering meanwhile. The steps before the
            # curve, then the raw path (checked free above), are flown instead.
            shortcut = postprocess.shortcut(problem, raw)
            for fallback, candidate in (("tightened", postprocess.tighten(problem, shortcut)),
                                        ("shortcut", shortcut), ("raw", raw)):
                if problem.path_free(candidate):
                    path = candidate
                    break
            else:
                raise PlanningError(PlanStatus.NO_PATH, f"{self.name}: smoothed path crosses an obstacle; rejected")
        info = dict(getattr(self, "last_info", {}))
        if fallback is not None:
            info["smoothing_fell_back_to"] = fallback
        return PlanResult(
            planner=self.name,
            path=path,
            raw_path=raw,
            plan_time_s=deadline.elapsed_s,
            iterations=iterations,
            smoothed=self.smooth and fallback is None,
            info=info,
        )
