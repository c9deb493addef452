"""Whether two cells of a free-space grid are joined: connected-component labelling.

One place for the question that world generation ("does the promised route exist?"),
Q-learning ("does this coarse grid keep a way open?") and a flight ("is the goal sealed
off?", "which margin leaves a route?") all ask. scipy's `ndimage.label` does the work.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def neighbours(ndim: int, diagonal: bool) -> np.ndarray:
    """The labelling structure: all 3^d - 1 neighbours (`diagonal`) or the 2d face ones.

    Claiming a route, count face neighbours only (any grid planner can follow it);
    claiming none, count all of them (no grid planner can find one)."""
    if diagonal:
        return np.ones((3,) * ndim, dtype=bool)
    return ndimage.generate_binary_structure(ndim, 1)


def nearest_free_cell(free: np.ndarray, cell, within_cells: int) -> tuple[int, ...] | None:
    """The free cell nearest `cell` (itself when free) within a cube of `within_cells`, or None."""
    cell = np.clip(np.asarray(cell, dtype=int), 0, np.array(free.shape) - 1)
    if free[tuple(cell)]:
        return tuple(int(i) for i in cell)
    lo = np.maximum(cell - within_cells, 0)
    window = free[tuple(slice(a, c + within_cells + 1) for a, c in zip(lo, cell))]
    near = np.argwhere(window)
    if not len(near):
        return None
    best = near[np.argmin(np.linalg.norm(near + lo - cell, axis=1))] + lo
    return tuple(int(i) for i in best)


def joined(free: np.ndarray, a_cell, b_cell, diagonal: bool = True, snap_a_cells: int = 0) -> bool:
    """True when free cells join `a_cell` to `b_cell` (both must be free; `a_cell` may
    instead be within `snap_a_cells` of a free cell, as a vehicle whose own cell an
    inflation has just covered is: it steps to the nearest free one first)."""
    a = nearest_free_cell(free, a_cell, snap_a_cells)
    b = tuple(int(i) for i in np.clip(np.asarray(b_cell, dtype=int), 0, np.array(free.shape) - 1))
    if a is None or not free[b]:
        return False
    labels, _ = ndimage.label(free, structure=neighbours(free.ndim, diagonal))
    return bool(labels[a] == labels[b])
