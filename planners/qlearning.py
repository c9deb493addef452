"""Tabular Q-learning on the grid (Alg. 9, Eq. 4.14).

States are grid cells, actions the 8 (2D) or 26 (3D) moves (no corner cutting). Each
episode starts at the start cell and acts epsilon-greedily (epsilon decaying over the
episodes); the reward is negative for a move into an obstacle or out of the map (the
agent stays), positive for progress towards the goal (Euclidean, minus the step's
length) and large at the goal. Training stops as soon as the greedy roll-out of the
table reaches the goal (Alg. 9's second loop), or at the time budget.

3D rooms at 0.1 m have a million cells and 26 actions; training runs on a grid coarsened
until it has at most `max_cells` cells (a coarse cell is blocked when any of its cells
is, so the coarse path is free on the fine grid), and says so in `PlanResult.info`.
The training loop is compiled (numba): a Python loop would spend seconds per thousand
episodes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planners import kernels
from planners.base import Deadline, Planner
from planners.coarse import coarsen, factor_for
from planners.problem import PlanningError, PlanStatus, Problem
from planners.registry import register

GOAL_REWARD = 100.0
COLLISION_REWARD = -10.0


@njit(cache=True, nogil=True)
def _flat(x, y, z, ny, nz):
    return (x * ny + y) * nz + z


@njit(cache=True, nogil=True)
def q_train(grid, q, start, goal, n_actions, offsets, lengths, via, via_count, episodes, max_steps, alpha,
            gamma, eps_start, eps_end, episode0, total_episodes, seed):
    """Run `episodes` epsilon-greedy episodes, updating `q` (cells, actions) in place (Eq. 4.14)."""
    np.random.seed(seed)
    nx, ny, nz = grid.shape
    gx, gy, gz = goal[0], goal[1], goal[2]
    reached = 0
    for ep in range(episodes):
        frac = (episode0 + ep) / max(total_episodes - 1, 1)
        eps = eps_start + (eps_end - eps_start) * min(frac, 1.0)
        x, y, z = start[0], start[1], start[2]
        for _ in range(max_steps):
            s = _flat(x, y, z, ny, nz)
            if np.random.random() < eps:
                a = np.random.randint(n_actions)
            else:
                a = 0
                best = q[s, 0]
                for k in range(1, n_actions):
                    if q[s, k] > best:
                        best = q[s, k]
                        a = k
            done = False
            if kernels.move_allowed(grid, x, y, z, a, offsets, via, via_count):
                xx, yy, zz = x + offsets[a, 0], y + offsets[a, 1], z + offsets[a, 2]
                d_old = math.sqrt((x - gx) ** 2 + (y - gy) ** 2 + (z - gz) ** 2)
                d_new = math.sqrt((xx - gx) ** 2 + (yy - gy) ** 2 + (zz - gz) ** 2)
                if xx == gx and yy == gy and zz == gz:
                    r = GOAL_REWARD
                    done = True
                else:
                    r = (d_old - d_new) - 0.1 * lengths[a]
            else:
                xx, yy, zz = x, y, z
                r = COLLISION_REWARD
            s2 = _flat(xx, yy, zz, ny, nz)
            future = 0.0
            if not done:
                future = q[s2, 0]
                for k in range(1, n_actions):
                    if q[s2, k] > future:
                        future = q[s2, k]
            q[s, a] += alpha * (r + gamma * future - q[s, a])
            x, y, z = xx, yy, zz
            if done:
                reached += 1
                break
    return reached


@njit(cache=True, nogil=True)
def q_rollout(grid, q, start, goal, n_actions, offsets, via, via_count, max_steps):
    """Greedy roll-out over allowed moves; (cells, count), count = -1 if it loops or stalls."""
    nx, ny, nz = grid.shape
    cells = np.empty((max_steps + 1, 3), dtype=np.int64)
    visited = np.zeros(grid.shape, dtype=np.uint8)
    x, y, z = start[0], start[1], start[2]
    cells[0, 0], cells[0, 1], cells[0, 2] = x, y, z
    visited[x, y, z] = 1
    for i in range(1, max_steps + 1):
        s = _flat(x, y, z, ny, nz)
        a = -1
        best = -np.inf
        for k in range(n_actions):
            if q[s, k] > best and kernels.move_allowed(grid, x, y, z, k, offsets, via, via_count):
                best = q[s, k]
                a = k
        if a < 0:
            return cells, -1
        x, y, z = x + offsets[a, 0], y + offsets[a, 1], z + offsets[a, 2]
        if visited[x, y, z]:
            return cells, -1  # a loop: the table does not lead to the goal yet
        visited[x, y, z] = 1
        cells[i, 0], cells[i, 1], cells[i, 2] = x, y, z
        if x == goal[0] and y == goal[1] and z == goal[2]:
            return cells, i + 1
    return cells, -1


@register("qlearning", "tabular Q-learning on the grid (Alg. 9), compiled, on a coarser grid in 3D")
class QLearning(Planner):
    name = "qlearning"

    def __init__(self, alpha: float = 0.5, gamma: float = 0.99, epsilon_start: float = 0.5, epsilon_end: float = 0.05,
                 episodes: int = 20_000, chunk: int = 200, max_cells: int = 40_000, optimism: float = GOAL_REWARD):
        """Learning rate `alpha`, discount `gamma`, epsilon from `epsilon_start` to
        `epsilon_end` over at most `episodes`, checked every `chunk` episodes; the table
        starts at `optimism` (0 is the textbook start)."""
        if not (0 < alpha <= 1 and 0 < gamma < 1 and 0 <= epsilon_end <= epsilon_start <= 1):
            raise ValueError("need 0 < alpha <= 1, 0 < gamma < 1, 0 <= epsilon_end <= epsilon_start <= 1")
        self.alpha, self.gamma = alpha, gamma
        self.eps_start, self.eps_end = epsilon_start, epsilon_end
        self.episodes, self.chunk, self.max_cells = episodes, chunk, max_cells
        self.optimism = optimism  # initial Q: untried moves look promising, so they get tried
        self.last_info: dict = {}

    def _training_grid(self, problem: Problem) -> tuple[int, Problem]:
        """The coarsest grid of at most `max_cells` cells (8 times that at most, to keep a
        passage open) on which the start still reaches the goal.

        Why: a coarse cell is blocked when any of its cells is, so pooling closes passages
        narrower than a few coarse cells: a 1.2 m window left Q-learning with no way through
        in 4 of 4 seeds, while A* went through it. Finer grids are tried until the start's
        free region holds the goal (face neighbours: a route the agent can walk)."""
        factor = factor_for(problem, self.max_cells)
        endpoints_blocked = False
        while factor >= 1:
            coarse = coarsen(problem, factor)  # None when an endpoint's coarse cell is blocked
            if coarse is not None and np.prod(coarse.shape) > 8 * self.max_cells:
                break
            if coarse is None:
                endpoints_blocked = True
            else:
                if coarse.joined(diagonal=False):
                    return factor, coarse
            factor //= 2
        if endpoints_blocked and factor < 1:
            raise PlanningError(PlanStatus.NO_PATH, "qlearning: start or goal too close to obstacles for a "
                                                    "coarse enough grid")
        raise PlanningError(PlanStatus.NO_PATH, "qlearning: no grid coarse enough to train on keeps a way from the "
                                                f"start to the goal open (finest tried: {factor * 2} cells to one, "
                                                f"{problem.resolution_m * factor * 2:g} m)")

    def _search(self, problem: Problem, deadline: Deadline) -> tuple[np.ndarray, int]:
        factor, coarse = self._training_grid(problem)
        grid = coarse.grid3
        start = np.array(coarse.cell_index(problem.start) + ((0,) if coarse.dims == 2 else ()), dtype=np.int64)
        goal = np.array(coarse.cell_index(problem.goal) + ((0,) if coarse.dims == 2 else ()), dtype=np.int64)
        n_actions = 26 if problem.dims == 3 else 8
        q = np.full((grid.size, n_actions), float(self.optimism))
        max_steps = 4 * int(sum(grid.shape))
        rollout_steps = int(grid.size)
        episodes = 0
        self.last_info = {"grid_factor": factor, "grid_cells": int(grid.size), "cell_m": coarse.resolution_m}
        while episodes < self.episodes:
            if deadline.expired():
                raise PlanningError(PlanStatus.TIMEOUT, f"qlearning: greedy policy not at the goal after "
                                                        f"{episodes} episodes in {deadline.seconds} s")
            n = min(self.chunk, self.episodes - episodes)
            q_train(grid, q, start, goal, n_actions, kernels._OFFSETS, kernels._OFFSET_LENGTHS, kernels._VIA,
                    kernels._VIA_COUNT, n, max_steps, self.alpha, self.gamma, self.eps_start, self.eps_end,
                    episodes, self.episodes, problem.seed * 1_000_003 + episodes)
            episodes += n
            cells, count = q_rollout(grid, q, start, goal, n_actions, kernels._OFFSETS, kernels._VIA,
                                     kernels._VIA_COUNT, rollout_steps)
            if count > 0:
                self.last_info["episodes"] = episodes
                path = coarse.cell_center(cells[:count])
                return np.vstack([problem.start, path, problem.goal]), episodes
        raise PlanningError(PlanStatus.NO_PATH, f"qlearning: greedy policy not at the goal after {episodes} episodes")
