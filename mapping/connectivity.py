"""Whether two cells of a free-space grid are joined: connected-component labelling.

One place for the question that world generation ("does the promised route exist?"),
Q-learning ("does this coarse grid keep a way open?") and a flight ("is the goal sealed
off?", "which margin leaves a route?") all ask.

`joined` searches from one cell towards the other, nearest-first by the distance left
(a compiled greedy search): where a route exists it stops on reaching the other cell,
usually after a small part of the grid, where labelling every component (scipy's
`ndimage.label`, as before) visits all of it. On PX4 in forest-3d (2.25 M cells) the
margin ladder's route check, one labelling per rung, was 0.6-0.7 s of a 0.7-0.8 s plan.
Where there is none it visits the whole component, as labelling does.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy import ndimage


def neighbours(ndim: int, diagonal: bool) -> np.ndarray:
    """The labelling structure: all 3^d - 1 neighbours (`diagonal`) or the 2d face ones.

    Claiming a route, count face neighbours only (any grid planner can follow it);
    claiming none, count all of them (no grid planner can find one)."""
    if diagonal:
        return np.ones((3,) * ndim, dtype=bool)
    return ndimage.generate_binary_structure(ndim, 1)


def nearest_free_cell(free: np.ndarray, cell, within_cells: int, ball: bool = False) -> tuple[int, ...] | None:
    """The free cell nearest `cell` (itself when free) within a cube of `within_cells` (with
    `ball`, within that many cells' distance), or None."""
    cell = np.clip(np.asarray(cell, dtype=int), 0, np.array(free.shape) - 1)
    if free[tuple(cell)]:
        return tuple(int(i) for i in cell)
    lo = np.maximum(cell - within_cells, 0)
    window = free[tuple(slice(a, c + within_cells + 1) for a, c in zip(lo, cell))]
    near = np.argwhere(window)
    if not len(near):
        return None
    distance = np.linalg.norm(near + lo - cell, axis=1)
    nearest = int(np.argmin(distance))
    if ball and distance[nearest] > within_cells + 1e-9:
        return None
    return tuple(int(i) for i in near[nearest] + lo)


def joined(free: np.ndarray, a_cell, b_cell, diagonal: bool = True, snap_a_cells: int = 0) -> bool:
    """True when free cells join `a_cell` to `b_cell` (both must be free; `a_cell` may
    instead be within `snap_a_cells` of a free cell, as a vehicle whose own cell an
    inflation has just covered is: it steps to the nearest free one first)."""
    a = nearest_free_cell(free, a_cell, snap_a_cells)
    b = tuple(int(i) for i in np.clip(np.asarray(b_cell, dtype=int), 0, np.array(free.shape) - 1))
    if a is None or not free[b]:
        return False
    grid = np.ascontiguousarray(free if free.ndim == 3 else free[..., None], dtype=np.bool_)
    a3, b3 = (tuple(a) + (0,))[:3], (tuple(b) + (0,))[:3]
    return bool(_reach(grid, np.array(a3, dtype=np.int64), np.array(b3, dtype=np.int64), _moves(diagonal)))


def _moves(diagonal: bool) -> np.ndarray:
    """The 3D neighbour offsets (26, or the 6 face ones), for the compiled searches."""
    offsets = np.argwhere(neighbours(3, diagonal)) - 1
    return np.ascontiguousarray(offsets[np.abs(offsets).sum(axis=1) > 0], dtype=np.int64)


@njit(cache=True, nogil=True)
def _reach(free, a, b, moves):
    """Whether `b` is reachable from `a` over free cells (face or all neighbours), searched
    nearest-first by Manhattan distance to `b` from a bucket queue; each cell queued once."""
    nx, ny, nz = free.shape
    n = nx * ny * nz
    seen = np.zeros(n, dtype=np.uint8)
    follow = np.empty(n, dtype=np.int64)  # the next cell in the same bucket
    top = nx + ny + nz
    head = np.full(top + 1, -1, dtype=np.int64)
    start = (a[0] * ny + a[1]) * nz + a[2]
    goal = (b[0] * ny + b[1]) * nz + b[2]
    d = abs(a[0] - b[0]) + abs(a[1] - b[1]) + abs(a[2] - b[2])
    seen[start] = 1
    follow[start] = -1
    head[d] = start
    lowest = d
    while True:
        while lowest <= top and head[lowest] == -1:
            lowest += 1
        if lowest > top:
            return False
        c = head[lowest]
        head[lowest] = follow[c]
        if c == goal:
            return True
        x = c // (ny * nz)
        y = (c // nz) % ny
        z = c % nz
        for m in range(moves.shape[0]):
            xx, yy, zz = x + moves[m, 0], y + moves[m, 1], z + moves[m, 2]
            if xx < 0 or xx >= nx or yy < 0 or yy >= ny or zz < 0 or zz >= nz or not free[xx, yy, zz]:
                continue
            k = (xx * ny + yy) * nz + zz
            if seen[k]:
                continue
            seen[k] = 1
            dk = abs(xx - b[0]) + abs(yy - b[1]) + abs(zz - b[2])
            follow[k] = head[dk]
            head[dk] = k
            if dk < lowest:
                lowest = dk


def steps_from(free: np.ndarray, cell, diagonal: bool = True) -> np.ndarray:
    """Breadth-first steps over free cells from `cell` to every cell (int32; -1 where no
    free way reaches, or `cell` is not free). Descending it from any reached cell walks a
    shortest way (in steps) back to `cell`: a route, for whoever wants to know where it runs."""
    grid = np.ascontiguousarray(free if free.ndim == 3 else free[..., None], dtype=np.bool_)
    c = np.clip(np.asarray(cell, dtype=np.int64), 0, np.array(free.shape) - 1)
    c3 = np.array((tuple(int(i) for i in c) + (0,))[:3], dtype=np.int64)
    steps = np.full(grid.shape, -1, dtype=np.int32)
    if grid[tuple(c3)]:
        _breadth_first(grid, c3, _moves(diagonal), steps)
    return steps if free.ndim == 3 else steps[..., 0]


@njit(cache=True, nogil=True)
def _breadth_first(free, a, moves, steps):
    nx, ny, nz = free.shape
    queue = np.empty(nx * ny * nz, dtype=np.int64)
    queue[0] = (a[0] * ny + a[1]) * nz + a[2]
    steps[a[0], a[1], a[2]] = 0
    read, write = 0, 1
    while read < write:
        c = queue[read]
        read += 1
        x = c // (ny * nz)
        y = (c // nz) % ny
        z = c % nz
        here = steps[x, y, z]
        for m in range(moves.shape[0]):
            xx, yy, zz = x + moves[m, 0], y + moves[m, 1], z + moves[m, 2]
            if xx < 0 or xx >= nx or yy < 0 or yy >= ny or zz < 0 or zz >= nz:
                continue
            if not free[xx, yy, zz] or steps[xx, yy, zz] >= 0:
                continue
            steps[xx, yy, zz] = here + 1
            queue[write] = (xx * ny + yy) * nz + zz
            write += 1


def descent(steps: np.ndarray, cell, max_cells: int) -> np.ndarray:
    """Cells from `cell` down `steps` (`steps_from`) towards its source, up to `max_cells`
    of them (cell first; empty when `cell` is unreached): the way a route runs from there."""
    here = np.array(cell, dtype=np.int64)
    if steps[tuple(here)] < 0:
        return np.empty((0, steps.ndim), dtype=np.int64)
    shape = np.array(steps.shape)
    offsets = np.array([o for o in np.ndindex(*(3,) * steps.ndim)], dtype=np.int64) - 1
    offsets = offsets[np.abs(offsets).sum(axis=1) > 0]
    way = [here.copy()]
    while len(way) < max_cells and steps[tuple(here)] > 0:
        near = here + offsets
        inside = ((near >= 0) & (near < shape)).all(axis=1)
        near = near[inside]
        values = steps[tuple(near.T)]
        down = near[values == steps[tuple(here)] - 1]
        if not len(down):
            break
        # Of the cells one step nearer, the straightest (fewest axes moved).
        here = down[int(np.argmin(np.abs(down - here).sum(axis=1)))]
        way.append(here.copy())
    return np.array(way, dtype=np.int64)


def widest_joined(levels: np.ndarray, a_cell, b_cell, snap_a_cells: int = 0, b_ball_cells: int = 0) -> int:
    """The highest level L at which free cells join `a_cell` to `b_cell` over face
    neighbours, where `levels` (uint8) gives per cell how many rungs of a ladder it is free
    at (0: at none; free at rung j means free at every rung below it, as a cell free for a
    larger robot is free for a smaller one). The way may start at any cell within
    `snap_a_cells` (a cube) of `a_cell` and end at any within `b_ball_cells` (a ball) of
    `b_cell`. 0 when no way joins them at any level.

    Why: a flight asks which margins of its ladder leave a route (`companion.flight`), and
    asking each rung with `joined` searched the whole reachable component once per rung
    that had none, the planning cycle's main cost on PX4. Searched widest-first (a bucket
    per level, each cell settled when first reached), one pass answers every rung."""
    grid = np.ascontiguousarray(levels if levels.ndim == 3 else levels[..., None], dtype=np.uint8)
    shape = np.array(grid.shape)
    a = np.clip(np.asarray((tuple(int(i) for i in a_cell) + (0,))[:3], dtype=np.int64), 0, shape - 1)
    b = np.clip(np.asarray((tuple(int(i) for i in b_cell) + (0,))[:3], dtype=np.int64), 0, shape - 1)
    flat = levels.ndim != 3
    return int(_widest(grid, a, b, int(snap_a_cells), int(b_ball_cells), _moves(False), flat))


@njit(cache=True, nogil=True)
def _widest(levels, a, b, snap, ball, moves, flat):
    """Highest level first; within a level, nearest the goal first (Manhattan distance, as
    `_reach`): a level that has a way finds it after a small part of the grid."""
    nx, ny, nz = levels.shape
    n = nx * ny * nz
    top = 0
    for v in levels.ravel():
        if v > top:
            top = v
    if top == 0:
        return 0
    far = nx + ny + nz
    best = np.zeros(n, dtype=np.uint8)  # 0: not reached; else the level it was reached at
    follow = np.empty(n, dtype=np.int64)
    head = np.full((top + 1, far + 1), -1, dtype=np.int64)
    lowest = np.full(top + 1, far + 1, dtype=np.int64)  # per level, the least distance queued
    zs = 0 if flat else snap
    for x in range(max(a[0] - snap, 0), min(a[0] + snap, nx - 1) + 1):
        for y in range(max(a[1] - snap, 0), min(a[1] + snap, ny - 1) + 1):
            for z in range(max(a[2] - zs, 0), min(a[2] + zs, nz - 1) + 1):
                v = levels[x, y, z]
                if v == 0:
                    continue
                _queue((x * ny + y) * nz + z, v, abs(x - b[0]) + abs(y - b[1]) + abs(z - b[2]),
                       best, follow, head, lowest)
    ball2 = ball * ball
    level = top
    while level > 0:
        while lowest[level] <= far and head[level, lowest[level]] == -1:
            lowest[level] += 1
        if lowest[level] > far:
            level -= 1
            continue
        c = head[level, lowest[level]]
        head[level, lowest[level]] = follow[c]
        x = c // (ny * nz)
        y = (c // nz) % ny
        z = c % nz
        # Each cell is settled when reached, and levels come off the queue highest first:
        # the first cell of the goal's ball to come off has the best level any will.
        if (x - b[0]) ** 2 + (y - b[1]) ** 2 + (z - b[2]) ** 2 <= ball2:
            return level
        for m in range(moves.shape[0]):
            xx, yy, zz = x + moves[m, 0], y + moves[m, 1], z + moves[m, 2]
            if xx < 0 or xx >= nx or yy < 0 or yy >= ny or zz < 0 or zz >= nz:
                continue
            v = levels[xx, yy, zz]
            if v == 0:
                continue
            k = (xx * ny + yy) * nz + zz
            if best[k]:
                continue
            _queue(k, min(v, level), abs(xx - b[0]) + abs(yy - b[1]) + abs(zz - b[2]), best, follow, head, lowest)
    return 0


@njit(cache=True, nogil=True, inline="always")
def _queue(k, level, distance, best, follow, head, lowest):
    """Settle cell `k` at `level` and queue it in that level's bucket for `distance`."""
    best[k] = level
    follow[k] = head[level, distance]
    head[level, distance] = k
    if distance < lowest[level]:
        lowest[level] = distance
