"""Glue from maps to planners: a world (or occupancy grid) becomes a planning `Problem`."""

from __future__ import annotations

import math

import numpy as np

from mapping import OccupancyGrid, World, planning_layers, rasterise
from planners import Problem


def problem_from_grid(
    grid: OccupancyGrid,
    start: np.ndarray,
    goal: np.ndarray,
    robot_radius_m: float,
    risk_zone_m: float = 0.0,
    seed: int = 0,
    time_limit_s: float = 10.0,
    name: str = "",
) -> Problem:
    layers = planning_layers(grid, robot_radius_m, risk_zone_m)
    return Problem(
        occupied=layers.blocked.occupied,
        origin_m=layers.blocked.origin_m,
        resolution_m=layers.blocked.resolution_m,
        start=np.asarray(start, dtype=float),
        goal=np.asarray(goal, dtype=float),
        robot_radius_m=robot_radius_m,
        risk_cost=layers.risk_cost if risk_zone_m > 0 else None,
        seed=seed,
        time_limit_s=time_limit_s,
        name=name,
    )


def with_moving_obstacles(grid: OccupancyGrid, swept) -> OccupancyGrid:
    """A copy of `grid` with the predicted sweep of moving obstacles marked occupied.

    `swept` is a list of (centres (K, 3), radius): where each obstacle will be over the
    next seconds. Planning around the sweep is the time-agnostic, conservative way of
    keeping clear of something that moves; inflation by the robot radius follows as usual.
    """
    occupied = grid.occupied.copy()
    res, origin = grid.resolution_m, np.asarray(grid.origin_m, dtype=float)
    shape = np.array(occupied.shape)
    for centres, radius in swept:
        for c in np.atleast_2d(centres)[:, : occupied.ndim]:
            lo = np.clip(np.floor((c - radius - origin) / res).astype(int), 0, shape)
            hi = np.clip(np.ceil((c + radius - origin) / res).astype(int) + 1, 0, shape)
            if np.any(hi <= lo):
                continue
            axes = [origin[d] + (np.arange(lo[d], hi[d]) + 0.5) * res - c[d] for d in range(occupied.ndim)]
            dist2 = sum(np.meshgrid(*[a * a for a in axes], indexing="ij"))
            window = tuple(slice(a, b) for a, b in zip(lo, hi))
            occupied[window] |= dist2 <= (radius + res * np.sqrt(occupied.ndim) / 2) ** 2
    return OccupancyGrid(occupied, origin.copy(), res)


def problem_from_world(
    world: World,
    resolution_m: float | None = None,
    risk_zone_m: float = 0.0,
    seed: int = 0,
    time_limit_s: float = 10.0,
    start: np.ndarray | None = None,
    goal: np.ndarray | None = None,
) -> Problem:
    """The world as a known map: rasterised, inflated by its robot radius, with a risk layer."""
    grid = rasterise(world, resolution_m)
    return problem_from_grid(
        grid,
        world.start if start is None else start,
        world.goal if goal is None else goal,
        world.robot_radius_m,
        risk_zone_m,
        seed,
        time_limit_s,
        world.name,
    )


def nearest_free(problem: Problem, point: np.ndarray, max_m: float) -> np.ndarray | None:
    """The centre of the free cell nearest `point` within `max_m`, or None.

    Conservative inflation can leave a vehicle's own cell blocked when it has just seen
    something close: a plan then starts with a short step to here."""
    res = problem.resolution_m
    c = np.array(problem.cell_index(point))
    r = int(math.ceil(max_m / res))
    lo = np.maximum(c - r, 0)
    hi = np.minimum(c + r + 1, np.array(problem.shape))
    window = problem.occupied[tuple(slice(a, b) for a, b in zip(lo, hi))]
    free = np.argwhere(~window)
    if not len(free):
        return None
    centres = problem.origin_m + (free + lo + 0.5) * res
    best = centres[np.argmin(np.linalg.norm(centres - point, axis=1))]
    return best if np.linalg.norm(best - point) <= max_m else None
