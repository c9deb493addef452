"""`trilha map`: build a voxel map from a recorded cloud, or from a simulated flight."""

from __future__ import annotations

import numpy as np

from companion.cli import UserError, parse_numbers


def register(sub) -> None:
    p = sub.add_parser("map", help="build a voxel map from a cloud file or a simulated flight")
    msub = p.add_subparsers(dest="map_command", metavar="SOURCE", required=True)
    cloud = msub.add_parser("cloud", help="insert a .pcd / .ply cloud seen from --origin")
    cloud.add_argument("file")
    cloud.add_argument("--origin", required=True, metavar="X,Y,Z", help="sensor position (world ENU, m)")
    cloud.add_argument("--bounds", default=None, metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
                       help="map box (default: the cloud's and the origin's extent, padded 1 m)")
    cloud.add_argument("--resolution", type=float, default=0.1, metavar="M")
    cloud.add_argument("--max-range", type=float, default=None, metavar="M")
    cloud.add_argument("--png", default=None, metavar="FILE")
    cloud.set_defaults(handler=run_cloud)
    fly = msub.add_parser("fly", help="map a world from depth frames rendered along its A* path")
    fly.add_argument("--world", default="indoor-unstructured-3d")
    fly.add_argument("--size", default="320x240", choices=["320x240", "640x480"])
    fly.add_argument("--spacing", type=float, default=0.5, metavar="M")
    fly.add_argument("--seed", type=int, default=0)
    fly.add_argument("--png", default=None, metavar="FILE")
    fly.set_defaults(handler=run_fly)


def _numbers(text: str, n: int, what: str) -> np.ndarray:
    return np.array(parse_numbers(text, what, (n,), f"{n} comma-separated finite numbers"))


def run_cloud(args) -> int:
    from mapping import VoxelMap, load_cloud

    origin = _numbers(args.origin, 3, "--origin")
    try:
        points = load_cloud(args.file)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    finite = points[np.all(np.isfinite(points), axis=1)]
    if args.bounds:
        b = _numbers(args.bounds, 6, "--bounds")
        lo, hi = b[:3], b[3:]
    else:
        lo = np.minimum(finite.min(axis=0), origin) - 1.0
        hi = np.maximum(finite.max(axis=0), origin) + 1.0
    try:
        vmap = VoxelMap(lo, hi, args.resolution)
        stats = vmap.insert_points(points, origin, args.max_range)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    occupied = int(vmap.occupied_grid().occupied.sum())
    print(f"{args.file}: {stats.points_in} points ({stats.non_finite} non-finite, {stats.beyond_range} beyond range, "
          f"{stats.outside_bounds} outside the map); {stats.hit_voxels_in} hit voxels, "
          f"{stats.dropped_sor_voxels} dropped as outliers; {occupied} occupied, "
          f"{int(vmap.known_grid().sum())} observed of {int(np.prod(vmap.shape))} voxels")
    if args.png:
        from mapping.plot import plot_voxel_map

        plot_voxel_map(vmap, args.png, title=f"{args.file}")
        print(f"picture: {args.png}")
    return 0


def run_fly(args) -> int:
    from mapping import Intrinsics, VoxelMap

    from companion.bench_mapping import RESOLUTIONS, camera_path, make_frames, resolve_3d_world

    world = resolve_3d_world(args.world)
    width, height = RESOLUTIONS[args.size]
    K = Intrinsics.from_fov(width, height, 90.0)
    poses = camera_path(world, args.spacing)
    frames = make_frames(world, K, width, height, poses, 8.0, np.random.default_rng(args.seed))
    vmap = VoxelMap(world.bounds_min, world.bounds_max, world.resolution_m)
    for f in frames:
        vmap.insert_depth(f.noisy, K, f.pose, 8.0)
    occupied = int(vmap.occupied_grid().occupied.sum())
    print(f"{world.name}: {len(frames)} frames ({args.size}, 1% outliers, 1% noise) -> {occupied} occupied voxels")
    if args.png:
        from mapping.plot import plot_voxel_map

        path = np.array([T[:3, 3] for T in poses])
        plot_voxel_map(vmap, args.png, world=world, path=path,
                       title=f"{world.name}: map from {len(frames)} simulated depth frames (obstacles outlined in red)")
        print(f"picture: {args.png}")
    return 0
