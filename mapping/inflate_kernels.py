"""Compiled inflation: clearance lower bounds by stamping a ball around obstacle surfaces.

Equivalent to `raster.clearance_lower_bound` (one-cell dilation, then the exact Euclidean
distance) up to a cut-off radius, but it only visits the surface cells of the occupied set
and the ball around each: for maps, whose occupied voxels are thin surfaces, that is
several times faster than a distance transform over the whole grid, which mattered for
replanning in flight.

The kernels release the GIL (`nogil`): the companion runs them in worker threads beside
its setpoint stream, which must not wait for them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def ball_offsets(radius_cells: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets whose box-to-box gap is within `radius_cells`, and that gap (in cells)."""
    reach = int(math.floor(radius_cells)) + 1
    rng = np.arange(-reach, reach + 1)
    k = np.stack(np.meshgrid(rng, rng, rng, indexing="ij"), axis=-1).reshape(-1, 3)
    gap = np.sqrt((np.maximum(np.abs(k) - 1, 0) ** 2).sum(axis=1))
    keep = gap <= radius_cells + 1e-9
    order = np.argsort(gap[keep])
    return k[keep][order].astype(np.int64), gap[keep][order].astype(np.float32)


@njit(cache=True, nogil=True)
def stamp_clearance(occupied, offsets, gaps, out):
    """`out` (float32, inf where far) gets, per cell, the smallest gap to an occupied cell."""
    nx, ny, nz = occupied.shape
    for x in range(nx):
        for y in range(ny):
            for z in range(nz):
                if not occupied[x, y, z]:
                    continue
                out[x, y, z] = 0.0
                # Interior cells add nothing their surface neighbours do not.
                if (0 < x < nx - 1 and 0 < y < ny - 1 and 0 < z < nz - 1 and occupied[x - 1, y, z]
                        and occupied[x + 1, y, z] and occupied[x, y - 1, z] and occupied[x, y + 1, z]
                        and occupied[x, y, z - 1] and occupied[x, y, z + 1]):
                    continue
                _stamp_ball(x, y, z, offsets, gaps, out)


@njit(cache=True, nogil=True)
def _stamp_ball(x, y, z, offsets, gaps, out):
    """Lower `out` to each offset's gap round the occupied cell (x, y, z)."""
    nx, ny, nz = out.shape
    for k in range(offsets.shape[0]):
        xx = x + offsets[k, 0]
        yy = y + offsets[k, 1]
        zz = z + offsets[k, 2]
        if xx < 0 or yy < 0 or zz < 0 or xx >= nx or yy >= ny or zz >= nz:
            continue
        g = gaps[k]
        if g < out[xx, yy, zz]:
            out[xx, yy, zz] = g


@njit(cache=True, nogil=True)
def stamp_cells(cells, occupied, offsets, gaps, out):
    """Lower `out` round each of `cells` (int64, (n, 3)) as `stamp_clearance` does round an
    occupied cell: the cells added to a map since `out` was stamped, `occupied` the map now.
    Interior ones are skipped as there: the nearest occupied cell to a free one is always on
    the surface, and every surface cell of the map now was stamped before or is stamped here
    (a cell becomes surface only when a neighbour is removed, and the caller restamps round
    removals). Grown obstacles (`companion.flight.Flight._grown_for_wander`) are mostly interior."""
    nx, ny, nz = occupied.shape
    for i in range(cells.shape[0]):
        x, y, z = cells[i, 0], cells[i, 1], cells[i, 2]
        out[x, y, z] = 0.0
        if (0 < x < nx - 1 and 0 < y < ny - 1 and 0 < z < nz - 1 and occupied[x - 1, y, z]
                and occupied[x + 1, y, z] and occupied[x, y - 1, z] and occupied[x, y + 1, z]
                and occupied[x, y, z - 1] and occupied[x, y, z + 1]):
            continue
        _stamp_ball(x, y, z, offsets, gaps, out)


@njit(cache=True, nogil=True)
def unstamp_cells(cells, offsets, gaps, out) -> int:
    """Mark every cell of `out` whose value may have come from one of `cells` (int64,
    (n, 3); cells no longer occupied): those whose value is exactly the gap to one. A mark
    is the value v kept as -(v + 1), for `restamp_marked`. The others keep a value that a
    cell still occupied gives them. Returns how many were marked."""
    nx, ny, nz = out.shape
    marked = 0
    for i in range(cells.shape[0]):
        x, y, z = cells[i, 0], cells[i, 1], cells[i, 2]
        for k in range(offsets.shape[0]):
            xx = x + offsets[k, 0]
            yy = y + offsets[k, 1]
            zz = z + offsets[k, 2]
            if xx < 0 or yy < 0 or zz < 0 or xx >= nx or yy >= ny or zz >= nz:
                continue
            if out[xx, yy, zz] == gaps[k]:
                out[xx, yy, zz] = -(gaps[k] + 1.0)
                marked += 1
    return marked


@njit(cache=True, nogil=True)
def restamp_marked(occupied, offsets, gaps, out) -> None:
    """Give every marked cell of `out` (`unstamp_cells`) its smallest gap to an occupied
    cell (inf beyond the offsets), searched outwards from the cell in order of gap, so that
    the first occupied one found is the nearest. The search starts at the cell's old value:
    with cells only removed nothing is nearer (cells added since are stamped after this)."""
    nx, ny, nz = out.shape
    for x in range(nx):
        for y in range(ny):
            for z in range(nz):
                mark = out[x, y, z]
                if mark >= 0.0:
                    continue
                value = np.inf
                for k in range(np.searchsorted(gaps, -mark - 1.0 - 1e-3), offsets.shape[0]):  # (the mark rounds)
                    xx = x + offsets[k, 0]
                    yy = y + offsets[k, 1]
                    zz = z + offsets[k, 2]
                    if xx < 0 or yy < 0 or zz < 0 or xx >= nx or yy >= ny or zz >= nz:
                        continue
                    if occupied[xx, yy, zz]:
                        value = gaps[k]
                        break
                out[x, y, z] = value
