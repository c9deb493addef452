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
def _window(c, r, origin, res, n):
    return max(int(math.floor((c - r - origin) / res)), 0), min(int(math.ceil((c + r - origin) / res)) + 1, n)


@njit(cache=True, nogil=True)
def _apply_discs(occupied, origin, res, centres, radii, half_height_m, value, last_hit, until_frames, use_last_hit):
    nx, ny, nz = occupied.shape
    grow = res * math.sqrt(2.0) / 2.0  # a cell's centre within r + this: the disc overlaps the cell
    for k in range(centres.shape[0]):
        cx, cy, cz = centres[k, 0], centres[k, 1], centres[k, 2]
        r = radii[k] + grow
        x0, x1 = _window(cx, r, origin[0], res, nx)
        y0, y1 = _window(cy, r, origin[1], res, ny)
        if math.isinf(half_height_m):
            z0, z1 = 0, nz
        else:
            z0, z1 = _window(cz, half_height_m, origin[2], res, nz)
        for i in range(x0, x1):
            dx = origin[0] + (i + 0.5) * res - cx
            for j in range(y0, y1):
                dy = origin[1] + (j + 0.5) * res - cy
                if dx * dx + dy * dy > r * r:
                    continue
                for z in range(z0, z1):
                    if use_last_hit and not (0 < last_hit[i, j, z] <= until_frames[k]):
                        continue
                    occupied[i, j, z] = value


_NO_LAST_HIT = np.zeros((1, 1, 1), dtype=np.int32)
_NO_LAST_HIT.flags.writeable = False  # as `VoxelMap.last_hit_frames`: one compiled variant serves both
_NO_FRAMES = np.zeros(1, dtype=np.int64)


def stamp_discs(occupied, origin, res, centres, radii, half_height_m, value) -> None:
    """Set (`value` True) or clear every cell of `occupied` (nx, ny, nz) that the disc
    k (centre `centres[k]`, radius `radii[k]`, reaching `half_height_m` up and down)
    overlaps. Coordinates are metres, `origin` the corner of cell 0; a 2D grid is passed
    as (nx, ny, 1) with `half_height_m` = inf."""
    _apply_discs(occupied, origin, float(res), centres, radii, float(half_height_m), bool(value),
                 _NO_LAST_HIT, _NO_FRAMES, False)


def clear_discs_not_hit_since(occupied, last_hit, origin, res, centres, radii, until_frames, half_height_m) -> None:
    """Like `stamp_discs(..., value=False)`, but a cell of disc k is cleared only if its
    last return came at a map frame in 1..`until_frames[k]` (`last_hit` as
    `VoxelMap.last_hit_frames`). A wall that returned again after the mover was there
    keeps its voxels; so does one known only from a prior map (frame 0)."""
    _apply_discs(occupied, origin, float(res), centres, radii, float(half_height_m), False,
                 last_hit, np.asarray(until_frames, dtype=np.int64), True)


@njit(cache=True, nogil=True)
def _grow_across(occupied, cells, reach_cells):
    nx, ny, _ = occupied.shape
    for k in range(cells.shape[0]):
        r = reach_cells[k]
        i0, j0, z = cells[k, 0], cells[k, 1], cells[k, 2]
        for di in range(-r, r + 1):
            i = i0 + di
            if i < 0 or i >= nx:
                continue
            for dj in range(-r, r + 1):
                j = j0 + dj
                if j < 0 or j >= ny or di * di + dj * dj > r * r:
                    continue
                occupied[i, j, z] = True


def grow_across(occupied, cells, reach_cells) -> None:
    """Mark occupied every cell of `occupied` (nx, ny, nz) in the same layer as cell
    `cells[k]` whose centre is within `reach_cells[k]` cells of its centre: the cell
    grown across (x, y) only. Why a loop: each cell has its own reach (how long ago it was
    seen, `companion.drift.EstimateDrift.across_uncertainty_m`), which no one dilation does."""
    cells = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 3)
    reach = np.ascontiguousarray(reach_cells, dtype=np.int64).reshape(-1)
    if len(cells) != len(reach):
        raise ValueError(f"{len(cells)} cells but {len(reach)} reaches")
    _grow_across(occupied, cells, reach)
