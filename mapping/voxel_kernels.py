"""Compiled loops of the voxel map: binning points into voxels and integrating rays.

Written by hand (numba) because Open3D has no occupancy map with free-space clearing, and
a per-ray Python loop would be hundreds of times too slow. Both kernels touch only the
voxels a frame sees, using a per-voxel stamp instead of clearing arrays every frame.
Coordinates are in cell units: a point `p` in metres is `(p - origin) / resolution`.

The kernels release the GIL (`nogil`): the companion runs them in worker threads beside
its setpoint stream, which must not wait for them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def split_depth(depth, ray_len, max_range):
    """One pass over a depth image: (depth with only in-range returns, flat indices of
    returns beyond `max_range`, count of no-return pixels, count of +inf pixels).

    No return is 0 or NaN (or negative); range is depth times the pixel ray's length.
    """
    h, w = depth.shape
    near = np.empty((h, w), dtype=np.float32)
    far = np.empty(h * w, dtype=np.int64)
    n_far = 0
    no_return = 0
    infinite = 0
    for i in range(h):
        for j in range(w):
            d = depth[i, j]
            if not (d > 0.0):  # NaN, 0, negative
                near[i, j] = 0.0
                no_return += 1
            elif d == np.inf:
                near[i, j] = 0.0
                infinite += 1
            elif d * ray_len[i, j] > max_range:
                near[i, j] = 0.0
                far[n_far] = i * w + j
                n_far += 1
            else:
                near[i, j] = d
    return near, far[:n_far], no_return, infinite


@njit(cache=True, nogil=True)
def denoise_depth(depth, radius, rel_tol, min_support):
    """Edge-preserving smoothing and speckle removal of a depth image (0 = no return).

    Each return becomes the mean of the returns in its (2r+1)^2 window whose depth is
    within `rel_tol` of its own (so edges and other surfaces are left out); a return with
    fewer than `min_support` such neighbours (itself excluded) is dropped as speckle.
    Returns (filtered image, number of speckle pixels dropped).
    """
    h, w = depth.shape
    out = np.zeros((h, w), dtype=np.float32)
    dropped = 0
    for i in range(h):
        i0 = max(i - radius, 0)
        i1 = min(i + radius + 1, h)
        for j in range(w):
            d0 = depth[i, j]
            if d0 <= 0.0:
                continue
            tol = rel_tol * d0
            total = 0.0
            n = 0
            for a in range(i0, i1):
                for b in range(max(j - radius, 0), min(j + radius + 1, w)):
                    d = depth[a, b]
                    if d > 0.0 and abs(d - d0) <= tol:
                        total += d
                        n += 1
            if n - 1 < min_support:
                dropped += 1
                continue
            out[i, j] = total / n
    return out, dropped


@njit(cache=True, nogil=True)
def bin_points(points, map_origin, resolution, shape, stamp, mark, slot):
    """Group a frame's returns by voxel.

    `points` (N, 3) are in metres. Returns (hit voxel ids, point counts, centroids in cell
    units, indices of the points outside the map). `stamp`/`slot` are per-voxel scratch
    arrays: a voxel belongs to this call when its stamp equals `mark`, and `slot` is its
    output row.
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    n = points.shape[0]
    voxels = np.empty(n, dtype=np.int64)
    counts = np.zeros(n, dtype=np.int32)
    sums = np.zeros((n, 3), dtype=np.float64)
    outside = np.empty(n, dtype=np.int64)
    inv = 1.0 / resolution
    m = 0
    k = 0
    for i in range(n):
        cx = (points[i, 0] - map_origin[0]) * inv
        cy = (points[i, 1] - map_origin[1]) * inv
        cz = (points[i, 2] - map_origin[2]) * inv
        if not (cx >= 0 and cy >= 0 and cz >= 0 and cx < nx and cy < ny and cz < nz):
            outside[k] = i
            k += 1
            continue
        v = (int(cx) * ny + int(cy)) * nz + int(cz)
        if stamp[v] != mark:
            stamp[v] = mark
            slot[v] = m
            voxels[m] = v
            m += 1
        j = slot[v]
        counts[j] += 1
        sums[j, 0] += cx
        sums[j, 1] += cy
        sums[j, 2] += cz
    centroids = sums[:m] / counts[:m].reshape(-1, 1).astype(np.float64)
    return voxels[:m], counts[:m], centroids, outside[:k]


@njit(cache=True, nogil=True)
def clear_ends(points, map_origin, resolution, sensor, shape, clear_stamp, clear_mark):
    """Clearing end points (cell units) for rays to `points` (metres) that count as free
    all the way (returns beyond range or outside the map): cut at the map's edge, one per
    end voxel. `sensor` is in cell units."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    n = points.shape[0]
    ends = np.empty((n, 3), dtype=np.float64)
    e = np.empty(3, dtype=np.float64)
    inv = 1.0 / resolution
    k = 0
    for i in range(n):
        for a in range(3):
            e[a] = (points[i, a] - map_origin[a]) * inv
        t0, t1 = _clip(sensor, e, shape)
        if t0 > t1 or t1 <= 0.0:
            continue
        t = min(t1, 1.0) * (1.0 - 1e-9) if t1 < 1.0 else 1.0
        x = sensor[0] + (e[0] - sensor[0]) * t
        y = sensor[1] + (e[1] - sensor[1]) * t
        z = sensor[2] + (e[2] - sensor[2]) * t
        if not (x >= 0 and y >= 0 and z >= 0 and x < nx and y < ny and z < nz):
            continue
        v = (int(x) * ny + int(y)) * nz + int(z)
        if clear_stamp[v] != clear_mark:
            clear_stamp[v] = clear_mark
            ends[k, 0] = x
            ends[k, 1] = y
            ends[k, 2] = z
            k += 1
    return ends[:k]


@njit(cache=True, nogil=True)
def _clip(o, e, shape):
    """Parameter interval [t0, t1] of the segment o->e inside the box [0, shape]; t0 > t1 if none."""
    t0 = 0.0
    t1 = 1.0
    for a in range(3):
        d = e[a] - o[a]
        if d == 0.0:
            if o[a] < 0.0 or o[a] >= shape[a]:
                return 1.0, 0.0
            continue
        ta = (0.0 - o[a]) / d
        tb = (shape[a] - o[a]) / d
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    return t0, t1


@njit(cache=True, nogil=True)
def _walk_miss(logodds, stamp, hit_mark, miss_mark, l_miss, l_min, o, e, include_end, shape):
    """Lower the log-odds of every voxel the ray o->e crosses (once per frame)."""
    t0, t1 = _clip(o, e, shape)
    if t0 > t1:
        return 0
    nx, ny, nz = shape[0], shape[1], shape[2]
    d0 = e[0] - o[0]
    d1 = e[1] - o[1]
    d2 = e[2] - o[2]
    # start a hair inside the clipped interval so floor() lands in the grid
    eps = 1e-9
    sx = o[0] + d0 * (t0 + eps)
    sy = o[1] + d1 * (t0 + eps)
    sz = o[2] + d2 * (t0 + eps)
    ix = min(max(int(math.floor(sx)), 0), nx - 1)
    iy = min(max(int(math.floor(sy)), 0), ny - 1)
    iz = min(max(int(math.floor(sz)), 0), nz - 1)
    end_inside = t1 >= 1.0
    ex = int(math.floor(e[0]))
    ey = int(math.floor(e[1]))
    ez = int(math.floor(e[2]))
    stx = 1 if d0 > 0 else -1
    sty = 1 if d1 > 0 else -1
    stz = 1 if d2 > 0 else -1
    inf = np.inf
    tmx = ((ix + (1 if d0 > 0 else 0)) - o[0]) / d0 if d0 != 0.0 else inf
    tmy = ((iy + (1 if d1 > 0 else 0)) - o[1]) / d1 if d1 != 0.0 else inf
    tmz = ((iz + (1 if d2 > 0 else 0)) - o[2]) / d2 if d2 != 0.0 else inf
    tdx = abs(1.0 / d0) if d0 != 0.0 else inf
    tdy = abs(1.0 / d1) if d1 != 0.0 else inf
    tdz = abs(1.0 / d2) if d2 != 0.0 else inf
    updated = 0
    while True:
        at_end = end_inside and ix == ex and iy == ey and iz == ez
        if at_end and not include_end:
            break
        v = (ix * ny + iy) * nz + iz
        s = stamp[v]
        if s != hit_mark and s != miss_mark:
            stamp[v] = miss_mark
            lv = logodds[v] + l_miss
            logodds[v] = lv if lv > l_min else l_min
            updated += 1
        if at_end:
            break
        t = min(tmx, tmy, tmz)
        if t >= t1:
            break
        if tmx <= tmy and tmx <= tmz:
            ix += stx
            tmx += tdx
        elif tmy <= tmz:
            iy += sty
            tmy += tdy
        else:
            iz += stz
            tmz += tdz
        if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
            break
    return updated


@njit(cache=True, nogil=True)
def integrate(logodds, stamp, hit_mark, miss_mark, shape, origin, hit_voxels, hit_ends, clear_ends, edge_ends,
              l_hit, l_miss, l_min, l_max):
    """One frame: raise every hit voxel once, then lower every voxel rays cross once.

    Hits take precedence over misses within a frame (as in OctoMap). Rays run from
    `origin` to each hit centroid (its voxel excluded) and to each clearing end point
    (max range; included) and to each edge end (where a return outside the map left it;
    excluded). Returns the number of voxels lowered.
    """
    for i in range(hit_voxels.shape[0]):
        v = hit_voxels[i]
        stamp[v] = hit_mark
        lv = logodds[v] + l_hit
        logodds[v] = lv if lv < l_max else l_max
    lowered = 0
    for i in range(hit_ends.shape[0]):
        lowered += _walk_miss(logodds, stamp, hit_mark, miss_mark, l_miss, l_min,
                              origin, hit_ends[i], False, shape)
    for i in range(clear_ends.shape[0]):
        lowered += _walk_miss(logodds, stamp, hit_mark, miss_mark, l_miss, l_min,
                              origin, clear_ends[i], True, shape)
    for i in range(edge_ends.shape[0]):
        lowered += _walk_miss(logodds, stamp, hit_mark, miss_mark, l_miss, l_min,
                              origin, edge_ends[i], False, shape)
    return lowered
