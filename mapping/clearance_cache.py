"""Clearance kept between plans and updated only where the occupancy changed.

A replan in flight used to inflate the whole map again: on forest-3d (300 x 150 x 50
cells at 0.1 m) that was 0.6-1.2 s of a 1-2 s plan on PX4, for a map of which a frame
changes a few metres round the vehicle. `ClearanceCache.clearance` gives what
`raster.clearance_lower_bound(occupied, res, max_m)` gives, exactly, but from the last
result it computed: it diffs the occupancy against the one it last saw, stamps the added
cells, and recomputes only the cells whose value came from a removed one, each by a search
outwards for the nearest cell still occupied.

Why not boxes round the removed cells (as before): plans grow what was seen long ago and
shade unseen space beside obstacles in a window round the vehicle, so the grid a plan sees
loses 5-20% of its occupied cells between plans (forest-3d with a PX4-like estimate,
`trilha bench cycle`), all over the window. Restamping every box round them was most of the
planning cycle (0.4-0.5 s of 0.5-0.6 s on PX4 SIH, this machine).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from mapping.inflate_kernels import ball_offsets, restamp_marked, stamp_cells, stamp_clearance, unstamp_cells

FULL_SHARE = 0.6  # more cells removed than this share of those occupied: recompute all of the grid


@dataclass
class _Entry:
    key: tuple
    max_m: float
    occupied: np.ndarray  # bool, the occupancy `cells` was computed for
    cells: np.ndarray  # float32, the clearance in cells (inf beyond max_m)
    offsets: np.ndarray
    gaps: np.ndarray


@dataclass
class CacheStats:
    full: int = 0  # whole-grid computations
    incremental: int = 0  # diff updates
    unchanged: int = 0  # the occupancy was the same


class ClearanceCache:
    """Per grid geometry, the last clearance computed, reused for any radius up to its
    own (values below `max_m` are exact whatever the radius they were stamped for).
    Thread-safe: plans run in worker threads."""

    def __init__(self, keep: int = 3):
        self._entries: list[_Entry] = []
        self._keep = keep
        self._lock = threading.Lock()
        self.stats = CacheStats()

    def clearance(self, occupied: np.ndarray, resolution_m: float, max_m: float, origin_m=None) -> np.ndarray:
        """Like `raster.clearance_lower_bound(occupied, resolution_m, max_m)`: per cell, a
        lower bound on its distance to an occupied cell (metres, float64), inf beyond `max_m`.
        `origin_m` tells grids of the same shape apart (a new map is a new grid)."""
        occ3 = occupied if occupied.ndim == 3 else occupied[:, :, None]
        origin = () if origin_m is None else tuple(float(v) for v in np.asarray(origin_m).ravel())
        key = (occ3.shape, origin, float(resolution_m))
        with self._lock:
            entry = self._entry_for(key, max_m)
            if entry is None:
                entry = self._full(key, occ3, resolution_m, max_m)
            else:
                self._update(entry, occ3)
            if entry in self._entries:
                self._entries.remove(entry)
            self._entries.insert(0, entry)
            del self._entries[self._keep:]
            cells = entry.cells
            limit = max_m / resolution_m + 1e-9
            out = cells.astype(np.float64)
            if entry.max_m > max_m + 1e-12:
                out[out > limit] = np.inf
        out *= resolution_m
        return out.reshape(occupied.shape)

    def _entry_for(self, key: tuple, max_m: float) -> _Entry | None:
        """The entry of this geometry with the smallest radius at least `max_m`."""
        fits = [e for e in self._entries if e.key == key and e.max_m >= max_m - 1e-12]
        return min(fits, key=lambda e: e.max_m) if fits else None

    def _full(self, key: tuple, occ3: np.ndarray, resolution_m: float, max_m: float) -> _Entry:
        offsets, gaps = ball_offsets(max_m / resolution_m)
        occupied = np.ascontiguousarray(occ3, dtype=bool).copy()
        cells = np.full(occupied.shape, np.inf, dtype=np.float32)
        stamp_clearance(occupied, offsets, gaps, cells)
        self.stats.full += 1
        return _Entry(key, float(max_m), occupied, cells, offsets, gaps)

    def _update(self, entry: _Entry, occ3: np.ndarray) -> None:
        new = np.ascontiguousarray(occ3, dtype=bool)
        changed = new != entry.occupied
        if not changed.any():
            self.stats.unchanged += 1
            return
        removed = np.argwhere(changed & entry.occupied)
        added = np.argwhere(changed & new)
        if len(removed) > FULL_SHARE * max(int(np.count_nonzero(new)), 1):
            full = self._full(entry.key, new, entry.key[2], entry.max_m)
            entry.occupied, entry.cells = full.occupied, full.cells
            return
        if len(removed):
            # A cell's value came from a removed cell only if it is exactly the gap to it:
            # those are marked, then searched outwards for what is left (`restamp_marked`).
            unstamp_cells(removed.astype(np.int64), entry.offsets, entry.gaps, entry.cells)
            restamp_marked(new, entry.offsets, entry.gaps, entry.cells)
        if len(added):
            stamp_cells(added.astype(np.int64), new, entry.offsets, entry.gaps, entry.cells)
        entry.occupied = new.copy()
        self.stats.incremental += 1


def compile_kernels() -> None:
    """Compile (or load) the update kernels on a tiny grid, so that the first update in
    flight does not wait for numba."""
    occupied = np.zeros((20, 20, 20), dtype=bool)
    occupied[5:8, 5:8, 5:8] = True
    cache = ClearanceCache()
    cache.clearance(occupied, 0.1, 0.3)
    occupied[5, 5, 5], occupied[15, 15, 15] = False, True
    cache.clearance(occupied, 0.1, 0.3)
