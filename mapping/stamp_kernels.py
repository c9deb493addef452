"""Compiled stamping of many upright discs into an occupancy grid.

A tracked moving obstacle is a tall disc (a detection has a centre and a radius, no
height): the companion clears the voxels it left along its trail and marks its predicted
sweep, every map update and every plan. In Python that was ~50 us a disc with the GIL
held (hundreds of discs by the end of a flight in indoor-dynamic-3d, measured); numpy has
no "set every cell within r of any of these centres" for a window per centre, so it is a
loop here, compiled and without the GIL.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def stamp_discs(occupied, origin, res, centres, radii, half_height_m, value):
    """Set (`value` True) or clear every cell of `occupied` (nx, ny, nz) whose centre lies
    within `radii[k]` + half a cell diagonal of `centres[k]` across, and whose box comes
    within `half_height_m` of it vertically. Coordinates are metres, `origin` the corner
    of cell 0; a 2D grid is passed as (nx, ny, 1) with `half_height_m` = inf."""
    nx, ny, nz = occupied.shape
    grow = res * math.sqrt(2.0) / 2.0  # a cell's centre within r + this: the disc overlaps the cell
    for k in range(centres.shape[0]):
        cx, cy, cz = centres[k, 0], centres[k, 1], centres[k, 2]
        r = radii[k] + grow
        x0 = max(int(math.floor((cx - r - origin[0]) / res)), 0)
        x1 = min(int(math.ceil((cx + r - origin[0]) / res)) + 1, nx)
        y0 = max(int(math.floor((cy - r - origin[1]) / res)), 0)
        y1 = min(int(math.ceil((cy + r - origin[1]) / res)) + 1, ny)
        if math.isinf(half_height_m):
            z0, z1 = 0, nz
        else:
            z0 = max(int(math.floor((cz - half_height_m - origin[2]) / res)), 0)
            z1 = min(int(math.ceil((cz + half_height_m - origin[2]) / res)) + 1, nz)
        reach2 = r * r
        for i in range(x0, x1):
            dx = origin[0] + (i + 0.5) * res - cx
            for j in range(y0, y1):
                dy = origin[1] + (j + 0.5) * res - cy
                if dx * dx + dy * dy <= reach2:
                    for z in range(z0, z1):
                        occupied[i, j, z] = value
