"""Sampling planners on OMPL (2.x bindings): PRM, RRT, RRT-Connect and the optimising extras.

Every planner shares one validity checker (the state's cell is free) and one motion
validator: the exact voxel walk of `kernels.segment_free`, so an accepted edge never cuts
a blocked cell, whatever its length. OMPL's global seed is reset from `Problem.seed`
before each query, so runs are reproducible.

PRM: OMPL's `PRM.solve` checks for a solution in a second thread, which makes its answer
depend on thread timing. So the learning phase (OMPL's `growRoadmap` / `expandRoadmap`,
2:1 as OMPL does) runs in fixed-size batches driven by iteration-count termination
conditions, and the query phase (start and goal joined to their nearest roadmap nodes,
then Dijkstra) runs on the exported roadmap with scipy. Same seed, same roadmap, same path.
"""

from __future__ import annotations

import contextlib
import gc

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planners import kernels
from planners.base import Deadline, Planner
from planners.problem import PlanningError, PlanStatus, Problem
from planners.registry import register

ou.setLogLevel(ou.LogLevel.LOG_WARN)


@contextlib.contextmanager
def _ompl_silent():
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    try:
        yield
    finally:
        ou.setLogLevel(ou.LogLevel.LOG_WARN)


def _seed_ompl(seed: int) -> None:
    # OMPL treats 0 as "pick a random seed"; it also logs an error when reseeding after
    # its first RNG, yet resets the seed generator all the same, which is all we need.
    with _ompl_silent():
        ou.RNG.setSeed(int(seed) % (2**31 - 2) + 1)


class _GridMotionValidator(ob.MotionValidator):
    """Exact motion check: the segment's voxel walk touches only free cells."""

    def __init__(self, si, problem: Problem):
        super().__init__(si)
        self._grid = problem.grid3
        self._origin = problem.origin_m
        self._res = problem.resolution_m
        self._dims = problem.dims
        self.calls = 0

    def _cells(self, state):
        o, r = self._origin, self._res
        if self._dims == 2:
            return (state[0] - o[0]) / r, (state[1] - o[1]) / r, 0.5
        return (state[0] - o[0]) / r, (state[1] - o[1]) / r, (state[2] - o[2]) / r

    def checkMotion(self, s1, s2, *last_valid):  # noqa: N802 (OMPL's name)
        self.calls += 1
        return bool(kernels.segment_free(self._grid, *self._cells(s1), *self._cells(s2)))


class _OmplSetup:
    """Space, space information and problem definition for one `Problem`."""

    def __init__(self, problem: Problem):
        dims = problem.dims
        self.problem = problem
        self.space = ob.RealVectorStateSpace(dims)
        bounds = ob.RealVectorBounds(dims)
        lo, hi = problem.bounds_min, problem.bounds_max
        for d in range(dims):
            # Stay a hair inside the grid so that floor() never indexes one past the end.
            bounds.setLow(d, float(lo[d]))
            bounds.setHigh(d, float(hi[d] - 1e-9 * problem.resolution_m))
        self.space.setBounds(bounds)
        self.si = ob.SpaceInformation(self.space)
        occupied, origin, res = problem.occupied, problem.origin_m, problem.resolution_m
        shape = problem.shape

        if dims == 2:
            def valid(state) -> bool:
                i = int((state[0] - origin[0]) / res)
                j = int((state[1] - origin[1]) / res)
                return 0 <= i < shape[0] and 0 <= j < shape[1] and not occupied[i, j]
        else:
            def valid(state) -> bool:
                i = int((state[0] - origin[0]) / res)
                j = int((state[1] - origin[1]) / res)
                k = int((state[2] - origin[2]) / res)
                return 0 <= i < shape[0] and 0 <= j < shape[1] and 0 <= k < shape[2] and not occupied[i, j, k]

        self.si.setStateValidityChecker(valid)
        self.motion_validator = _GridMotionValidator(self.si, problem)
        self.si.setMotionValidator(self.motion_validator)
        self.si.setup()
        self.pdef = ob.ProblemDefinition(self.si)
        self.start = self._state(problem.start)
        self.goal = self._state(problem.goal)
        self.pdef.setStartAndGoalStates(self.start, self.goal)

    def _state(self, point):
        s = self.space.allocState()
        for d, v in enumerate(point):
            s[d] = float(v)
        return s

    def solution_points(self) -> np.ndarray:
        path = self.pdef.getSolutionPath()
        return np.array([[path.getState(i)[d] for d in range(self.problem.dims)]
                         for i in range(path.getStateCount())])

    def close(self) -> None:
        """Drop the OMPL objects now (nanobind warns about objects alive at exit)."""
        for attr in ("pdef", "motion_validator", "si", "space", "start", "goal"):
            self.__dict__.pop(attr, None)
        gc.collect(0)  # young generation only: a full collection costs ~50 ms here


def _count_condition(limit: int, deadline: Deadline):
    """A termination condition after `limit` evaluations, or when the deadline passes."""
    count = [0]

    def done() -> bool:
        count[0] += 1
        return count[0] > limit or deadline.expired()

    return ob.PlannerTerminationCondition(done), count


def _solve(name: str, planner, ptc):
    """OMPL's solve, with its C++ exceptions turned into a planning error."""
    try:
        return planner.solve(ptc)
    except RuntimeError as exc:
        raise PlanningError(PlanStatus.NO_PATH, f"{name}: OMPL failed: {exc}") from None


class _OmplTreePlanner(Planner):
    """A planner OMPL runs start to finish: stop at the first exact solution, or optimise."""

    ompl_class = None
    optimising = False

    def __init__(self, range_m: float | None = None, max_iterations: int = 200_000,
                 optimise_iterations: int = 1_500):
        self.range_m = range_m
        self.max_iterations = int(max_iterations)
        self.optimise_iterations = int(optimise_iterations)

    def _search(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        _seed_ompl(problem.seed)
        setup = _OmplSetup(problem)
        try:
            objective = None
            if self.optimising:
                # An infinite threshold makes the first solution good enough (phase 1).
                objective = ob.PathLengthOptimizationObjective(setup.si)
                objective.setCostThreshold(ob.Cost(float("inf")))
                setup.pdef.setOptimizationObjective(objective)
            planner = self.ompl_class(setup.si)
            if self.range_m is not None and hasattr(planner, "setRange"):
                planner.setRange(float(self.range_m))
            planner.setProblemDefinition(setup.pdef)
            planner.setup()
            # Iteration counts, not seconds, decide when to stop (reproducible): others stop
            # at their first exact solution, optimising planners go on for a fixed number of
            # iterations after it. All stop at the deadline.
            ptc, count = _count_condition(self.max_iterations, deadline)
            status = _solve(self.name, planner, ptc)
            exact = setup.pdef.hasExactSolution()
            iterations = count[0]
            if exact and objective is not None:
                # Phase 2: keep improving the same tree for a fixed number of iterations.
                objective.setCostThreshold(ob.Cost(0.0))
                ptc, count = _count_condition(self.optimise_iterations, deadline)
                _solve(self.name, planner, ptc)
                iterations += count[0]
            if not exact:
                if deadline.expired():
                    raise PlanningError(PlanStatus.TIMEOUT, f"{self.name}: no path within {deadline.seconds} s")
                raise PlanningError(PlanStatus.TIMEOUT, f"{self.name}: no path after {iterations} iterations ({status})")
            return setup.solution_points(), iterations
        finally:
            setup.close()


# RRT and RRT-Connect find an easy way in milliseconds; one they have not found in a fifth
# of the budget with the risk zone (or unexplored space) blocked is a narrow one, and the
# plain grid usually has a wide one: RRT-Connect's half-budget strict searches cost 1-2 s
# per replan on PX4 once unexplored space was costed (indoor-unstructured-3d).
FAST_TREE_STRICT_SHARE = 0.2


@register("rrt", "OMPL RRT: one tree from the start, goal-biased")
class RRT(_OmplTreePlanner):
    name = "rrt"
    ompl_class = og.RRT
    strict_budget_share = FAST_TREE_STRICT_SHARE


@register("rrtconnect", "OMPL RRT-Connect: two trees grown toward each other")
class RRTConnect(_OmplTreePlanner):
    name = "rrtconnect"
    ompl_class = og.RRTConnect
    strict_budget_share = FAST_TREE_STRICT_SHARE


@register("rrtstar", "OMPL RRT*: asymptotically optimal RRT, fixed iteration budget")
class RRTStar(_OmplTreePlanner):
    name = "rrtstar"
    ompl_class = og.RRTstar
    optimising = True


@register("informed_rrtstar", "OMPL Informed RRT*: RRT* sampling the ellipse of better paths")
class InformedRRTStar(_OmplTreePlanner):
    name = "informed_rrtstar"
    ompl_class = og.InformedRRTstar
    optimising = True


@register("bitstar", "OMPL BIT*: batch informed trees, fixed iteration budget")
class BITStar(_OmplTreePlanner):
    name = "bitstar"
    ompl_class = og.BITstar
    optimising = True


@register("prm", "OMPL PRM roadmap (learning phase) with a Dijkstra query")
class PRM(Planner):
    name = "prm"

    def __init__(self, batch_samples: int = 300, connect_k: int = 10):
        self.batch_samples = int(batch_samples)
        self.connect_k = int(connect_k)

    def _search(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        _seed_ompl(problem.seed)
        setup = _OmplSetup(problem)
        try:
            prm = og.PRM(setup.si)
            prm.setProblemDefinition(setup.pdef)
            prm.setup()
            rounds = 0
            while not deadline.expired():
                rounds += 1
                prm.growRoadmapPtc(_count_condition(self.batch_samples, deadline)[0])
                prm.expandRoadmapPtc(_count_condition(self.batch_samples // 2, deadline)[0])
                path = self._query(problem, prm, setup)
                if path is not None:
                    return path, prm.milestoneCount()
            raise PlanningError(PlanStatus.TIMEOUT,
                                f"prm: start and goal not connected within {deadline.seconds} s "
                                f"({prm.milestoneCount()} milestones)")
        finally:
            setup.close()

    def _query(self, problem: Problem, prm, setup: _OmplSetup) -> np.ndarray | None:
        """Join start and goal to the roadmap and run Dijkstra; None when not connected."""
        data = ob.PlannerData(setup.si)
        prm.getPlannerData(data)
        n = data.numVertices()
        if n == 0:
            return None
        dims = problem.dims
        nodes = np.array([[data.getVertex(i).getState()[d] for d in range(dims)] for i in range(n)])
        rows, cols = [], []
        for i in range(n):
            for j in data.getEdges(i):
                rows.append(i)
                cols.append(j)
        points = np.vstack([nodes, problem.start, problem.goal])
        s_idx, g_idx = n, n + 1
        tree = cKDTree(nodes)
        k = min(self.connect_k, n)
        for idx, point in ((s_idx, problem.start), (g_idx, problem.goal)):
            _, near = tree.query(point, k=k)
            for j in np.atleast_1d(near):
                if problem.segment_free(point, nodes[j]):
                    rows += [idx, int(j)]
                    cols += [int(j), idx]
        if problem.segment_free(problem.start, problem.goal):
            rows += [s_idx, g_idx]
            cols += [g_idx, s_idx]
        rows_a, cols_a = np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64)
        weights = np.linalg.norm(points[rows_a] - points[cols_a], axis=1) + 1e-12
        graph = coo_matrix((weights, (rows_a, cols_a)), shape=(n + 2, n + 2)).tocsr()
        dist, pred = dijkstra(graph, indices=s_idx, return_predecessors=True)
        if not np.isfinite(dist[g_idx]):
            return None
        order = [g_idx]
        while order[-1] != s_idx:
            order.append(int(pred[order[-1]]))
        return points[order[::-1]]
