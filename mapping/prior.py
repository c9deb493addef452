"""Prior maps: what the companion may be told before it flies (the dissertation's known-map runs).

A prior is a `trilha-world/1` file, whose solids are rasterised conservatively at the
map's resolution, or a point cloud (`.pcd` / `.ply`) of obstacle surfaces. Either way it
becomes points that `VoxelMap.add_prior` marks occupied; the sensors still correct it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapping.raster import rasterise
from mapping.voxel_map import load_cloud
from mapping.world import WorldError, load_world


def prior_points(path: str | Path, resolution_m: float) -> np.ndarray:
    """(N, 3) obstacle points of a prior map file; ValueError naming the file if unusable."""
    p = Path(path)
    if p.suffix.lower() in (".pcd", ".ply"):
        return load_cloud(p)
    if p.suffix.lower() != ".json":
        raise ValueError(f"{p}: a prior map is a trilha-world/1 .json or a .pcd/.ply point cloud")
    try:
        world = load_world(p)
    except WorldError as exc:
        raise ValueError(str(exc)) from None
    if world.dims != 3:
        raise ValueError(f"{p}: a prior map must be a 3D world")
    grid = rasterise(world, resolution_m)
    cells = np.argwhere(grid.occupied)
    return grid.origin_m + (cells + 0.5) * grid.resolution_m
