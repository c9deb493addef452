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


MOVER_HALF_HEIGHT_M = 3.0  # a detection gives a centre and a radius, not a height: assume a tall one


def with_moving_obstacles(grid: OccupancyGrid, swept=(), clear=()) -> OccupancyGrid:
    """A copy of `grid` without the voxels of tracked moving obstacles where they are now
    (`clear`: (centre, radius) pairs), and with their predicted sweep marked occupied
    (`swept`: (centres (K, 3), radius) pairs: where each will be over the next seconds).

    The map sees a moving obstacle as voxels where it was; planning around those would
    chase it. Its motion is handled in time instead (waiting, side-stepping), and a
    detour plans around the sweep. A detection has no height, so both are tall discs:
    the radius across, `MOVER_HALF_HEIGHT_M` up and down.
    """
    occupied = grid.occupied.copy()
    res, origin = grid.resolution_m, np.asarray(grid.origin_m, dtype=float)
    for centre, radius in clear:
        _stamp_disc(occupied, origin, res, np.asarray(centre, dtype=float), float(radius) + 2 * res, False)
    for centres, radius in swept:
        for c in np.atleast_2d(centres):
            _stamp_disc(occupied, origin, res, c, float(radius), True)
    return OccupancyGrid(occupied, origin.copy(), res)


def _stamp_disc(occupied: np.ndarray, origin: np.ndarray, res: float, centre: np.ndarray, radius: float,
                value: bool) -> None:
    dims = occupied.ndim
    c = centre[:dims]
    reach = np.array([radius, radius, MOVER_HALF_HEIGHT_M][:dims])
    shape = np.array(occupied.shape)
    lo = np.clip(np.floor((c - reach - origin) / res).astype(int), 0, shape)
    hi = np.clip(np.ceil((c + reach - origin) / res).astype(int) + 1, 0, shape)
    if np.any(hi <= lo):
        return
    axes = [origin[d] + (np.arange(lo[d], hi[d]) + 0.5) * res - c[d] for d in range(2)]
    dist2 = axes[0][:, None] ** 2 + axes[1][None, :] ** 2
    disc = dist2 <= (radius + res * np.sqrt(2) / 2) ** 2
    window = tuple(slice(a, b) for a, b in zip(lo, hi))
    if dims == 3:
        disc = np.broadcast_to(disc[:, :, None], tuple(hi - lo))
    if value:
        occupied[window] |= disc
    else:
        occupied[window] &= ~disc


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
