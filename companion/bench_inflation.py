"""`trilha bench inflation`: what a replan pays to inflate the map, whole-grid or kept.

A camera flies the world's A* path (320 x 240, 90 deg, 8 m range, 1% outliers), its
frames go into a voxel map, and every `--every-m` metres the map is inflated for a plan
(robot 0.3 m plus a 0.5 m tracking margin), as a replan in flight does: once from
scratch (`clearance_lower_bound`) and once from a `ClearanceCache` kept along the flight.
The two must agree cell for cell; the table gives their times.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from companion.bench_mapping import RESOLUTIONS, camera_path, make_frames, resolve_3d_world
from companion.cli import UserError


def register_into(bsub) -> None:
    m = bsub.add_parser("inflation", help="inflation per replan: whole-grid against the kept clearance cache")
    m.add_argument("--worlds", default="forest-3d,indoor-unstructured-3d",
                   help="comma-separated 3D worlds (files or built-in names)")
    m.add_argument("--every-m", type=float, default=1.0, metavar="M", help="metres flown between replans")
    m.add_argument("--radius", type=float, default=0.8, metavar="M", help="robot radius plus tracking margin")
    m.add_argument("--seed", type=int, default=0)
    m.set_defaults(handler=run_inflation)


def inflation_run(world, every_m: float, radius_m: float, seed: int) -> dict:
    from mapping import Intrinsics, VoxelMap
    from mapping.clearance_cache import ClearanceCache, compile_kernels
    from mapping.raster import clearance_lower_bound

    width, height = RESOLUTIONS["320x240"]
    K = Intrinsics.from_fov(width, height, 90.0)
    spacing = 0.25
    frames = make_frames(world, K, width, height, camera_path(world, spacing), 8.0, np.random.default_rng(seed))
    vmap = VoxelMap(world.bounds_min, world.bounds_max, 0.1)
    compile_kernels()
    cache = ClearanceCache()
    clearance_lower_bound(np.zeros((8, 8, 8), dtype=bool) | (np.arange(8) == 3)[:, None, None], 0.1, max_m=0.3)
    per_plan = max(int(round(every_m / spacing)), 1)
    whole, kept, mismatched = [], [], 0
    for i, f in enumerate(frames):
        vmap.insert_depth(f.noisy, K, f.pose, 8.0)
        if i % per_plan:
            continue
        grid = vmap.occupied_grid()
        t0 = time.perf_counter()
        want = clearance_lower_bound(grid.occupied, grid.resolution_m, max_m=radius_m)
        t1 = time.perf_counter()
        got = cache.clearance(grid.occupied, grid.resolution_m, radius_m, origin_m=grid.origin_m)
        t2 = time.perf_counter()
        whole.append(t1 - t0)
        kept.append(t2 - t1)
        finite = np.isfinite(want) & np.isfinite(got)
        mismatched += int((np.isinf(want) != np.isinf(got)).sum() + (np.abs(want[finite] - got[finite]) > 1e-6).sum())
    grid = vmap.occupied_grid()
    return dict(world=world.name, cells=int(np.prod(grid.shape)), occupied=int(grid.occupied.sum()),
                plans=len(whole), whole_ms=[1000 * t for t in whole], kept_ms=[1000 * t for t in kept],
                mismatched=mismatched, stats=cache.stats)


def run_inflation(args) -> int:
    names = [w.strip() for w in args.worlds.split(",") if w.strip()]
    if not names:
        raise UserError("--worlds names no world")
    if args.every_m <= 0 or args.radius <= 0:
        raise UserError("--every-m and --radius must be positive")
    worlds = [resolve_3d_world(n) for n in names]
    print(f"inflation to {args.radius} m per replan, one every {args.every_m} m along each world's A* path "
          "(320x240 depth, 8 m range, 0.1 m voxels); times in ms")
    print("| world | grid cells | occupied at the end | replans | whole-grid median | p95 | kept median | p95 | "
          "speed-up (median) | cells that differ | cache: full / incremental / unchanged |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for world in worlds:
        r = inflation_run(world, args.every_m, args.radius, args.seed)
        w, k = r["whole_ms"], r["kept_ms"]
        s = r["stats"]
        print(f"| {r['world']} | {r['cells']} | {r['occupied']} | {r['plans']} | {statistics.median(w):.0f} | "
              f"{np.percentile(w, 95):.0f} | {statistics.median(k):.0f} | {np.percentile(k, 95):.0f} | "
              f"{statistics.median(w) / max(statistics.median(k), 1e-9):.1f}x | {r['mismatched']} | "
              f"{s.full} / {s.incremental} / {s.unchanged} |", flush=True)
    return 0
