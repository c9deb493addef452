"""Swarm planners: particle swarm (PSO, Alg. 6), grey wolf (GWO, Alg. 7), glowworm (GSO, Alg. 8).

Each agent is a whole path: a fixed number of intermediate waypoints between start and
goal. The cost the dissertation describes, for every agent at once (one compiled call, no Python loop over
agents): path length, plus a collision penalty from a distance field of the grid along
every segment (blocked cells touched, weighted by how deep they lie inside obstacles),
plus the risk-zone cost of the cells crossed.

Two variants of each, chosen with `init`:
- `init="seeded"` (the default): the swarm starts around a cheap feasible path, A* on a
  grid coarsened until it has at most ~60k cells, shortcut (Alg. 12), with waypoints added
  on long legs. The swarm then optimises its shape; the best path that passes the exact
  collision check is returned, so the seed is the worst case. This goes beyond the
  dissertation, whose swarms started at random and failed on the hardest maps.
- `init="random"`: the dissertation's variant, agents uniform in the map. Its best agent
  is returned as found, and the base class rejects it if it crosses an obstacle, which is
  how the dissertation's collision-prevention column can be reproduced honestly.

`PlanResult.info["raw_optimum_collided"]` tells whether the swarm's own best agent
(before falling back to a verified one) crossed an obstacle.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planners import kernels
from planners.base import Deadline, Planner
from planners.problem import PlanningError, PlanStatus, Problem, path_length
from planners.coarse import coarsen, factor_for
from planners.registry import register

COLLISION_WEIGHT = 100.0  # cost per blocked cell touched (times the cell size, plus its depth)
RISK_WEIGHT = 1.0  # times the risk layer's cost per metre
MAX_SEED_CELLS = 60_000


class PathCost:
    """Vectorised cost of many paths (S, n, dims) with fixed start and goal.

    Every segment of every path is walked through the grid in one compiled call
    (`kernels.segments_cost`): blocked cells it touches, weighted by their depth, and the
    risk cost of the cells it crosses. Exact walks rather than samples: an optimiser
    would otherwise learn to thread between the sample points through obstacle corners.
    """

    def __init__(self, problem: Problem):
        self.problem = problem
        blocked = problem.grid3.astype(bool)
        # depth of each blocked cell inside its obstacle, in cells: a gradient out of walls
        self.depth = ndimage.distance_transform_edt(blocked).astype(np.float32) if blocked.any() \
            else np.zeros(blocked.shape, np.float32)
        self.use_risk = problem.has_risk
        self.risk = problem.risk3 if self.use_risk else np.zeros((1, 1, 1), np.float32)
        self.lo = problem.bounds_min
        self.hi = problem.bounds_max - 1e-6
        self.start, self.goal = problem.start, problem.goal

    def full(self, waypoints: np.ndarray) -> np.ndarray:
        s = waypoints.shape[0]
        start = np.broadcast_to(self.start, (s, 1, len(self.start)))
        goal = np.broadcast_to(self.goal, (s, 1, len(self.goal)))
        return np.concatenate([start, waypoints, goal], axis=1)

    def __call__(self, waypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cost, blocked cells touched) of each path."""
        paths = self.full(waypoints)  # (S, n+2, d)
        s, m, _ = paths.shape
        length = np.linalg.norm(np.diff(paths, axis=1), axis=2).sum(axis=1)
        cells = self.problem.to_cells3(paths.reshape(-1, paths.shape[2])).reshape(s, m, 3)
        a = np.ascontiguousarray(cells[:, :-1].reshape(-1, 3))
        b = np.ascontiguousarray(cells[:, 1:].reshape(-1, 3))
        blocked, risk = kernels.segments_cost(self.problem.grid3, self.depth, self.risk, self.use_risk, a, b)
        blocked = blocked.reshape(s, m - 1).sum(axis=1)
        res = self.problem.resolution_m
        cost = length + COLLISION_WEIGHT * res * blocked + RISK_WEIGHT * res * risk.reshape(s, m - 1).sum(axis=1)
        return cost, blocked

    def clip(self, waypoints: np.ndarray) -> np.ndarray:
        return np.clip(waypoints, self.lo, self.hi)  # Alg. 6 step 9: stay in the map


def coarse_seed(problem: Problem, deadline: Deadline) -> np.ndarray | None:
    """A feasible polyline from A* on a coarsened grid (a coarse cell is blocked if any of
    its cells is), shortcut on the fine grid; None if there is none."""
    from planners import postprocess
    from planners.registry import create

    factor = factor_for(problem, MAX_SEED_CELLS)
    for f in sorted({factor, 1}, reverse=True):
        coarse = coarsen(problem, f)
        if coarse is None:
            continue
        try:
            raw = create("astar", smooth=False).plan(coarse).raw_path
        except PlanningError:
            if deadline.expired():
                return None
            continue
        raw[0], raw[-1] = problem.start, problem.goal
        if problem.path_free(raw):
            return postprocess.shortcut(problem, raw)
    return None


def densify_waypoints(polyline: np.ndarray, min_interior: int, max_leg_m: float) -> np.ndarray:
    """Interior waypoints of `polyline` with points added on its legs (on the polyline, so a
    free polyline stays free) until there are `min_interior` and no leg is over `max_leg_m`."""
    legs = np.diff(polyline, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    pieces = np.maximum(np.ceil(lengths / max_leg_m), 1).astype(int)
    while pieces.sum() - 1 < min_interior:
        pieces[np.argmax(lengths / pieces)] += 1
    pts = [polyline[i] + legs[i] * k / pieces[i] for i in range(len(legs)) for k in range(1, pieces[i] + 1)]
    return np.array(pts[:-1])  # the last one is the goal


class SwarmPlanner(Planner):
    """What PSO, GWO and GSO share: encoding, cost, initialisation, the verified return."""

    handles_risk = True  # the risk cost is part of the objective

    def __init__(self, agents: int = 30, iterations: int = 150, waypoints: int = 6, init: str = "seeded",
                 patience: int | None = None):
        """`agents` paths of at least `waypoints` intermediate points, at most `iterations`
        generations, stopping after `patience` without improvement (default: 30 when seeded,
        never for the dissertation's random start, which runs every generation)."""
        if init not in ("seeded", "random"):
            raise ValueError(f"init must be 'seeded' or 'random', got {init!r}")
        if agents < 2 or iterations < 1 or waypoints < 1:
            raise ValueError("need at least 2 agents, 1 iteration and 1 waypoint")
        self.agents, self.iterations, self.n_waypoints, self.init = agents, iterations, waypoints, init
        self.patience = patience if patience is not None else (30 if init == "seeded" else iterations)
        self.last_info: dict = {}

    # subclasses: one generation
    def _start(self, x: np.ndarray, cost: np.ndarray, rng: np.random.Generator) -> None: ...

    def _step(self, x: np.ndarray, cost: np.ndarray, w: float, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def _search(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        rng = np.random.default_rng(problem.seed)
        f = PathCost(problem)
        span = problem.bounds_max - problem.bounds_min
        if self.init == "seeded":
            seed_path = coarse_seed(problem, deadline)
            if seed_path is None:
                raise PlanningError(PlanStatus.NO_PATH, f"{self.name}: no feasible path to start the swarm from")
            base = densify_waypoints(seed_path, self.n_waypoints, max_leg_m=float(np.linalg.norm(span)) / 8)
            self.scale = 2.0 * problem.resolution_m + 0.02 * float(span.max())  # spread around the seed
            x = base[None] + rng.normal(0.0, self.scale, (self.agents,) + base.shape)
            x[0] = base
        else:
            base = None
            self.scale = float(span.max()) / 10
            x = problem.bounds_min + rng.random((self.agents, self.n_waypoints, problem.dims)) * span
        x = f.clip(x)
        cost, inside = f(x)
        self._start(x, cost, rng)
        best_x, best_cost = x[np.argmin(cost)].copy(), float(cost.min())
        pool = [(c, xi.copy()) for c, xi in zip(cost, x)]  # candidates for the verified return
        since_better, it = 0, 0
        for it in range(1, self.iterations + 1):
            if deadline.expired():
                break
            w = 2.0 * (1.0 - (it - 1) / max(self.iterations - 1, 1))  # 2 -> 0 linearly (Eqs. 4.5-4.7)
            x = f.clip(self._step(x, cost, w, rng))
            cost, inside = f(x)
            i = int(np.argmin(cost))
            if cost[i] < best_cost - 1e-9:
                best_x, best_cost, since_better = x[i].copy(), float(cost[i]), 0
                pool.append((best_cost, best_x.copy()))
            else:
                since_better += 1
                if since_better >= self.patience:
                    break
        best_path = f.full(best_x[None])[0]
        collided = not problem.path_free(best_path)
        self.last_info = {"raw_optimum_collided": collided, "iterations": it, "init": self.init,
                          "waypoints": int(best_x.shape[0])}
        if not collided or self.init == "random":
            return best_path, it  # a colliding optimum of the faithful variant is rejected by the base
        for _, cand in sorted(pool, key=lambda c: c[0]):  # cheapest verified candidate
            path = f.full(cand[None])[0]
            if problem.path_free(path):
                return path, it
        return f.full(base[None])[0], it  # the seed itself (free by construction)


@register("pso", "particle swarm over waypoint paths (Alg. 6), seeded by a coarse A* path; init='random' as in the dissertation")
class PSO(SwarmPlanner):
    """Eq. 4.5 with personal and global bests (the dissertation writes the best path in
    both terms; the usual form pulls towards each particle's own best and the swarm's)."""

    name = "pso"

    def __init__(self, c1: float = 1.5, c2: float = 1.5, max_velocity: float = 0.2, agents: int = 30, iterations: int = 150, waypoints: int = 6, init: str = "seeded",
                 patience: int | None = None):
        super().__init__(agents=agents, iterations=iterations, waypoints=waypoints, init=init, patience=patience)
        self.c1, self.c2, self.max_velocity = c1, c2, max_velocity

    def _start(self, x, cost, rng):
        self.v = np.zeros_like(x)
        self.pbest, self.pbest_cost = x.copy(), cost.copy()
        self.prev_cost = cost

    def _step(self, x, cost, w, rng):
        better = cost < self.pbest_cost
        self.pbest[better], self.pbest_cost[better] = x[better], cost[better]
        g = self.pbest[np.argmin(self.pbest_cost)]
        r1, r2 = rng.random(x.shape), rng.random(x.shape)
        # w runs 2 -> 0 as the dissertation says; scaled by 1/2 so early generations explore
        # without the velocities growing without bound
        self.v = 0.5 * w * self.v + self.c1 * r1 * (self.pbest - x) + self.c2 * r2 * (g - x)
        vmax = self.max_velocity * self.scale * 5
        self.v = np.clip(self.v, -vmax, vmax)  # Alg. 6 step 7
        return x + self.v


@register("gwo", "grey wolf optimiser over waypoint paths (Alg. 7), seeded; init='random' as in the dissertation")
class GWO(SwarmPlanner):
    """Alpha, beta and delta lead; each wolf moves to the mean of the three positions they
    pull it to (Eqs. 4.6-4.7), a = w running 2 -> 0, C = c1 * r (c1 = 1.5)."""

    name = "gwo"

    def __init__(self, c1: float = 1.5, agents: int = 30, iterations: int = 150, waypoints: int = 6, init: str = "seeded",
                 patience: int | None = None):
        super().__init__(agents=agents, iterations=iterations, waypoints=waypoints, init=init, patience=patience)
        self.c1 = c1

    def _start(self, x, cost, rng):
        order = np.argsort(cost)[:3]
        self.leaders = x[order].copy()
        self.leader_cost = cost[order].copy()

    def _step(self, x, cost, w, rng):
        # keep the three best seen so far
        allx = np.concatenate([self.leaders, x])
        allc = np.concatenate([self.leader_cost, cost])
        order = np.argsort(allc)[:3]
        self.leaders, self.leader_cost = allx[order].copy(), allc[order].copy()
        moved = np.zeros_like(x)
        for leader in self.leaders:
            a = w * (2 * rng.random(x.shape) - 1)  # A in [-w, w]
            c = self.c1 * rng.random(x.shape)
            d = np.abs(c * leader[None] - x)
            moved += leader[None] - a * d
        return moved / 3.0


@register("gso", "glowworm swarm over waypoint paths (Alg. 8), seeded; init='random' as in the dissertation")
class GSO(SwarmPlanner):
    """Luciferin (Eq. 4.8), neighbours within a range with more luciferin (4.9), a
    probabilistic choice (4.11), a step towards it (4.10), the range update (4.12-4.13)."""

    name = "gso"

    def __init__(self, decay: float = 0.4, enhancement: float = 0.6, beta: float = 0.08, neighbours: int = 5,
                 step: float = 0.5, agents: int = 30, iterations: int = 150, waypoints: int = 6, init: str = "seeded",
                 patience: int | None = None):
        super().__init__(agents=agents, iterations=iterations, waypoints=waypoints, init=init, patience=patience)
        self.decay, self.enhancement, self.beta, self.k_n, self.step_scale = decay, enhancement, beta, neighbours, step

    def _start(self, x, cost, rng):
        self.luciferin = np.zeros(len(x))
        flat = x.reshape(len(x), -1)
        spread = np.linalg.norm(flat[:, None] - flat[None], axis=2)
        self.max_range = float(spread.max()) + 1e-9
        self.range = np.full(len(x), self.max_range)

    def _step(self, x, cost, w, rng):
        # brighter for cheaper paths: the cost enters as its negative (Eq. 4.8's g_c)
        self.luciferin = (1 - self.decay) * self.luciferin + self.enhancement * (-cost)
        flat = x.reshape(len(x), -1)
        dist = np.linalg.norm(flat[:, None] - flat[None], axis=2)
        neighbour = (dist < self.range[:, None]) & (self.luciferin[None] > self.luciferin[:, None])  # Eq. 4.9
        out = x.copy()
        step = self.step_scale * self.scale * np.sqrt(x.shape[1]) * max(w, 0.1)
        for i in np.nonzero(neighbour.any(axis=1))[0]:
            j_all = np.nonzero(neighbour[i])[0]
            p = self.luciferin[j_all] - self.luciferin[i]  # Eq. 4.11
            j = rng.choice(j_all, p=p / p.sum())
            direction = flat[j] - flat[i]
            norm = np.linalg.norm(direction)
            if norm > 1e-12:  # Eq. 4.10
                out[i] = (flat[i] + min(step, norm) * direction / norm).reshape(x.shape[1:])
        n_v = neighbour.sum(axis=1)
        self.range = np.minimum(self.max_range, np.maximum(0.1, self.range + self.beta * (self.k_n - n_v)))  # 4.12-4.13
        return out
