"""`trilha bench mapping`: accuracy, outlier removal, clearing and speed of the voxel map.

Frames are rendered exactly from a known world along a path through it (the camera looks
where it flies), then corrupted as the mapping issue specifies: 1% of the returns become
random outliers (uniform depth along their ray) and every return gets 1% depth noise.
Rendering is not timed; each `insert_depth` call is.

Ground truth: a voxel is a *surface voxel* when a clean return of some frame lies in it,
and an *outlier voxel* when only outlier returns ever landed in it. Recall is the share
of surface voxels the map marks occupied. Precision is the share of occupied voxels that
really hold solid (the voxel touches an obstacle or the ground); "strict precision" is
the share that are surface voxels, which also counts as wrong the voxels a surface only
clips (no clean return happened to land there) and those just behind it.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass

import numpy as np

from companion.cli import UserError

RESOLUTIONS = {"320x240": (320, 240), "640x480": (640, 480)}


@dataclass
class Frame:
    clean: np.ndarray
    noisy: np.ndarray
    outlier_mask: np.ndarray
    pose: np.ndarray


def camera_path(world, spacing_m: float, height_m: float | None = None):
    """Poses along the A* path from the world's start to its goal, looking ahead, pitched 10 deg down."""
    from mapping.depth import look_at
    from planners import create
    from planners.postprocess import resample

    from companion.planning import problem_from_world

    path = create("astar").plan(problem_from_world(world)).path
    pts = resample(path, spacing_m)
    poses = []
    for i in range(len(pts) - 1):
        eye = pts[i].copy()
        if height_m is not None:
            eye[2] = height_m
        ahead = pts[min(i + 4, len(pts) - 1)] - pts[i]
        ahead[2] = 0.0
        if np.linalg.norm(ahead) < 1e-6:
            continue
        ahead /= np.linalg.norm(ahead)
        target = eye + ahead * 3.0 + np.array([0, 0, -3.0 * np.tan(np.radians(10))])
        poses.append(look_at(eye, target))
    return poses


def make_frames(world, K, width, height, poses, max_range_m, rng, outlier_share=0.01, noise_share=0.01):
    from mapping.depth import render_depth

    frames = []
    for T in poses:
        clean = render_depth(world, K, T, width, height, max_range_m)
        valid = clean > 0
        noisy = clean * (1.0 + noise_share * rng.standard_normal(clean.shape))
        outliers = valid & (rng.random(clean.shape) < outlier_share)
        noisy[outliers] = rng.uniform(0.3, max_range_m, int(outliers.sum()))
        noisy = np.where(valid, noisy, 0.0)
        frames.append(Frame(clean, noisy.astype(np.float32), outliers, T))
    return frames


def _voxels_of(vmap, depth, mask, K, T):
    from mapping.depth import back_project

    pts, valid = back_project(np.where(mask, depth, 0.0), K, T)
    cells = np.floor((pts - vmap.origin_m) / vmap.resolution_m).astype(np.int64)
    inside = np.all((cells >= 0) & (cells < np.array(vmap.shape)), axis=1)
    return set(np.ravel_multi_index(tuple(cells[inside].T), vmap.shape).tolist())


def accuracy_run(world, size: str, max_range_m: float, spacing_m: float, seed: int):
    from mapping import Intrinsics, VoxelMap

    width, height = RESOLUTIONS[size]
    K = Intrinsics.from_fov(width, height, 90.0)
    rng = np.random.default_rng(seed)
    poses = camera_path(world, spacing_m)
    frames = make_frames(world, K, width, height, poses, max_range_m, rng)
    vmap = VoxelMap(world.bounds_min, world.bounds_max, 0.1)
    surface: set[int] = set()
    outlier_hits: set[int] = set()
    for f in frames:
        surface |= _voxels_of(vmap, f.clean, f.clean > 0, K, f.pose)
        outlier_hits |= _voxels_of(vmap, f.noisy, f.outlier_mask, K, f.pose)
    outlier_only = outlier_hits - surface
    solid = _solid_voxels(world, vmap)

    # one untimed insert so compiled kernels are loaded, on a throw-away map
    VoxelMap(world.bounds_min, world.bounds_max, 0.1).insert_depth(frames[0].noisy, K, frames[0].pose, max_range_m)
    times, dropped_sparse, dropped_sor, speckle = [], set(), set(), 0
    for f in frames:
        t0 = time.perf_counter()
        stats = vmap.insert_depth(f.noisy, K, f.pose, max_range_m)
        times.append(time.perf_counter() - t0)
        speckle += stats.dropped_speckle
        n_sparse = stats.dropped_sparse_voxels
        dropped_sparse |= set(stats.dropped_voxel_ids[:n_sparse].tolist())
        dropped_sor |= set(stats.dropped_voxel_ids[n_sparse:].tolist())
    occupied = set(np.flatnonzero(vmap.occupied_grid().occupied.ravel()).tolist())
    true_pos = len(occupied & surface)
    return {
        "size": size,
        "frames": len(frames),
        "median_ms": 1000 * statistics.median(times),
        "p90_ms": 1000 * float(np.percentile(times, 90)),
        "precision": len(occupied & solid) / max(len(occupied), 1),
        "strict_precision": true_pos / max(len(occupied), 1),
        "speckle_px_per_frame": speckle / len(frames),
        "outlier_px_per_frame": sum(int(f.outlier_mask.sum()) for f in frames) / len(frames),
        "recall": true_pos / max(len(surface), 1),
        "surface_voxels": len(surface),
        "occupied_voxels": len(occupied),
        "outlier_voxels": len(outlier_only),
        "outlier_removed": 1 - len(occupied & outlier_only) / max(len(outlier_only), 1),
        "sparse_rule_outlier_share": len(dropped_sparse & outlier_only) / max(len(outlier_only), 1),
        "sparse_rule_surface_dropped": len((dropped_sparse & surface) - occupied),
        "sor_outlier_share": len((dropped_sor & outlier_only) - dropped_sparse) / max(len(outlier_only), 1),
        "sor_surface_dropped": len((dropped_sor & surface) - occupied),
    }


def _solid_voxels(world, vmap) -> set[int]:
    """Voxels whose box touches a solid of the world or the ground (z = 0)."""
    idx = np.argwhere(np.ones(vmap.shape, dtype=bool))
    centres = vmap.origin_m + (idx + 0.5) * vmap.resolution_m
    half_diagonal = vmap.resolution_m * np.sqrt(3) / 2
    touch = (world.clearance(centres) <= half_diagonal) | (centres[:, 2] - vmap.resolution_m / 2 <= 0.0)
    return set(np.ravel_multi_index(tuple(idx[touch].T), vmap.shape).tolist())


def moving_box_run(max_range_m: float, seed: int, size: str = "320x240"):
    """Frames of a box before a wall; the box moves 2 m aside; frames until its old voxels clear."""
    from mapping import Intrinsics, VoxelMap, look_at, parse_world

    def world_with_box(y0):
        return parse_world({
            "format": "trilha-world/1", "name": "moving-box", "dims": 3,
            "bounds": {"min": [0, 0, 0], "max": [10, 10, 4]}, "resolution": 0.1, "robot_radius": 0.3,
            "start": [1, 5, 1.5], "goal": [9, 5, 1.5],
            "obstacles": [{"type": "box", "min": [8, 0, 0], "max": [8.3, 10, 4]},
                          {"type": "box", "min": [4.5, y0, 0.5], "max": [5.3, y0 + 0.8, 2.0]}],
        }, "moving-box")

    width, height = RESOLUTIONS[size]
    K = Intrinsics.from_fov(width, height, 90.0)
    T = look_at([1.0, 5.0, 1.5], [8.0, 5.0, 1.2])
    rng = np.random.default_rng(seed)
    before, after = world_with_box(4.6), world_with_box(7.6)
    vmap = VoxelMap(before.bounds_min, before.bounds_max, 0.1)
    for f in make_frames(before, K, width, height, [T] * 5, max_range_m, rng):
        vmap.insert_depth(f.noisy, K, T, max_range_m)
    grid = vmap.occupied_grid()
    centres = grid.origin_m + (np.argwhere(grid.occupied) + 0.5) * grid.resolution_m
    old_box = centres[(before.clearance(centres) <= 0.15) & (after.clearance(centres) > 0.3)
                      & (centres[:, 0] < 7.5)]
    frames_to_clear = None
    for n, f in enumerate(make_frames(after, K, width, height, [T] * 6, max_range_m, rng), start=1):
        vmap.insert_depth(f.noisy, K, T, max_range_m)
        if frames_to_clear is None and not (vmap.state(old_box) == 1).any():
            frames_to_clear = n
    return {"old_box_voxels": len(old_box), "frames_to_clear": frames_to_clear}


def register_into(bsub) -> None:
    m = bsub.add_parser("mapping", help="voxel map accuracy, outlier removal, clearing and speed")
    m.add_argument("--world", default="indoor-unstructured-3d", help="3D world (file or built-in name)")
    m.add_argument("--sizes", default="320x240,640x480", help=f"comma-separated, from {', '.join(RESOLUTIONS)}")
    m.add_argument("--max-range", type=float, default=8.0, metavar="M")
    m.add_argument("--spacing", type=float, default=0.25, metavar="M", help="distance between frames along the path")
    m.add_argument("--seed", type=int, default=0)
    m.set_defaults(handler=run_mapping)


def resolve_3d_world(spec: str):
    """A world for depth cameras, or a UserError saying why not."""
    from mapping import WorldError, resolve_world

    try:
        world = resolve_world(spec)
    except WorldError as exc:
        raise UserError(str(exc)) from None
    if world.dims != 3:
        raise UserError(f"{world.name} is a 2D world; depth frames need a 3D one")
    return world


def run_mapping(args) -> int:
    world = resolve_3d_world(args.world)
    sizes = [s.strip() for s in args.sizes.split(",") if s.strip()]
    for s in sizes:
        if s not in RESOLUTIONS:
            raise UserError(f"unknown size {s!r}; choose from {', '.join(RESOLUTIONS)}")
    print(f"world {world.name}, voxels 0.1 m, max range {args.max_range} m, 1% outliers, 1% depth noise")
    print("| size | frames | median ms | p90 ms | precision | strict precision | recall | outlier voxels removed | "
          "speckle px dropped / outlier px injected per frame | by min-points | by SOR | "
          "surface voxels lost to min-points / SOR |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for size in sizes:
        r = accuracy_run(world, size, args.max_range, args.spacing, args.seed)
        print(f"| {size} | {r['frames']} | {r['median_ms']:.1f} | {r['p90_ms']:.1f} | {r['precision']:.3f} | "
              f"{r['strict_precision']:.3f} | {r['recall']:.3f} | {r['outlier_removed']:.3f} ({r['outlier_voxels']}) | "
              f"{r['speckle_px_per_frame']:.0f} / {r['outlier_px_per_frame']:.0f} | "
              f"{r['sparse_rule_outlier_share']:.3f} | {r['sor_outlier_share']:.3f} | "
              f"{r['sparse_rule_surface_dropped']} / {r['sor_surface_dropped']} of {r['surface_voxels']} |")
        sys.stdout.flush()
    box = moving_box_run(args.max_range, args.seed)
    print(f"\nmoving box: {box['old_box_voxels']} voxels where it was; cleared after "
          f"{box['frames_to_clear']} frames looking there")
    return 0
