"""Geometry and maps: world files, rasterisation, inflation and risk layers.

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
from mapping.world import World, WorldError, load_world, parse_world
from mapping.resolve import resolve_world

__all__ = [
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
