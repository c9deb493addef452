"""Compiled analytic depth rendering of the world's primitives (axis-aligned boxes, vertical
cylinders, spheres, the ground plane).

Why by hand: Open3D's `RaycastingScene` (Embree) casts ~20 M rays/s on this 2-core
machine, about 4 ms for a 320x240 frame, which caps a simulator streaming 15 frames per
simulated second at ~15x real time before any physics runs. The worlds are made of three
primitive types, so each pixel's ray can be intersected exactly (no tessellation) and
only with the primitives whose projected bounding box covers that pixel, as a rasteriser
would cull them. The Open3D renderer stays available in the SITL camera as the reference,
and a test keeps the two in agreement.

Primitive rows (float64, `PRIM_COLUMNS` wide): kind, then
- box:      min x, y, z, max x, y, z
- cylinder: centre x, y, radius, z bottom, z top
- sphere:   centre x, y, z, radius
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

# numba tries TBB first and warns that this machine's TBB is too old; OpenMP is what it then
# picks, so ask for it directly (set before the first parallel kernel runs).
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

BOX, CYLINDER, SPHERE = 0, 1, 2
PRIM_COLUMNS = 7
_NEAR_Z = 1e-3


@njit(cache=True, inline="always")
def _hit_box(ox, oy, oz, dx, dy, dz, p):
    tmin, tmax = 0.0, math.inf
    for o, d, lo, hi in ((ox, dx, p[1], p[4]), (oy, dy, p[2], p[5]), (oz, dz, p[3], p[6])):
        if d == 0.0:
            if o < lo or o > hi:
                return math.inf
        else:
            t1, t2 = (lo - o) / d, (hi - o) / d
            if t1 > t2:
                t1, t2 = t2, t1
            tmin, tmax = max(tmin, t1), min(tmax, t2)
            if tmin > tmax:
                return math.inf
    return tmin


@njit(cache=True, inline="always")
def _hit_cylinder(ox, oy, oz, dx, dy, dz, p):
    cx, cy, r, z0, z1 = p[1], p[2], p[3], p[4], p[5]
    px, py = ox - cx, oy - cy
    a = dx * dx + dy * dy
    b = 2.0 * (px * dx + py * dy)
    c = px * px + py * py - r * r
    if c <= 0.0 and z0 <= oz <= z1:
        return 0.0
    best = math.inf
    if a > 0.0:
        disc = b * b - 4.0 * a * c
        if disc >= 0.0:
            sq = math.sqrt(disc)
            t = (-b - sq) / (2.0 * a)
            if t <= 0.0:
                t = (-b + sq) / (2.0 * a)
            if t > 0.0:
                z = oz + t * dz
                if z0 <= z <= z1:
                    best = t
    if dz != 0.0:  # the caps
        for zc in (z0, z1):
            t = (zc - oz) / dz
            if 0.0 < t < best:
                qx, qy = px + t * dx, py + t * dy
                if qx * qx + qy * qy <= r * r:
                    best = t
    return best


@njit(cache=True, inline="always")
def _hit_sphere(ox, oy, oz, dx, dy, dz, p):
    px, py, pz, r = ox - p[1], oy - p[2], oz - p[3], p[4]
    a = dx * dx + dy * dy + dz * dz
    b = 2.0 * (px * dx + py * dy + pz * dz)
    c = px * px + py * py + pz * pz - r * r
    if c <= 0.0:
        return 0.0
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return math.inf
    t = (-b - math.sqrt(disc)) / (2.0 * a)
    return t if t > 0.0 else math.inf


@njit(cache=True, parallel=True)
def render_kernel(R, origin, fx, fy, cx, cy, prims, rects, ground, min_range_m, max_range_m, out):
    """Optical depth of every pixel into `out` (H, W) float32; 0 outside [min, max] range.

    R is world-from-camera, `rects[i]` = (u0, u1, v0, v1) the inclusive pixel rectangle
    outside which primitive i cannot appear (u0 > u1 culls it).
    """
    height, width = out.shape
    ox, oy, oz = origin[0], origin[1], origin[2]
    n = prims.shape[0]
    for v in prange(height):
        yv = (v - cy) / fy
        ax = R[0, 1] * yv + R[0, 2]
        ay = R[1, 1] * yv + R[1, 2]
        az = R[2, 1] * yv + R[2, 2]
        row = np.full(width, math.inf)
        if ground:
            for u in range(width):
                xu = (u - cx) / fx
                dz = az + R[2, 0] * xu
                if dz < 0.0 and oz > 0.0:
                    row[u] = -oz / dz
        for i in range(n):
            if v < rects[i, 2] or v > rects[i, 3] or rects[i, 0] > rects[i, 1]:
                continue
            p = prims[i]
            kind = int(p[0])
            for u in range(rects[i, 0], rects[i, 1] + 1):
                xu = (u - cx) / fx
                dx = ax + R[0, 0] * xu
                dy = ay + R[1, 0] * xu
                dz = az + R[2, 0] * xu
                if kind == BOX:
                    t = _hit_box(ox, oy, oz, dx, dy, dz, p)
                elif kind == CYLINDER:
                    t = _hit_cylinder(ox, oy, oz, dx, dy, dz, p)
                else:
                    t = _hit_sphere(ox, oy, oz, dx, dy, dz, p)
                if t < row[u]:
                    row[u] = t
        for u in range(width):
            t = row[u]
            out[v, u] = t if min_range_m <= t <= max_range_m else 0.0


def screen_rects(aabb_min: np.ndarray, aabb_max: np.ndarray, T_world_camera: np.ndarray, fx: float, fy: float,
                 cx: float, cy: float, width: int, height: int, max_range_m: float) -> np.ndarray:
    """(N, 4) int64 inclusive pixel rectangles bounding each AABB's image; u0 > u1 when culled.

    The image of a convex solid in front of the camera lies in the hull of its corners'
    images, so the rectangle of the projected corners is conservative; a box reaching behind
    the near plane gets the whole image.
    """
    n = len(aabb_min)
    corners = np.empty((n, 8, 3))
    for k in range(8):
        corners[:, k] = np.where([(k >> j) & 1 for j in range(3)], aabb_max, aabb_min)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    cam = (corners - t) @ R  # camera-frame coordinates: R^T (p - t)
    z = cam[..., 2]
    rects = np.empty((n, 4), dtype=np.int64)
    rects[:] = (0, width - 1, 0, height - 1)
    in_front = z.min(axis=1) > _NEAR_Z
    with np.errstate(divide="ignore", invalid="ignore"):
        u = fx * cam[..., 0] / z + cx
        v = fy * cam[..., 1] / z + cy
    f = in_front
    rects[f, 0] = np.clip(np.floor(u[f].min(axis=1)), 0, width).astype(np.int64)
    rects[f, 1] = np.clip(np.ceil(u[f].max(axis=1)), -1, width - 1).astype(np.int64)
    rects[f, 2] = np.clip(np.floor(v[f].min(axis=1)), 0, height).astype(np.int64)
    rects[f, 3] = np.clip(np.ceil(v[f].max(axis=1)), -1, height - 1).astype(np.int64)
    culled = (z.max(axis=1) <= 0.0) | (z.min(axis=1) > max_range_m) | (rects[:, 2] > rects[:, 3])
    rects[culled, 0], rects[culled, 1] = 1, 0
    return rects


def pack_primitives(shapes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kernel rows and AABBs (min, max) for boxes, vertical cylinders and spheres."""
    from mapping.world import Box, Cylinder, Sphere

    prims = np.zeros((len(shapes), PRIM_COLUMNS))
    lo = np.empty((len(shapes), 3))
    hi = np.empty((len(shapes), 3))
    for i, s in enumerate(shapes):
        if isinstance(s, Box):
            prims[i] = (BOX, *s.min, *s.max)
            lo[i], hi[i] = s.min, s.max
        elif isinstance(s, Cylinder):
            z0, z1 = s.z if s.z is not None else (-1e6, 1e6)
            prims[i, :6] = (CYLINDER, s.center[0], s.center[1], s.radius, z0, z1)
            lo[i] = (s.center[0] - s.radius, s.center[1] - s.radius, z0)
            hi[i] = (s.center[0] + s.radius, s.center[1] + s.radius, z1)
        elif isinstance(s, Sphere):
            prims[i, :5] = (SPHERE, *s.center, s.radius)
            lo[i], hi[i] = s.center - s.radius, s.center + s.radius
        else:
            raise TypeError(f"cannot render {type(s).__name__}")
    return prims, lo, hi


def render(prims, lo, hi, T_world_camera, fx, fy, cx, cy, width, height, min_range_m, max_range_m,
           ground=True, out=None) -> np.ndarray:
    """(H, W) float32 optical depth of packed primitives seen from `T_world_camera`."""
    if out is None:
        out = np.empty((height, width), dtype=np.float32)
    T = np.ascontiguousarray(T_world_camera, dtype=np.float64)
    rects = screen_rects(lo, hi, T, fx, fy, cx, cy, width, height, max_range_m) if len(prims) \
        else np.empty((0, 4), dtype=np.int64)
    render_kernel(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]), float(fx), float(fy),
                  float(cx), float(cy), prims, rects, bool(ground), float(min_range_m), float(max_range_m), out)
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel with one tiny frame of each primitive."""
    from mapping.world import Box, Cylinder, Sphere

    shapes = [Box(np.array([1.0, -1, 0]), np.array([2.0, 1, 1])), Cylinder(np.array([3.0, 0]), 0.5, (0.0, 2.0)),
              Sphere(np.array([4.0, 1, 1]), 0.5)]
    T = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1], [0, 0, 0, 1]])  # looking along +x
    render(*pack_primitives(shapes), T, 4.0, 4.0, 3.5, 2.5, 8, 6, 0.1, 10.0)
