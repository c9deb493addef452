"""An occupancy voxel map built from depth frames and point clouds.

Each voxel holds a log-odds occupancy (OctoMap's update rule): a voxel with a return in
it is raised, every voxel a ray crosses on its way is lowered, both clamped; a voxel
never touched stays *unknown*. Per frame (or cloud):

1. depth frames: edge-preserving smoothing over 3x3 pixels (returns within 5% of each
   other), which cuts depth noise about threefold, and removal of speckle (returns with
   fewer than two such neighbours, which is what random outlier pixels are), over the
   whole frame, returns beyond range included (a lone one would clear a ray through a
   wall); then back-projection (Open3D's legacy `PointCloud.create_from_depth_image`,
   several times faster here than numpy);
2. points binned into map voxels (compiled loop); voxels with fewer than
   `min_points_per_voxel` returns can be dropped (off by default: with the speckle filter
   it only cost far, sparse surfaces, measured by `trilha bench mapping`);
3. statistical outlier removal (Open3D) on the centroids of the hit voxels, which drops
   isolated clumps of returns, the main filter for clouds (no image to despeckle). Run on
   the full cloud it costs tens of ms a frame, and after a coarse downsample it keeps
   most outlier voxels (each outlier is its own voxel there); on voxel centroids, after
   the speckle filter, it is cheap;
4. rays from the sensor to each kept voxel, and to max range for returns beyond it, lower
   the voxels they cross (free-space clearing), so a moving obstacle leaves no trail.

`InsertStats` reports what each stage removed. Bad input raises `ValueError` before the
map is touched; normal oddities (no-return pixels, points out of range or outside the
bounds) are skipped and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import open3d as o3d

from mapping import voxel_kernels
from mapping.depth import Intrinsics, check_pose
from mapping.raster import OccupancyGrid, cell_window, grid_shape

UNKNOWN, FREE, OCCUPIED = -1, 0, 1

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class VoxelMapParams:
    """Update and filter settings. Defaults: OctoMap's hit/miss/min, a lower upper clamp.

    OctoMap clamps at p = 0.97 (log-odds 3.5), which takes nine misses to clear; clamping
    at 0.75 lets three frames that see through a voxel a moving obstacle left clear it,
    while a surface voxel seen in most frames stays occupied.
    """

    prob_hit: float = 0.7
    prob_miss: float = 0.4
    prob_min: float = 0.12
    prob_max: float = 0.75
    min_points_per_voxel: int = 1
    sor_neighbors: int = 6
    sor_std_ratio: float = 3.0
    # depth frames only: edge-preserving smoothing and speckle removal (0 turns it off)
    denoise_radius_px: int = 1
    denoise_rel_tol: float = 0.05
    denoise_min_support: int = 2

    def __post_init__(self):
        for name in ("prob_hit", "prob_miss", "prob_min", "prob_max"):
            p = getattr(self, name)
            if not 0.0 < p < 1.0:
                raise ValueError(f"{name} must be a probability strictly between 0 and 1, got {p}")
        if not (self.prob_min < 0.5 < self.prob_max and self.prob_miss < 0.5 < self.prob_hit):
            raise ValueError("need prob_min < 0.5 < prob_max and prob_miss < 0.5 < prob_hit")
        if self.min_points_per_voxel < 1 or self.sor_neighbors < 0 or self.sor_std_ratio <= 0:
            raise ValueError("min_points_per_voxel >= 1, sor_neighbors >= 0 and sor_std_ratio > 0 are required")
        if self.denoise_radius_px < 0 or self.denoise_rel_tol <= 0 or self.denoise_min_support < 0:
            raise ValueError("denoise_radius_px >= 0, denoise_rel_tol > 0 and denoise_min_support >= 0 are required")


@dataclass
class InsertStats:
    """What one insert saw and what each stage kept or dropped."""

    points_in: int = 0
    no_return: int = 0
    dropped_speckle: int = 0
    non_finite: int = 0
    beyond_range: int = 0
    outside_bounds: int = 0
    hit_voxels_in: int = 0
    dropped_sparse_voxels: int = 0
    dropped_sparse_points: int = 0
    dropped_sor_voxels: int = 0
    hit_voxels_kept: int = 0
    rays: int = 0
    voxels_cleared: int = 0
    dropped_voxel_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)


def statistical_inliers(points: np.ndarray, neighbors: int, std_ratio: float) -> np.ndarray:
    """Indices (int64) of the points Open3D's statistical outlier removal keeps: those whose
    mean distance to their `neighbors` nearest is within `std_ratio` standard deviations
    of the cloud's mean."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=float)))
    _, keep = cloud.remove_statistical_outlier(neighbors, std_ratio)
    return np.asarray(keep, dtype=np.int64)


OutlierFilter = Callable[[np.ndarray, int, float], np.ndarray]  # (points, neighbors, std_ratio) -> kept indices


@dataclass(frozen=True)
class MapSnapshot:
    """A VoxelMap's planning layers at one moment, answering as the map does."""

    _occupied: np.ndarray
    _known: np.ndarray
    _last_hit: np.ndarray
    origin_m: np.ndarray
    resolution_m: float

    def occupied_grid(self) -> OccupancyGrid:
        return OccupancyGrid(self._occupied, self.origin_m.copy(), self.resolution_m)

    def known_grid(self) -> np.ndarray:
        return self._known

    def last_hit_frames(self) -> np.ndarray:
        return self._last_hit


class VoxelMap:
    """Log-odds occupancy over a box in the world's ENU frame, voxels of `resolution_m`.

    `outlier_filter` runs step 3 (default: `statistical_inliers`, in this thread). Open3D
    holds the GIL while it filters, so a caller with a real-time thread beside the map
    (the companion's setpoint stream) can pass one that runs it elsewhere.
    """

    def __init__(self, bounds_min, bounds_max, resolution_m: float, params: VoxelMapParams | None = None,
                 outlier_filter: OutlierFilter | None = None):
        lo = np.asarray(bounds_min, dtype=float).reshape(-1)
        hi = np.asarray(bounds_max, dtype=float).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"bounds must be two finite 3D points, got {lo.tolist()} and {hi.tolist()}")
        if np.any(hi <= lo):
            raise ValueError(f"bounds_min {lo.tolist()} must be below bounds_max {hi.tolist()} on every axis")
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"resolution_m must be positive, got {resolution_m}")
        self.params = params or VoxelMapParams()
        self.outlier_filter: OutlierFilter = outlier_filter or statistical_inliers
        self.origin_m = lo
        self.resolution_m = float(resolution_m)
        self.shape = grid_shape(lo, hi, self.resolution_m)
        cells = int(np.prod(self.shape))
        if cells > 400_000_000:
            raise ValueError(f"{self.shape} voxels is too many; use a coarser resolution or smaller bounds")
        self.bounds_max_m = lo + np.array(self.shape) * self.resolution_m
        self._shape_arr = np.array(self.shape, dtype=np.int64)
        self._logodds = np.zeros(cells, dtype=np.float32)
        # Per-voxel frame stamps: `_stamp` records the last hit/miss update (non-zero means
        # observed), `_scratch` marks voxels while binning a frame; `_slot` goes with it.
        self._stamp = np.zeros(cells, dtype=np.int32)
        self._last_hit = np.zeros(cells, dtype=np.int32)  # frame of the last return (0: none)
        self._first_hit = np.zeros(cells, dtype=np.int32)  # frame of the first return (0: none)
        self.has_prior = False  # `add_prior` marked voxels: the map started from a known one
        self._scratch = np.zeros(cells, dtype=np.int32)
        self._slot = np.zeros(cells, dtype=np.int32)
        self._frame = 0
        p = self.params
        self._l_hit, self._l_miss = _logit(p.prob_hit), _logit(p.prob_miss)
        self._l_min, self._l_max = _logit(p.prob_min), _logit(p.prob_max)
        self._rays_cache: dict = {}

    # --- queries ---------------------------------------------------------------------

    def state(self, points_world) -> np.ndarray:
        """int8 per point: -1 unknown (or outside the map), 0 free, 1 occupied."""
        pts = np.atleast_2d(np.asarray(points_world, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got shape {pts.shape}")
        out = np.full(len(pts), UNKNOWN, dtype=np.int8)
        idx = np.floor((pts - self.origin_m) / self.resolution_m)
        inside = np.all(np.isfinite(idx), axis=1)
        inside[inside] = np.all((idx[inside] >= 0) & (idx[inside] < self._shape_arr), axis=1)
        flat = np.ravel_multi_index(tuple(idx[inside].astype(np.int64).T), self.shape)
        seen = self._stamp[flat] != 0
        occupied = self._logodds[flat] > 0
        out[inside] = np.where(seen, np.where(occupied, OCCUPIED, FREE), UNKNOWN)
        return out

    @property
    def frames_integrated(self) -> int:
        """How many depth frames (or point clouds) have been integrated so far."""
        return self._frame

    def last_hit_frames(self) -> np.ndarray:
        """Per voxel (grid-shaped, read-only): the frame of its last return, 0 if none
        (never seen occupied, or known only from a prior map)."""
        view = self._last_hit.reshape(self.shape)
        view.flags.writeable = False
        return view

    def occupied_grid(self) -> OccupancyGrid:
        """Occupied voxels as a boolean grid for planning (unknown counts as free there)."""
        occupied = (self._logodds > 0).reshape(self.shape)
        return OccupancyGrid(occupied, self.origin_m.copy(), self.resolution_m)

    def occupied_centres_near(self, centre_m, half_extent_m: float, first_hit_before: int | None = None) -> np.ndarray:
        """Centres (N, 3) of the occupied voxels in the box `centre_m` +- `half_extent_m`:
        a cheap local query (it reads only that window), for checks at the setpoint rate.
        `first_hit_before`: only voxels whose first return came in an earlier frame than
        that (structure the map has held for a while, not what the last frames just added)."""
        c = np.asarray(centre_m, dtype=float).reshape(3)
        if not np.all(np.isfinite(c)):
            return np.zeros((0, 3))
        lo, hi = cell_window(self.origin_m, self.resolution_m, self._shape_arr, c - half_extent_m, c + half_extent_m)
        if np.any(hi <= lo):
            return np.zeros((0, 3))
        window = self._logodds.reshape(self.shape)[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] > 0
        if first_hit_before is not None:
            first = self._first_hit.reshape(self.shape)[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
            window &= (first >= 1) & (first < first_hit_before)
        cells = np.argwhere(window)
        return self.origin_m + (cells + lo + 0.5) * self.resolution_m

    def known_grid(self) -> np.ndarray:
        """True where the voxel has been observed (free or occupied)."""
        return (self._stamp != 0).reshape(self.shape)

    def snapshot(self) -> "MapSnapshot":
        """A copy of what planning reads (occupied, known, last returns), to plan on while
        the map goes on integrating frames."""
        layers = [self.occupied_grid().occupied, self.known_grid(), self.last_hit_frames().copy()]
        for layer in layers:
            layer.flags.writeable = False  # shared by every reader of the snapshot
        return MapSnapshot(*layers, self.origin_m.copy(), self.resolution_m)

    def occupancy_probability(self) -> np.ndarray:
        return (1.0 / (1.0 + np.exp(-self._logodds))).reshape(self.shape)

    # --- updates ---------------------------------------------------------------------

    def add_prior(self, points_world) -> int:
        """Mark the voxels holding `points_world` (N, 3) occupied, as a known map would.

        They get the hit log-odds of a few observations, not the clamp: what the sensors see
        later can still clear a prior that is wrong. Points outside the map or not finite
        are ignored. Returns how many voxels were marked.
        """
        pts = np.atleast_2d(np.asarray(points_world, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"prior points must be (N, 3), got shape {pts.shape}")
        idx = np.floor((pts[np.all(np.isfinite(pts), axis=1)] - self.origin_m) / self.resolution_m).astype(np.int64)
        idx = idx[np.all((idx >= 0) & (idx < self._shape_arr), axis=1)]
        flat = np.unique(np.ravel_multi_index(tuple(idx.T), self.shape)) if len(idx) else np.zeros(0, np.int64)
        self._logodds[flat] = np.maximum(self._logodds[flat], min(3 * self._l_hit, self._l_max))
        self._stamp[flat] = np.maximum(self._stamp[flat], 1)
        self._first_hit[flat] = np.where(self._first_hit[flat] == 0, 1, self._first_hit[flat])
        self.has_prior = self.has_prior or bool(len(flat))
        return int(len(flat))

    def insert_depth(self, depth_m, intrinsics, T_world_camera, max_range_m: float = 8.0) -> InsertStats:
        """Integrate one depth frame (z-depth in metres; 0 or NaN = no return)."""
        depth = np.asarray(depth_m)
        if depth.ndim != 2 or depth.shape[0] < 1 or depth.shape[1] < 1:
            raise ValueError(f"depth_m must be an (H, W) array, got shape {depth.shape}")
        if not np.issubdtype(depth.dtype, np.floating):
            raise ValueError(f"depth_m must hold floats in metres, got dtype {depth.dtype}")
        K = Intrinsics.parse(intrinsics)
        T = check_pose(T_world_camera)
        max_range = self._check_range(max_range_m)
        h, w = depth.shape
        ray_lengths = self._ray_lengths(K, w, h)
        returns, _, no_return, infinite = voxel_kernels.split_depth(
            np.ascontiguousarray(depth, dtype=np.float32), ray_lengths, np.inf)
        if infinite:
            raise ValueError(f"depth_m holds {infinite} +inf pixels; use 0 or NaN for no return")
        stats = InsertStats(points_in=int(depth.size), no_return=int(no_return))
        p = self.params
        # Speckle goes before the returns beyond range are split off: a lone false return
        # beyond range would otherwise clear a ray to the range limit through whatever is
        # really there. Trilha's SITL camera (0.5% outliers at random depths) cleared the
        # inside of closed rooms so, through their walls, in 3 of 10 generated sealed worlds,
        # which then could not be proved sealed (`trilha bench stress`, issue 18).
        if p.denoise_radius_px > 0:
            returns, speckle = voxel_kernels.denoise_depth(returns, p.denoise_radius_px, p.denoise_rel_tol,
                                                           p.denoise_min_support)
            stats.dropped_speckle = int(speckle)
        near, far, _, _ = voxel_kernels.split_depth(returns, ray_lengths, max_range)
        stats.beyond_range = len(far)
        intr = o3d.camera.PinholeCameraIntrinsic(w, h, K.fx, K.fy, K.cx, K.cy)
        cloud = o3d.geometry.PointCloud.create_from_depth_image(
            o3d.geometry.Image(near), intr, np.linalg.inv(T), depth_scale=1.0, depth_trunc=np.inf,
            stride=1, project_valid_depth_only=True)
        points = np.asarray(cloud.points)
        origin = T[:3, 3]
        # Returns beyond range clear free space up to the range limit.
        clear_pts = np.zeros((0, 3))
        if stats.beyond_range:
            rays_cam = self._rays(K, w, h).reshape(-1, 3)[far]
            dirs = rays_cam @ T[:3, :3].T
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            clear_pts = origin + dirs * max_range
        self._integrate(points, origin, clear_pts, stats, max_range=None)
        return stats

    def insert_points(self, points_world, origin_world, max_range_m: float | None = None) -> InsertStats:
        """Integrate a cloud (N, 3) seen from `origin_world`; non-finite points are skipped."""
        pts = np.asarray(points_world, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points_world must be (N, 3), got shape {pts.shape}")
        origin = np.asarray(origin_world, dtype=float).reshape(-1)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin_world must be a finite 3D point, got {origin.tolist()}")
        max_range = None if max_range_m is None else self._check_range(max_range_m)
        finite = np.all(np.isfinite(pts), axis=1)
        stats = InsertStats(points_in=len(pts), non_finite=int((~finite).sum()))
        pts = pts[finite]
        clear_pts = np.zeros((0, 3))
        if max_range is not None and len(pts):
            rng = np.linalg.norm(pts - origin, axis=1)
            far = rng > max_range
            stats.beyond_range = int(far.sum())
            if far.any():
                clear_pts = origin + (pts[far] - origin) * (max_range / rng[far])[:, None]
                pts = pts[~far]
        self._integrate(pts, origin, clear_pts, stats, max_range)
        return stats

    def clear(self) -> None:
        """Forget everything (all voxels unknown)."""
        self._logodds[:] = 0
        self._stamp[:] = 0
        self._last_hit[:] = 0
        self._first_hit[:] = 0
        self.has_prior = False

    # --- internals -------------------------------------------------------------------

    @staticmethod
    def _check_range(max_range_m) -> float:
        r = float(max_range_m)
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"max_range_m must be positive, got {max_range_m}")
        return r

    def _rays(self, K: Intrinsics, w: int, h: int) -> np.ndarray:
        key = ("rays", K, w, h)
        if key not in self._rays_cache:
            self._rays_cache[key] = K.rays(w, h)
        return self._rays_cache[key]

    def _ray_lengths(self, K: Intrinsics, w: int, h: int) -> np.ndarray:
        key = ("len", K, w, h)
        if key not in self._rays_cache:
            self._rays_cache[key] = np.linalg.norm(self._rays(K, w, h), axis=2).astype(np.float32)
        return self._rays_cache[key]

    def _to_cells(self, pts: np.ndarray) -> np.ndarray:
        return (pts - self.origin_m) / self.resolution_m

    def _integrate(self, points: np.ndarray, origin: np.ndarray, clear_pts: np.ndarray,
                   stats: InsertStats, max_range: float | None) -> None:
        p = self.params
        self._frame += 1
        if self._frame >= 2**30 - 1:  # int32 stamps: renumber, keeping "observed"
            self._stamp[self._stamp != 0] = 1
            self._last_hit[self._last_hit != 0] = 1
            self._first_hit[self._first_hit != 0] = 1
            self._frame = 1
        hit_mark, miss_mark = 2 * self._frame, 2 * self._frame + 1
        bin_mark, clear_mark = hit_mark, miss_mark  # on the scratch stamps
        sensor = self._to_cells(origin)
        voxels, counts, centroids, outside = voxel_kernels.bin_points(
            np.ascontiguousarray(points), self.origin_m, self.resolution_m, self._shape_arr,
            self._scratch, bin_mark, self._slot)
        stats.outside_bounds = len(outside)
        # Returns beyond range: free all the way to the range limit (end voxel included).
        clear_ends = voxel_kernels.clear_ends(
            np.ascontiguousarray(clear_pts, dtype=float), self.origin_m, self.resolution_m, sensor,
            self._shape_arr, self._scratch, clear_mark)
        # Returns outside the map: free up to its edge, but not the edge voxel itself, which
        # may hold the same surface (a floor at the map's bottom face, say).
        edge_ends = voxel_kernels.clear_ends(
            np.ascontiguousarray(points[outside]), self.origin_m, self.resolution_m, sensor,
            self._shape_arr, self._scratch, clear_mark)
        stats.hit_voxels_in = len(voxels)
        dense = counts >= p.min_points_per_voxel
        stats.dropped_sparse_voxels = int((~dense).sum())
        stats.dropped_sparse_points = int(counts[~dense].sum())
        dropped = [voxels[~dense]]
        voxels, centroids = voxels[dense], centroids[dense]
        if p.sor_neighbors and len(voxels) > p.sor_neighbors:
            keep = self.outlier_filter(centroids, p.sor_neighbors, p.sor_std_ratio)
            mask = np.zeros(len(voxels), dtype=bool)
            mask[keep] = True
            stats.dropped_sor_voxels = int((~mask).sum())
            dropped.append(voxels[~mask])
            voxels, centroids = voxels[mask], centroids[mask]
        stats.hit_voxels_kept = len(voxels)
        stats.dropped_voxel_ids = np.concatenate(dropped)
        stats.rays = len(centroids) + len(clear_ends) + len(edge_ends)
        stats.voxels_cleared = int(voxel_kernels.integrate(
            self._logodds, self._stamp, hit_mark, miss_mark, self._shape_arr,
            sensor, voxels, np.ascontiguousarray(centroids), clear_ends, edge_ends,
            self._l_hit, self._l_miss, self._l_min, self._l_max))
        self._last_hit[voxels] = self._frame
        fresh = voxels[self._first_hit[voxels] == 0]
        self._first_hit[fresh] = self._frame


def load_cloud(path: str | Path) -> np.ndarray:
    """Points (N, 3) of a `.pcd` or `.ply` file, through Open3D; ValueError if unreadable."""
    p = Path(path)
    if p.suffix.lower() not in (".pcd", ".ply"):
        raise ValueError(f"{p}: point clouds must be .pcd or .ply files")
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    cloud = o3d.io.read_point_cloud(str(p))
    points = np.asarray(cloud.points, dtype=float)
    if len(points) == 0:
        raise ValueError(f"{p}: no points could be read (empty or not a valid {p.suffix} file)")
    return points


def warm_up() -> None:
    """Compile (or load from numba's cache) the map's kernels with a tiny frame."""
    vmap = VoxelMap([0, 0, 0], [2, 2, 2], 0.5)
    depth = np.full((4, 4), 1.0, dtype=np.float32)
    depth[0, 0] = 9.0  # one return beyond range
    T = np.eye(4)
    T[:3, 3] = [1.0, 1.0, 0.2]
    vmap.insert_depth(depth, (2.0, 2.0, 1.5, 1.5), T, max_range_m=3.0)
    vmap.insert_points(np.array([[1.0, 1.0, 1.5], [5.0, 1.0, 1.0]]), [1.0, 1.0, 0.2], max_range_m=3.0)
    from mapping.raster import planning_layers
    from mapping.render_kernels import warm_up as warm_up_rendering

    planning_layers(vmap.occupied_grid(), 0.3, 0.5)
    warm_up_rendering()
    from mapping.stamp_kernels import grow_across

    grow_across(np.zeros((3, 3, 1), dtype=bool), [[1, 1, 0]], [1])
