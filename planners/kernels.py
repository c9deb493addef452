"""Compiled grid loops: ray traversal, a binary heap, A* and potential-field descent.

Every kernel works on 3D arrays (2D problems are passed as (nx, ny, 1)) with coordinates
in cell units (a point `p` in metres is `(p - origin) / resolution`). numba compiles them
on first use and caches the machine code next to this file, so later runs start fast.
Written by hand because no maintained library offers a grid A* or APF with a risk cost
layer and a resumable time budget; a pure-Python heapq A* takes ~1.7 s on a 1M-cell room.

The kernels release the GIL (`nogil`): the companion runs them in worker threads beside
its setpoint stream, which must not wait for them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# The 26 neighbour offsets (the 8 with dz == 0 come first, so 2D grids skip the rest).
_OFFSETS = np.array(
    [(dx, dy, dz) for dz in (0, -1, 1) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if (dx, dy, dz) != (0, 0, 0)],
    dtype=np.int64,
)
_OFFSET_LENGTHS = np.sqrt((_OFFSETS**2).sum(axis=1)).astype(np.float64)


def _via_offsets():
    """For each move, the other cells of the box it spans: all must be free (no corner cutting).

    With this rule every grid move is also free by `segment_free`, whose walk checks a side
    cell where a segment passes exactly through an edge or corner.
    """
    via = np.zeros((len(_OFFSETS), 6, 3), dtype=np.int64)
    count = np.zeros(len(_OFFSETS), dtype=np.int64)
    for k, off in enumerate(_OFFSETS):
        nonzero = [i for i in range(3) if off[i] != 0]
        for mask in range(1, 2 ** len(nonzero) - 1):
            sub = np.zeros(3, dtype=np.int64)
            for bit, axis in enumerate(nonzero):
                if mask >> bit & 1:
                    sub[axis] = off[axis]
            via[k, count[k]] = sub
            count[k] += 1
    return via, count


_VIA, _VIA_COUNT = _via_offsets()


@njit(cache=True, nogil=True)
def move_allowed(grid, x, y, z, k, offsets, via, via_count):
    """True when the move from (x, y, z) by offsets[k] stays in free cells without corner cutting."""
    nx, ny, nz = grid.shape
    xx = x + offsets[k, 0]
    yy = y + offsets[k, 1]
    zz = z + offsets[k, 2]
    if xx < 0 or yy < 0 or zz < 0 or xx >= nx or yy >= ny or zz >= nz:
        return False
    if grid[xx, yy, zz]:
        return False
    for v in range(via_count[k]):
        if grid[x + via[k, v, 0], y + via[k, v, 1], z + via[k, v, 2]]:
            return False
    return True

SEARCH_RUNNING = 0
SEARCH_FOUND = 1
SEARCH_EXHAUSTED = 2


_TIE_T = 1e-9  # crossings closer than this (in segment parameter) count as simultaneous


@njit(cache=True, nogil=True)
def _blocked_at(grid, x, y, z):
    nx, ny, nz = grid.shape
    if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
        return True
    return grid[x, y, z] != 0


@njit(cache=True, nogil=True)
def segment_risk(grid, risk, use_risk, ax, ay, az, bx, by, bz):
    """Walk the cells the segment a-b touches (Amanatides-Woo): -1 if one is blocked,
    else the largest risk cost among them (0 without `use_risk`).

    Where the segment passes through an edge or a corner (boundary crossings at the same
    parameter, within `_TIE_T`), every cell meeting there is checked, so the answer does
    not depend on rounding and any piece of a free segment is free too. Coordinates are in
    cell units; leaving the grid counts as blocked.
    """
    ix = int(math.floor(ax))
    iy = int(math.floor(ay))
    iz = int(math.floor(az))
    ex = int(math.floor(bx))
    ey = int(math.floor(by))
    ez = int(math.floor(bz))
    if _blocked_at(grid, ix, iy, iz) or _blocked_at(grid, ex, ey, ez):
        return -1.0
    worst = 0.0
    if use_risk:
        worst = max(risk[ix, iy, iz], risk[ex, ey, ez])
    dx = bx - ax
    dy = by - ay
    dz = bz - az
    inf = np.inf
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    sz = 1 if dz > 0 else -1
    tmx = ((ix + (1 if dx > 0 else 0)) - ax) / dx if dx != 0.0 else inf
    tmy = ((iy + (1 if dy > 0 else 0)) - ay) / dy if dy != 0.0 else inf
    tmz = ((iz + (1 if dz > 0 else 0)) - az) / dz if dz != 0.0 else inf
    tdx = abs(1.0 / dx) if dx != 0.0 else inf
    tdy = abs(1.0 / dy) if dy != 0.0 else inf
    tdz = abs(1.0 / dz) if dz != 0.0 else inf
    while True:
        t = min(tmx, tmy, tmz)
        if t > 1.0:
            return worst
        step_x = tmx <= t + _TIE_T
        step_y = tmy <= t + _TIE_T
        step_z = tmz <= t + _TIE_T
        # Every cell of the box spanned by the simultaneous steps must be free.
        for mx in range(2 if step_x else 1):
            for my in range(2 if step_y else 1):
                for mz in range(2 if step_z else 1):
                    if mx + my + mz == 0:
                        continue
                    if _blocked_at(grid, ix + mx * sx, iy + my * sy, iz + mz * sz):
                        return -1.0
                    if use_risk:
                        worst = max(worst, risk[ix + mx * sx, iy + my * sy, iz + mz * sz])
        if step_x:
            ix += sx
            tmx += tdx
        if step_y:
            iy += sy
            tmy += tdy
        if step_z:
            iz += sz
            tmz += tdz


@njit(cache=True, nogil=True)
def segments_cost(grid, depth, risk, use_risk, a, b):
    """For each segment a[k]-b[k] (cell units): (blocked cells it touches, weighted by
    1 + their depth in cells; the risk cost summed over the cells it touches).

    The same walk as `segment_risk`, edges and corners included, but it counts instead of
    stopping: an optimiser gets a penalty that grows with how far a path cuts into
    obstacles, and cannot slip between sample points through a corner.
    """
    k_n = a.shape[0]
    out_blocked = np.zeros(k_n)
    out_risk = np.zeros(k_n)
    for k in range(k_n):
        ax, ay, az = a[k, 0], a[k, 1], a[k, 2]
        bx, by, bz = b[k, 0], b[k, 1], b[k, 2]
        ix = int(math.floor(ax))
        iy = int(math.floor(ay))
        iz = int(math.floor(az))
        blocked = 0.0
        rsum = 0.0
        if _blocked_at(grid, ix, iy, iz):
            blocked += 1.0 + _depth_at(depth, ix, iy, iz)
        elif use_risk:
            rsum += risk[ix, iy, iz]
        dx = bx - ax
        dy = by - ay
        dz = bz - az
        inf = np.inf
        sx = 1 if dx > 0 else -1
        sy = 1 if dy > 0 else -1
        sz = 1 if dz > 0 else -1
        tmx = ((ix + (1 if dx > 0 else 0)) - ax) / dx if dx != 0.0 else inf
        tmy = ((iy + (1 if dy > 0 else 0)) - ay) / dy if dy != 0.0 else inf
        tmz = ((iz + (1 if dz > 0 else 0)) - az) / dz if dz != 0.0 else inf
        tdx = abs(1.0 / dx) if dx != 0.0 else inf
        tdy = abs(1.0 / dy) if dy != 0.0 else inf
        tdz = abs(1.0 / dz) if dz != 0.0 else inf
        while True:
            t = min(tmx, tmy, tmz)
            if t > 1.0:
                break
            step_x = tmx <= t + _TIE_T
            step_y = tmy <= t + _TIE_T
            step_z = tmz <= t + _TIE_T
            for mx in range(2 if step_x else 1):
                for my in range(2 if step_y else 1):
                    for mz in range(2 if step_z else 1):
                        if mx + my + mz == 0:
                            continue
                        cx, cy, cz = ix + mx * sx, iy + my * sy, iz + mz * sz
                        if _blocked_at(grid, cx, cy, cz):
                            blocked += 1.0 + _depth_at(depth, cx, cy, cz)
                        elif use_risk:
                            rsum += risk[cx, cy, cz]
            if step_x:
                ix += sx
                tmx += tdx
            if step_y:
                iy += sy
                tmy += tdy
            if step_z:
                iz += sz
                tmz += tdz
        out_blocked[k] = blocked
        out_risk[k] = rsum
    return out_blocked, out_risk


@njit(cache=True, nogil=True)
def _depth_at(depth, x, y, z):
    nx, ny, nz = depth.shape
    if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
        return 1.0  # outside the map: blocked, one cell deep
    return depth[x, y, z]


_NO_RISK = np.zeros((1, 1, 1), dtype=np.float32)


@njit(cache=True, nogil=True)
def segment_free(grid, ax, ay, az, bx, by, bz):
    """True when every cell the segment a-b touches is free (see `segment_risk`)."""
    return segment_risk(grid, _NO_RISK, False, ax, ay, az, bx, by, bz) >= 0.0


@njit(cache=True, nogil=True)
def polyline_free(grid, pts):
    """True when every segment of the polyline `pts` (M, 3), in cell units, is free."""
    for i in range(pts.shape[0] - 1):
        if not segment_free(grid, pts[i, 0], pts[i, 1], pts[i, 2], pts[i + 1, 0], pts[i + 1, 1], pts[i + 1, 2]):
            return False
    return True


@njit(cache=True, nogil=True)
def _visible(grid, risk, use_risk, p, q, allowed_risk):
    r = segment_risk(grid, risk, use_risk, p[0], p[1], p[2], q[0], q[1], q[2])
    return r >= 0.0 and r <= allowed_risk + 1e-6


@njit(cache=True, nogil=True)
def shortcut(grid, risk, use_risk, pts):
    """Curve minimisation (Alg. 12): keep a point only where line of sight breaks.

    From each kept anchor, extend to the farthest later point still in line of sight and
    keep the one before the first point that is not. With a risk layer, a shortcut may
    not go deeper into the risk zone than the path it replaces, so the zone keeps its
    meaning after post-processing. Returns the indices kept.
    """
    n = pts.shape[0]
    keep = np.empty(n, dtype=np.int64)
    keep[0] = 0
    count = 1
    anchor = 0
    j = 1
    # the raw path's own risk over [anchor, j], grown as j advances
    path_risk = 0.0
    if use_risk:
        path_risk = max(0.0, segment_risk(grid, risk, True, pts[0, 0], pts[0, 1], pts[0, 2], pts[1, 0], pts[1, 1], pts[1, 2]))
    while j < n:
        if not _visible(grid, risk, use_risk, pts[anchor], pts[j], path_risk):
            if j - 1 == anchor:
                anchor = j  # not even the next raw point is visible: keep it
            else:
                anchor = j - 1
            keep[count] = anchor
            count += 1
            if anchor == j:
                j += 1
            path_risk = 0.0
            if use_risk and j < n:
                path_risk = max(0.0, segment_risk(grid, risk, True, pts[anchor, 0], pts[anchor, 1], pts[anchor, 2],
                                                  pts[anchor + 1, 0], pts[anchor + 1, 1], pts[anchor + 1, 2]))
        else:
            j += 1
            if use_risk and j < n:
                path_risk = max(path_risk, segment_risk(grid, risk, True, pts[j - 1, 0], pts[j - 1, 1], pts[j - 1, 2],
                                                        pts[j, 0], pts[j, 1], pts[j, 2]))
    if keep[count - 1] != n - 1:
        keep[count] = n - 1
        count += 1
    return keep[:count]


@njit(cache=True, nogil=True)
def _point_at(pts, cum, s):
    """The segment index holding arc length `s` along `pts`, and the point there."""
    i = np.searchsorted(cum, s, side="right") - 1
    i = min(max(i, 0), pts.shape[0] - 2)
    seg = cum[i + 1] - cum[i]
    f = 0.0 if seg <= 0.0 else (s - cum[i]) / seg
    return i, pts[i] + f * (pts[i + 1] - pts[i])


@njit(cache=True, nogil=True)
def tighten(grid, risk, use_risk, pts, attempts, patience, seed):
    """Partial shortcuts (Geraerts & Overmars): pull a free polyline taut in its homotopy class.

    Vertex-to-vertex shortcutting (`shortcut`) can only keep or drop the raw path's
    vertices, so a sampled path keeps its detours (a climb far above the wall it
    crosses). Here two random points anywhere on the path are joined when the straight
    segment between them is free, shorter, and no deeper into the risk zone than the
    section it replaces. Stops after `attempts`, or `patience` failures in a row. Seeded:
    the same input gives the same path. Pieces of free segments are free (`segment_risk`),
    so the result is free whenever the input is.
    """
    np.random.seed(seed)
    path = pts.copy()
    failures = 0
    for _ in range(attempts):
        n = path.shape[0]
        if n < 3 or failures >= patience:
            break
        cum = np.zeros(n)
        for k in range(1, n):
            cum[k] = cum[k - 1] + np.sqrt(np.sum((path[k] - path[k - 1]) ** 2))
        u = np.random.random() * cum[-1]
        v = np.random.random() * cum[-1]
        if u > v:
            u, v = v, u
        ia, pa = _point_at(path, cum, u)
        ib, pb = _point_at(path, cum, v)
        if ib <= ia:  # on one segment: already straight
            failures += 1
            continue
        section = (cum[ia + 1] - u) + (cum[ib] - cum[ia + 1]) + (v - cum[ib])
        direct = np.sqrt(np.sum((pb - pa) ** 2))
        if direct >= section - 1e-6:
            failures += 1
            continue
        allowed = 0.0
        if use_risk:
            allowed = max(0.0, segment_risk(grid, risk, True, pa[0], pa[1], pa[2], path[ia + 1, 0], path[ia + 1, 1], path[ia + 1, 2]))
            for k in range(ia + 1, ib):
                allowed = max(allowed, segment_risk(grid, risk, True, path[k, 0], path[k, 1], path[k, 2],
                                                    path[k + 1, 0], path[k + 1, 1], path[k + 1, 2]))
            allowed = max(allowed, segment_risk(grid, risk, True, path[ib, 0], path[ib, 1], path[ib, 2], pb[0], pb[1], pb[2]))
        if not _visible(grid, risk, use_risk, pa, pb, allowed):
            failures += 1
            continue
        failures = 0
        # path[:ia+1], pa, pb, path[ib+1:]
        out = np.empty((ia + 1 + 2 + n - ib - 1, path.shape[1]))
        out[: ia + 1] = path[: ia + 1]
        out[ia + 1] = pa
        out[ia + 2] = pb
        out[ia + 3:] = path[ib + 1:]
        path = out
    return path


@njit(cache=True, nogil=True)
def segment_risks(grid, risk, use_risk, pts):
    """Per segment of `pts`: -1 where blocked, else the largest risk cost it touches."""
    out = np.zeros(max(pts.shape[0] - 1, 0), dtype=np.float64)
    for i in range(pts.shape[0] - 1):
        out[i] = segment_risk(grid, risk, use_risk, pts[i, 0], pts[i, 1], pts[i, 2], pts[i + 1, 0], pts[i + 1, 1], pts[i + 1, 2])
    return out


# --- a binary min-heap over parallel arrays (key, item), grown on demand -------------


@njit(cache=True, nogil=True)
def _heap_push(keys, items, size, key, item):
    if size == keys.shape[0]:
        new_keys = np.empty(keys.shape[0] * 2, dtype=keys.dtype)
        new_items = np.empty(items.shape[0] * 2, dtype=items.dtype)
        new_keys[:size] = keys[:size]
        new_items[:size] = items[:size]
        keys = new_keys
        items = new_items
    i = size
    keys[i] = key
    items[i] = item
    while i > 0:
        parent = (i - 1) >> 1
        if keys[parent] <= keys[i]:
            break
        keys[parent], keys[i] = keys[i], keys[parent]
        items[parent], items[i] = items[i], items[parent]
        i = parent
    return keys, items, size + 1


@njit(cache=True, nogil=True)
def _heap_pop(keys, items, size):
    """Remove the minimum; returns (key, item, new_size). The caller checks size > 0."""
    key = keys[0]
    item = items[0]
    size -= 1
    keys[0] = keys[size]
    items[0] = items[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and keys[left + 1] < keys[left]:
            child = left + 1
        if keys[i] <= keys[child]:
            break
        keys[child], keys[i] = keys[i], keys[child]
        items[child], items[i] = items[i], items[child]
        i = child
    return key, item, size


# --- A* -------------------------------------------------------------------------------


def flat_moves(padded_shape, n_offsets):
    """Flat-index deltas of the moves, and per move a bitmask of the moves it passes beside.

    Bit j of `via_mask[k]` is set when move j's cell is part of the box move k spans; a
    move is allowed only if none of those cells is blocked (no corner cutting).
    """
    _, ny, nz = padded_shape
    stride = np.array([ny * nz, nz, 1], dtype=np.int64)
    deltas = _OFFSETS[:n_offsets] @ stride
    index = {tuple(o): j for j, o in enumerate(_OFFSETS[:n_offsets])}
    via_mask = np.zeros(n_offsets, dtype=np.int64)
    for k in range(n_offsets):
        for v in range(_VIA_COUNT[k]):
            via_mask[k] |= np.int64(1) << index[tuple(_VIA[k, v])]
    return deltas, via_mask, _STEP_COST[:n_offsets].copy()


_BLOCKED = np.uint8(1)
_CLOSED = np.uint8(2)


# A* costs are integers in milli-cells: 1, sqrt(2), sqrt(3) become 1000, 1414, 1732, so
# sums are exact (ties stay ties) and g fits in 4 bytes a cell. The heuristic uses the
# same rounded lengths, so it stays consistent with the costs.
COST_SCALE = 1000
_STEP_COST = np.round(_OFFSET_LENGTHS * COST_SCALE).astype(np.int64)
_NO_G = np.int32(2**31 - 1)
_NO_MOVE = np.uint8(255)


@njit(cache=True, nogil=True)
def _octile_milli(dx, dy, dz):
    """Exact 26-connected grid distance in milli-cells with the rounded step costs."""
    a = abs(dx)
    b = abs(dy)
    c = abs(dz)
    if a < b:
        a, b = b, a
    if b < c:
        b, c = c, b
    if a < b:
        a, b = b, a
    return 1732 * c + 1414 * (b - c) + 1000 * (a - b)


# The open list is a bucket queue keyed by the integer f (Dial's idea). With a consistent
# heuristic, every open node's f lies within [f_min, f_min + 2 * max step cost], so a
# circular array of buckets covers it; push and pop are O(1) instead of a heap's
# O(log n) sift with unpredictable branches, which dominated the 26-connected search.
# Within a bucket the newest entry comes out first, which favours deeper nodes among
# equal f (the usual tie-break). Stale entries (a cell later reached more cheaply) are
# skipped when popped.


def bucket_count(max_step_cost: int) -> int:
    """Power-of-two bucket count covering every f an open node can have."""
    n = 1
    while n <= 2 * max_step_cost + 1:
        n *= 2
    return n


@njit(cache=True, nogil=True)
def astar_init(blocked, start, start_h, n_buckets):
    """A* state over a flat padded grid: flags, g, the move into each cell, the bucket queue.

    Compact types (uint8 flags and moves, int32 g) keep a million-cell room's working set
    near the caches.
    """
    n_cells = blocked.shape[0]
    flags = blocked  # uint8, taken over (the caller passes a fresh padded copy)
    g = np.full(n_cells, _NO_G, dtype=np.int32)
    parent = np.full(n_cells, _NO_MOVE, dtype=np.uint8)
    heads = np.full(n_buckets, -1, dtype=np.int32)
    pool_cell = np.empty(1 << 16, dtype=np.int32)
    pool_next = np.empty(1 << 16, dtype=np.int32)
    g[start] = 0
    pool_cell[0] = start
    pool_next[0] = -1
    heads[start_h & (n_buckets - 1)] = 0
    # queue state: [pool_size, f_min, live_entries]
    state = np.array([1, start_h, 1], dtype=np.int64)
    return flags, g, parent, heads, pool_cell, pool_next, state


@njit(cache=True, nogil=True)
def astar_run(flags, risk, use_risk, padded_shape, goal, g, parent, heads, pool_cell, pool_next, state,
              max_expansions, deltas, via_mask, step_cost):
    """Expand up to `max_expansions` nodes. Returns (status, pool_cell, pool_next, expanded).

    `flags` and `risk` are the flattened C-ordered grid padded by one blocked cell on
    every side, so moves need no bounds checks. Edge cost = step * (1 + mean risk of the
    two cells), in milli-cells; a diagonal move needs every cell of the box it spans free
    (no corner cutting). `parent[c]` is the index of the move that reached c.
    """
    _, ny, nz = padded_shape
    plane = ny * nz
    gx = goal // plane
    gy = (goal // nz) % ny
    gz = goal % nz
    mask = heads.shape[0] - 1
    n_moves = deltas.shape[0]
    pool_size = state[0]
    f_min = state[1]
    live = state[2]
    expanded = 0
    status = SEARCH_RUNNING
    while expanded < max_expansions:
        if live == 0:
            status = SEARCH_EXHAUSTED
            break
        b = f_min & mask
        while heads[b] < 0:
            f_min += 1
            b = f_min & mask
        entry = heads[b]
        heads[b] = pool_next[entry]
        live -= 1
        cur = pool_cell[entry]
        if flags[cur]:  # closed already (blocked cells are never queued)
            continue
        cx = cur // plane
        cy = (cur // nz) % ny
        cz = cur % nz
        gcur = np.int64(g[cur])
        if gcur + _octile_milli(gx - cx, gy - cy, gz - cz) != f_min:
            continue  # stale: the cell was re-queued with a smaller f
        flags[cur] = _CLOSED
        expanded += 1
        if cur == goal:
            status = SEARCH_FOUND
            break
        rcur = risk[cur] if use_risk else 0.0
        blocked_bits = np.int64(0)
        closed_bits = np.int64(0)
        for k in range(n_moves):
            f = flags[cur + deltas[k]]
            if f & _BLOCKED:
                blocked_bits |= np.int64(1) << k
            elif f & _CLOSED:
                closed_bits |= np.int64(1) << k
        skip = blocked_bits | closed_bits
        for k in range(n_moves):
            if (skip >> k) & 1 or via_mask[k] & blocked_bits:
                continue
            nb = cur + deltas[k]
            if use_risk:
                cand = gcur + np.int64(step_cost[k] * (1.0 + 0.5 * (rcur + risk[nb])) + 0.5)
            else:
                cand = gcur + step_cost[k]
            if cand < g[nb]:
                g[nb] = cand
                parent[nb] = k
                h = _octile_milli(gx - cx - _OFFSETS[k, 0], gy - cy - _OFFSETS[k, 1], gz - cz - _OFFSETS[k, 2])
                if pool_size == pool_cell.shape[0]:
                    grown_cell = np.empty(pool_size * 2, dtype=np.int32)
                    grown_next = np.empty(pool_size * 2, dtype=np.int32)
                    grown_cell[:pool_size] = pool_cell
                    grown_next[:pool_size] = pool_next
                    pool_cell = grown_cell
                    pool_next = grown_next
                bucket = (cand + h) & mask
                pool_cell[pool_size] = nb
                pool_next[pool_size] = heads[bucket]
                heads[bucket] = pool_size
                pool_size += 1
                live += 1
    state[0] = pool_size
    state[1] = f_min
    state[2] = live
    return status, pool_cell, pool_next, expanded


@njit(cache=True, nogil=True)
def trace_moves(parent, deltas, goal):
    """Flat cell indices from the start to `goal`, walking back the recorded moves."""
    count = 1
    node = goal
    while parent[node] != _NO_MOVE:
        node = node - deltas[parent[node]]
        count += 1
    out = np.empty(count, dtype=np.int64)
    node = goal
    for i in range(count - 1, -1, -1):
        out[i] = node
        if i > 0:
            node = node - deltas[parent[node]]
    return out


@njit(cache=True, nogil=True)
def trace_parents(parent, goal):
    """Flat cell indices from the start to `goal`, following `parent` links."""
    count = 1
    node = goal
    while parent[node] >= 0:
        node = parent[node]
        count += 1
    out = np.empty(count, dtype=np.int64)
    node = goal
    for i in range(count - 1, -1, -1):
        out[i] = node
        node = parent[node]
    return out


# --- artificial potential field --------------------------------------------------------


@njit(cache=True, nogil=True)
def _potential(clear, x, y, z, tx, ty, tz, k_att, eta, influence, n_goal):
    """Attraction (Eq. 4.3) plus the goal-scaled repulsion of the improved APF (Eqs. 4.15-4.17).

    Repulsion 0.5*eta*(1/q - 1/q0)^2 * d_goal^n only inside the influence distance q0; the
    d_goal^n factor (Lifen et al.) makes the target the global minimum, so obstacles near the
    goal no longer push the vehicle away from it.
    """
    dgx = x - tx
    dgy = y - ty
    dgz = z - tz
    d_goal = math.sqrt(dgx * dgx + dgy * dgy + dgz * dgz)
    u = k_att * d_goal
    q = clear[x, y, z]
    if q < influence:
        inv = 1.0 / max(q, 1e-3) - 1.0 / influence
        u += 0.5 * eta * inv * inv * d_goal**n_goal
    return u


@njit(cache=True, nogil=True)
def _append_cell(path, count, x, y, z):
    """Append a cell to a growable (cap, 3) path; returns (path, count)."""
    if count + 1 > path.shape[0]:
        grown = np.empty((path.shape[0] * 2, 3), dtype=np.int64)
        grown[:count] = path[:count]
        path = grown
    path[count, 0] = x
    path[count, 1] = y
    path[count, 2] = z
    return path, count + 1


@njit(cache=True, nogil=True)
def apf_descend(grid, clear, sx, sy, sz, tx, ty, tz, k_att, eta, influence, n_goal, allow_escape,
                los_every, max_steps, visit_stamp, parent, offsets, via, via_count):
    """Steepest descent of the potential from s toward t over free cells.

    At a local minimum, with `allow_escape`, flood the basin best-first by potential until a
    cell lower than the minimum appears, walk there and keep descending (complete on the
    grid: the target is the unique global minimum). Every `los_every` steps, finish with a
    straight line if the target is in line of sight.

    Returns (cells (M, 3) int64, status) with status 1 = reached, 0 = stuck at a local
    minimum (no escape allowed), 2 = no path (the basin flood exhausted the free space),
    3 = step budget spent.
    """
    nx, ny, nz = grid.shape
    n_offsets = 8 if nz == 1 else 26
    path = np.empty((1024, 3), dtype=np.int64)
    path[0, 0] = sx
    path[0, 1] = sy
    path[0, 2] = sz
    count = 1
    x, y, z = sx, sy, sz
    stamp = visit_stamp[0]
    keys = np.empty(1024, dtype=np.float64)
    items = np.empty(1024, dtype=np.int64)
    steps = 0
    while True:
        if x == tx and y == ty and z == tz:
            return path[:count], 1
        if steps >= max_steps:
            return path[:count], 3
        steps += 1
        if los_every > 0 and steps % los_every == 1:
            if segment_free(grid, x + 0.5, y + 0.5, z + 0.5, tx + 0.5, ty + 0.5, tz + 0.5):
                path, count = _append_cell(path, count, tx, ty, tz)
                return path[:count], 1
        u_here = _potential(clear, x, y, z, tx, ty, tz, k_att, eta, influence, n_goal)
        best = u_here
        bx, by, bz = -1, -1, -1
        for k in range(n_offsets):
            if not move_allowed(grid, x, y, z, k, offsets, via, via_count):
                continue
            xx = x + offsets[k, 0]
            yy = y + offsets[k, 1]
            zz = z + offsets[k, 2]
            u = _potential(clear, xx, yy, zz, tx, ty, tz, k_att, eta, influence, n_goal)
            if u < best:
                best = u
                bx, by, bz = xx, yy, zz
        if bx >= 0:
            path, count = _append_cell(path, count, bx, by, bz)
            x, y, z = bx, by, bz
            continue
        if not allow_escape:
            return path[:count], 0
        # Local minimum: flood the basin best-first until something lower than it.
        stamp += 1
        visit_stamp[0] = stamp
        origin = (x * ny + y) * nz + z
        size = 0
        keys, items, size = _heap_push(keys, items, size, u_here, origin)
        visit_stamp[1 + origin] = stamp
        parent[origin] = -1
        found = -1
        while size > 0:
            u_cell, cell, size = _heap_pop(keys, items, size)
            if u_cell < u_here:
                found = cell
                break
            cz_ = cell % nz
            cy_ = (cell // nz) % ny
            cx_ = cell // (ny * nz)
            for k in range(n_offsets):
                if not move_allowed(grid, cx_, cy_, cz_, k, offsets, via, via_count):
                    continue
                xx = cx_ + offsets[k, 0]
                yy = cy_ + offsets[k, 1]
                zz = cz_ + offsets[k, 2]
                nb = (xx * ny + yy) * nz + zz
                if visit_stamp[1 + nb] == stamp:
                    continue
                visit_stamp[1 + nb] = stamp
                parent[nb] = cell
                u = _potential(clear, xx, yy, zz, tx, ty, tz, k_att, eta, influence, n_goal)
                keys, items, size = _heap_push(keys, items, size, u, nb)
        if found < 0:
            return path[:count], 2
        chain = trace_parents(parent, found)  # from the minimum (excluded) to `found`
        for i in range(1, chain.shape[0]):
            c = chain[i]
            path, count = _append_cell(path, count, c // (ny * nz), (c // nz) % ny, c % nz)
        x = path[count - 1, 0]
        y = path[count - 1, 1]
        z = path[count - 1, 2]
