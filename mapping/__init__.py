"""Geometry and maps: world files, rasterisation, inflation, risk layers, depth cameras and
the occupancy voxel map.

Imports nothing else of Trilha's (see tests/test_layering.py).
"""

from mapping.raster import (
    OccupancyGrid,
    PlanningLayers,
    clearance_lower_bound,
    inflate,
    planning_layers,
    rasterise,
    risk_cost,
)
from mapping.depth import Intrinsics, look_at, render_depth
from mapping.resolve import resolve_world
from mapping.voxel_map import (FREE, OCCUPIED, UNKNOWN, InsertStats, VoxelMap, VoxelMapParams, load_cloud,
                               statistical_inliers)
from mapping.world import World, WorldError, load_world, parse_world

__all__ = [
    "FREE",
    "OCCUPIED",
    "UNKNOWN",
    "InsertStats",
    "Intrinsics",
    "VoxelMap",
    "VoxelMapParams",
    "load_cloud",
    "look_at",
    "render_depth",
    "statistical_inliers",
    "OccupancyGrid",
    "PlanningLayers",
    "World",
    "WorldError",
    "clearance_lower_bound",
    "inflate",
    "load_world",
    "parse_world",
    "planning_layers",
    "rasterise",
    "resolve_world",
    "risk_cost",
]
