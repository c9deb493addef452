"""Worlds to occupancy grids, robot-radius inflation and the risk-zone cost layer.

Conventions, shared by every grid in Trilha:
- cell `i` along an axis covers `[origin + i*res, origin + (i+1)*res]`; arrays are indexed
  `[ix, iy]` or `[ix, iy, iz]` (x first), so `grid[tuple(idx)]` matches point order;
- rasterisation is conservative: a cell is occupied when an obstacle overlaps it at all;
- inflation is conservative too: a cell is blocked when *any* point of it lies within the
  robot radius of an occupied cell. So a path whose points all lie in free cells keeps the
  robot clear of the real obstacles, whatever the resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from mapping.world import Box, Cylinder, Sphere, World

DEFAULT_RISK_WEIGHT = 10.0


@dataclass(frozen=True)
class OccupancyGrid:
    """A boolean occupancy array with its placement in the ENU world frame."""

    occupied: np.ndarray  # bool, shape (nx, ny[, nz])
    origin_m: np.ndarray  # world coordinates of the corner of cell 0
    resolution_m: float

    @property
    def dims(self) -> int:
        return self.occupied.ndim

    @property
    def shape(self) -> tuple[int, ...]:
        return self.occupied.shape

    @property
    def extent_m(self) -> np.ndarray:
        return self.origin_m + np.array(self.shape) * self.resolution_m

    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """Integer cell index of each point (not clipped: may fall outside the grid)."""
        return np.floor((np.asarray(points, dtype=float) - self.origin_m) / self.resolution_m).astype(np.int64)

    def center_of(self, cells: np.ndarray) -> np.ndarray:
        return self.origin_m + (np.asarray(cells, dtype=float) + 0.5) * self.resolution_m


def grid_shape(bounds_min: np.ndarray, bounds_max: np.ndarray, resolution_m: float) -> tuple[int, ...]:
    """Cells needed to cover the bounds; exact multiples are not padded by float noise."""
    cells = (np.asarray(bounds_max) - np.asarray(bounds_min)) / resolution_m
    return tuple(int(n) for n in np.maximum(np.ceil(cells - 1e-9), 1))


def rasterise(world: World, resolution_m: float | None = None) -> OccupancyGrid:
    """Mark every cell that any static obstacle of `world` overlaps."""
    res = float(resolution_m or world.resolution_m)
    if res <= 0:
        raise ValueError(f"resolution must be positive, got {res}")
    shape = grid_shape(world.bounds_min, world.bounds_max, res)
    occupied = np.zeros(shape, dtype=bool)
    origin = np.asarray(world.bounds_min, dtype=float)
    for obstacle in world.obstacles:
        _rasterise_obstacle(obstacle, occupied, origin, res)
    return OccupancyGrid(occupied, origin, res)


def _rasterise_obstacle(obstacle, occupied: np.ndarray, origin: np.ndarray, res: float) -> None:
    dims = occupied.ndim
    lo, hi = obstacle.aabb()
    lo = np.asarray(lo, dtype=float)[:dims]
    hi = np.asarray(hi, dtype=float)[:dims]
    # Touching a cell's face is not overlapping it, except for zero-thickness solids.
    tol = 1e-6 * res
    thin = (hi - lo) < 2 * tol
    lo_cells = np.floor((lo - origin) / res + np.where(thin, 0.0, tol / res)).astype(int)
    hi_cells = np.ceil((hi - origin) / res - np.where(thin, 0.0, tol / res)).astype(int)
    lo_cells = np.clip(lo_cells, 0, np.array(occupied.shape))
    hi_cells = np.clip(np.maximum(hi_cells, lo_cells + thin.astype(int)), 0, np.array(occupied.shape))
    if np.any(hi_cells <= lo_cells):
        return
    window = tuple(slice(a, b) for a, b in zip(lo_cells, hi_cells))
    if isinstance(obstacle, Box):
        occupied[window] = True
        return
    # Round solids: a cell overlaps when its box comes closer to the centre than the radius.
    axes = [origin[d] + np.arange(lo_cells[d], hi_cells[d]) * res for d in range(dims)]
    cell_lo = np.meshgrid(*axes, indexing="ij")
    if isinstance(obstacle, Sphere):
        centre, n_round = obstacle.center, 3
    else:
        centre, n_round = obstacle.center, 2
    gap_sq = np.zeros(cell_lo[0].shape)
    for d in range(min(n_round, dims)):
        nearest = np.clip(centre[d], cell_lo[d], cell_lo[d] + res)
        gap_sq += (nearest - centre[d]) ** 2
    radius = obstacle.radius
    inside = gap_sq < (radius - tol) ** 2 if radius > tol else gap_sq <= radius**2
    occupied[window] |= inside


def clearance_lower_bound(occupied: np.ndarray, resolution_m: float, max_m: float | None = None) -> np.ndarray:
    """Per cell, a lower bound on the distance from any point of the cell to any occupied cell.

    Box-to-box distance between cells offset by k is sqrt(sum(max(|k_i| - 1, 0)^2)) * res;
    growing the occupied set by one cell (3^d block) turns that into the plain
    centre-to-centre Euclidean distance that scipy's exact EDT computes. With `max_m`,
    distances beyond it come back as inf, computed by stamping a ball around the occupied
    set's surface instead (same values below `max_m`, much faster on sparse maps).
    """
    if not occupied.any():
        return np.full(occupied.shape, np.inf)
    if max_m is not None:
        from mapping.inflate_kernels import ball_offsets, stamp_clearance

        offsets, gaps = ball_offsets(max_m / resolution_m)
        occ3 = occupied if occupied.ndim == 3 else occupied[:, :, None]
        out = np.full(occ3.shape, np.inf, dtype=np.float32)
        stamp_clearance(np.ascontiguousarray(occ3), offsets, gaps, out)
        out = out.reshape(occupied.shape).astype(np.float64) * resolution_m
        return out
    grown = ndimage.binary_dilation(occupied, structure=np.ones((3,) * occupied.ndim, dtype=bool))
    return ndimage.distance_transform_edt(~grown) * resolution_m


def _clearance(grid: OccupancyGrid, max_m: float, cache=None) -> np.ndarray:
    """`clearance_lower_bound` of the grid up to `max_m`, from `cache` (a
    `mapping.clearance_cache.ClearanceCache`) when one is kept."""
    if cache is not None:
        return cache.clearance(grid.occupied, grid.resolution_m, max_m, origin_m=grid.origin_m)
    return clearance_lower_bound(grid.occupied, grid.resolution_m, max_m=max_m)


def _blocked(clearance: np.ndarray, occupied: np.ndarray, robot_radius_m: float) -> np.ndarray:
    return (clearance <= robot_radius_m + 1e-9) | occupied


def _risk(clearance: np.ndarray, robot_radius_m: float, risk_zone_m: float, weight: float) -> np.ndarray:
    cost = np.zeros(clearance.shape, dtype=np.float32)
    if risk_zone_m > 0 and weight > 0:
        excess = clearance - robot_radius_m
        zone = (excess > 1e-9) & (excess <= risk_zone_m)
        cost[zone] = weight * (1.0 - 0.5 * excess[zone] / risk_zone_m)
    return cost


def _walled_clearance(grid: OccupancyGrid, radius_m: float, walls: bool, cache, walls_inset_m) -> np.ndarray:
    """`_clearance` up to just past `radius_m`, no more than the distance to the grid's
    (or the moved) faces when `walls`: what `inflate`, `free_at_radii` and `free_levels`
    compare radii against."""
    clearance = _clearance(grid, radius_m + 1e-6, cache)
    return with_walls(clearance, grid.resolution_m, walls_inset_m) if walls else clearance


def inflate(grid: OccupancyGrid, robot_radius_m: float, walls: bool = True, cache=None,
            walls_inset_m=None) -> OccupancyGrid:
    """Configuration-space grid: True where the robot's centre may not be (within the
    robot radius of an occupied cell or, with `walls`, of the grid's faces). `cache` and
    `walls_inset_m`: as for `planning_layers`."""
    clearance = _walled_clearance(grid, robot_radius_m, walls, cache, walls_inset_m)
    return OccupancyGrid(_blocked(clearance, grid.occupied, robot_radius_m), grid.origin_m, grid.resolution_m)


def free_at_radii(grid: OccupancyGrid, radii_m, walls: bool = True, cache=None,
                  walls_inset_m=None) -> list[np.ndarray]:
    """Per radius, where the robot's centre may be (`~inflate(grid, radius).occupied`), from
    one clearance computation: a planner's ladder of margins asks this of one map.
    `cache` and `walls_inset_m`: as for `planning_layers`."""
    radii = [float(r) for r in radii_m]
    if not radii:
        return []
    clearance = _walled_clearance(grid, max(radii), walls, cache, walls_inset_m)
    return [~_blocked(clearance, grid.occupied, r) for r in radii]


def free_levels(grid: OccupancyGrid, radii_m, walls: bool = True, cache=None, walls_inset_m=None) -> np.ndarray:
    """Per cell, at how many of `radii_m` the robot's centre may be there (uint8): a cell
    free at a radius is free at every smaller one, so level >= k means free at the k
    smallest. For `mapping.connectivity.widest_joined`; one clearance computation, as
    `free_at_radii`."""
    radii = sorted(float(r) for r in radii_m)
    levels = np.zeros(grid.occupied.shape, dtype=np.uint8)
    if not radii:
        return levels
    clearance = _walled_clearance(grid, radii[-1], walls, cache, walls_inset_m)
    clearance[grid.occupied] = -np.inf
    for r in radii:
        levels += clearance > r + 1e-9
    return levels


def cell_window(origin_m, resolution_m: float, shape, lo_m, hi_m) -> tuple[np.ndarray, np.ndarray]:
    """The cells (first, one past the last, per axis) of a grid at `origin_m` with cells of
    `resolution_m` and `shape` that the box `lo_m`..`hi_m` touches, clipped to the grid
    (empty on an axis where last <= first)."""
    origin, shape = np.asarray(origin_m, dtype=float), np.asarray(shape, dtype=np.int64)
    lo = np.clip(np.floor((np.asarray(lo_m, dtype=float) - origin) / resolution_m).astype(np.int64), 0, shape)
    hi = np.clip(np.ceil((np.asarray(hi_m, dtype=float) - origin) / resolution_m).astype(np.int64), 0, shape)
    return lo, hi


def unseen_shadows(occupied: np.ndarray, known: np.ndarray, reach_cells: int) -> np.ndarray:
    """Unobserved cells within `reach_cells` (along each axis) of an occupied one: where an
    obstacle seen in part may go on out of the camera's sight (a box's far corner, the end of
    a wall round a turn, a ledge above the view). Cells seen free are never in it, so a
    door or gap the camera looked through stays open. A cube rather than a ball: one
    separable maximum filter (17 ms on 1 M cells, against 64 ms for a ball's dilation)."""
    if reach_cells <= 0:
        return np.zeros(occupied.shape, dtype=bool)
    near = ndimage.maximum_filter(occupied.view(np.uint8), size=2 * int(reach_cells) + 1, mode="constant")
    return near.astype(bool) & ~known & ~occupied


def risk_cost(
    grid: OccupancyGrid,
    robot_radius_m: float,
    risk_zone_m: float,
    weight: float = DEFAULT_RISK_WEIGHT,
    walls: bool = True,
) -> np.ndarray:
    """Extra cost per metre for cells within `risk_zone_m` beyond the robot radius (Sec. 5.6),
    of an occupied cell or (`walls`) of the grid's faces.

    The cost is `weight` at the inflated boundary falling to `weight / 2` at the zone's edge,
    so a path crosses the zone only when going around costs more than ~`weight/2` times the
    distance inside it. Zero outside the zone, float32, same shape as the grid.
    """
    clearance = clearance_lower_bound(grid.occupied, grid.resolution_m)
    if walls:
        clearance = with_walls(clearance, grid.resolution_m)
    return _risk(clearance, robot_radius_m, risk_zone_m, weight)


@dataclass(frozen=True)
class PlanningLayers:
    """What a planner needs from a map: the configuration-space grid and the risk costs."""

    blocked: OccupancyGrid
    risk_cost: np.ndarray


def bounds_clearance(shape: tuple[int, ...], resolution_m: float) -> np.ndarray:
    """Per cell, the distance from any point of the cell to the faces of the grid, as
    `clearance_lower_bound` measures it to an occupied cell just outside them.

    Why: the grid is the operating area (a world's or a mission's bounds). Its faces, the
    floor above all, are obstacles a camera may never see (it looks level, not down), and
    the vehicle must stay inside them; as walls they are inflated like anything mapped."""
    return with_walls(np.full(shape, np.inf), resolution_m)


def with_walls(clearance: np.ndarray, resolution_m: float, inset_m=None) -> np.ndarray:
    """`clearance` (changed in place and returned) no more than the distance to the grid's
    faces, or, with `inset_m` = (low, high), to faces moved that far inside the grid's (metres,
    >= 0): an operating area whose place in the grid moves (`companion.drift`: sides known in
    the autopilot's frame, held in the map's). Per axis, an inset is one number or an array
    over the other axes (their shape, or broadcastable to it): a face moved in by more in some
    places than in others (`companion.flight`: more room from the sides kept away from the
    waypoints)."""
    ndim = clearance.ndim
    for axis, n in enumerate(clearance.shape):
        at = (np.arange(n) * resolution_m).reshape([n if a == axis else 1 for a in range(ndim)])
        lo_in, hi_in = (_face_inset(inset_m, side, axis, ndim) for side in (0, 1))
        gap = np.maximum(np.minimum(at - lo_in, (n - 1) * resolution_m - at - hi_in), 0.0)
        np.minimum(clearance, gap, out=clearance)
    return clearance


def _face_inset(inset_m, side: int, axis: int, ndim: int):
    """The inset of one face for `with_walls`: 0.0, a number, or an array over the other axes
    given the face's own axis back (length 1), so that it broadcasts along it."""
    if inset_m is None:
        return 0.0
    value = inset_m[side][axis]
    if np.ndim(value) == 0:
        return max(float(value), 0.0)
    return np.expand_dims(np.maximum(np.asarray(value, dtype=float), 0.0), axis) if np.ndim(value) == ndim - 1 \
        else np.maximum(np.asarray(value, dtype=float), 0.0)


def planning_layers(
    grid: OccupancyGrid,
    robot_radius_m: float,
    risk_zone_m: float = 0.0,
    risk_weight: float = DEFAULT_RISK_WEIGHT,
    walls: bool = True,
    cache=None,
    walls_inset_m=None,
) -> PlanningLayers:
    """Inflate an occupancy grid and build its risk layer from one clearance computation.
    `walls`: the grid's faces (floor, ceiling, sides) count as obstacles (`bounds_clearance`),
    `walls_inset_m` = (low, high) inside them (`with_walls`).
    `cache`: a `mapping.clearance_cache.ClearanceCache` that keeps the clearance between
    calls on the same grid and updates it where the occupancy changed (same values)."""
    clearance = _walled_clearance(grid, robot_radius_m + max(risk_zone_m, 0.0), walls, cache, walls_inset_m)
    blocked = _blocked(clearance, grid.occupied, robot_radius_m)
    cost = _risk(clearance, robot_radius_m, risk_zone_m, risk_weight)
    return PlanningLayers(OccupancyGrid(blocked, grid.origin_m, grid.resolution_m), cost)
