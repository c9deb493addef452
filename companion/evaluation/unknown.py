"""The dissertation's Stage 1 (Sec. 5.5): plan in a map revealed as the vehicle advances.

The vehicle starts knowing nothing. It sees by line of sight: rays cast all around from
where it is (2D: a circle of rays, 3D: a sphere) mark the first obstacle cell each one
meets within the sensor range. It plans on what it knows (unknown counts as free), then
advances `step_m` along the path per step (1 m, as in the dissertation), looks again,
and replans from where it is whenever the rest of its path now comes within the robot
radius of a known obstacle. Planning time is the sum over every plan of a run, as the
dissertation's tables report it.

The flown path (the steps actually taken) is checked against the world's real geometry:
that is what "collision prevention" counts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

import dataclasses

from companion.planning import nearest_free, problem_from_grid
from mapping import OccupancyGrid, World, rasterise
from planners import PlanningError, create


@dataclass
class UnknownRun:
    status: str  # "ok", or the failing plan's status, or "stuck"
    plan_time_s: float
    plans: int
    flown_m: np.ndarray = field(repr=False)  # the path actually flown (N, dims)
    raw_collided: bool = False

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.flown_m, axis=0), axis=1).sum()) if len(self.flown_m) > 1 else 0.0


def ray_directions(dims: int, count: int) -> np.ndarray:
    """Evenly spread unit directions: a circle in 2D, a Fibonacci sphere in 3D."""
    if dims == 2:
        a = np.linspace(0, 2 * math.pi, count, endpoint=False)
        return np.column_stack([np.cos(a), np.sin(a)])
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    r = np.sqrt(1 - z * z)
    phi = math.pi * (3 - math.sqrt(5)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def reveal(truth: OccupancyGrid, known: np.ndarray, position: np.ndarray, directions: np.ndarray,
           range_m: float) -> int:
    """Mark in `known` the first occupied cell of `truth` along each ray; returns new cells."""
    res = truth.resolution_m
    steps = np.arange(0.5 * res, range_m, 0.5 * res)  # half-cell marching
    pts = position[None, None, :] + directions[:, None, :] * steps[None, :, None]  # (R, S, d)
    idx = np.floor((pts - truth.origin_m) / res).astype(np.int64)
    shape = np.array(truth.occupied.shape)
    inside = np.all((idx >= 0) & (idx < shape), axis=2)
    safe = np.where(inside[..., None], idx, 0)
    hit = truth.occupied[tuple(safe[..., k] for k in range(safe.shape[2]))] & inside
    # a ray stops at its first hit, and at the map's edge
    first = np.argmax(hit, axis=1)
    has = hit[np.arange(len(hit)), first]
    cells = safe[np.arange(len(hit)), first][has]
    before = int(known.sum())
    known[tuple(cells.T)] = True
    return int(known.sum()) - before


def _path_blocked(known: np.ndarray, grid: OccupancyGrid, path: np.ndarray, radius_m: float) -> bool:
    if not known.any() or len(path) < 2:
        return False
    centres = grid.origin_m + (np.argwhere(known) + 0.5) * grid.resolution_m
    seg = np.diff(path, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / (grid.resolution_m / 2)), 1).astype(int)
    samples = np.vstack([path[i] + seg[i] * (np.arange(n[i])[:, None] / n[i]) for i in range(len(seg))] + [path[-1:]])
    d, _ = cKDTree(centres).query(samples)
    return bool((d <= radius_m + grid.resolution_m * math.sqrt(known.ndim) / 2).any())


def walk(path: np.ndarray, distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(the piece of `path` within `distance_m` of its start, the rest starting where it ends)."""
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    acc = np.concatenate([[0.0], np.cumsum(lengths)])
    if distance_m >= acc[-1]:
        return path, path[-1:]
    i = int(np.searchsorted(acc, distance_m, side="right") - 1)
    point = path[i] + seg[i] * ((distance_m - acc[i]) / lengths[i])
    return np.vstack([path[: i + 1], point]), np.vstack([point, path[i + 1:]])


def fly_unknown(world: World, planner: str, seed: int = 0, time_limit_s: float = 10.0, risk_zone_m: float = 0.0,
                step_m: float = 1.0, range_m: float | None = None, rays: int | None = None,
                max_steps: int = 2000, planner_params: dict | None = None) -> UnknownRun:
    """One Stage-1 run of `planner` on `world` (static obstacles only)."""
    truth = rasterise(world)
    dims = world.dims
    range_m = range_m or (15.0 if dims == 2 else 8.0)
    directions = ray_directions(dims, rays or (720 if dims == 2 else 4000))
    known = np.zeros_like(truth.occupied)
    position = np.asarray(world.start, dtype=float)
    goal = np.asarray(world.goal, dtype=float)
    flown = [position.copy()]
    total, plans, path = 0.0, 0, None
    reveal(truth, known, position, directions, range_m)
    for _ in range(max_steps):
        if np.linalg.norm(position - goal) < 1e-6:
            return UnknownRun("ok", total, plans, np.array(flown))
        if path is None or _path_blocked(known, truth, path, world.robot_radius_m):
            known_grid = OccupancyGrid(known.copy(), truth.origin_m, truth.resolution_m)
            problem = problem_from_grid(known_grid, position, goal, world.robot_radius_m, risk_zone_m,
                                        seed=seed * 1000 + plans, time_limit_s=time_limit_s, name=world.name)
            step_out = None
            if not problem.points_free(position)[0]:  # just saw something close: step off it first
                step_out = nearest_free(problem, position, max_m=2.0)
                if step_out is not None:
                    problem = dataclasses.replace(problem, start=step_out)
            t0 = time.perf_counter()
            try:
                path = create(planner, **(planner_params or {})).plan(problem).path
                if step_out is not None:
                    path = np.vstack([position, path])
            except PlanningError as exc:
                total += time.perf_counter() - t0
                return UnknownRun(exc.status.value, total, plans + 1, np.array(flown), exc.raw_collided)
            total += time.perf_counter() - t0
            plans += 1
        done, path = walk(path, step_m)
        flown.extend(done[1:])
        position = done[-1].copy()
        reveal(truth, known, position, directions, range_m)
        if len(path) == 1:
            path = np.vstack([position, goal]) if np.linalg.norm(position - goal) > 1e-6 else None
    return UnknownRun("stuck", total, plans, np.array(flown))
