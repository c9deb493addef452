"""Pinhole depth cameras: back-projection of depth frames and exact rendering from worlds.

Frames follow Open3D / OpenCV: the optical frame has x right, y down, z forward; pixel
(u, v) = (column, row) sees the ray ((u - cx) / fx, (v - cy) / fy, 1); a depth image
holds z (metres along the optical axis), 0 or NaN where there is no return.
`T_world_camera` is the 4x4 pose of the optical frame in the world's ENU frame.

`render_depth` ray-casts a world's solids analytically (no rasteriser, no GPU): it is
what the SITL's depth camera and the mapping benchmark see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapping.world import Box, Cylinder, Sphere, World


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def parse(cls, value) -> "Intrinsics":
        """From (fx, fy, cx, cy); raises ValueError unless focal lengths are positive and all finite."""
        if isinstance(value, Intrinsics):
            return value
        try:
            fx, fy, cx, cy = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"intrinsics must be (fx, fy, cx, cy), got {value!r}") from None
        if not all(np.isfinite([fx, fy, cx, cy])):
            raise ValueError(f"intrinsics must be finite, got {(fx, fy, cx, cy)}")
        if fx <= 0 or fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={fx}, fy={fy}")
        return cls(fx, fy, cx, cy)

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, principal point at the centre, horizontal field of view `hfov_deg`."""
        f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        return cls(f, f, (width - 1) / 2, (height - 1) / 2)

    def rays(self, width: int, height: int) -> np.ndarray:
        """(H, W, 3) camera-frame rays with z = 1, so depth * ray is the 3D point."""
        u = (np.arange(width) - self.cx) / self.fx
        v = (np.arange(height) - self.cy) / self.fy
        rays = np.empty((height, width, 3))
        rays[..., 0] = u[None, :]
        rays[..., 1] = v[:, None]
        rays[..., 2] = 1.0
        return rays


def check_pose(T_world_camera) -> np.ndarray:
    """A 4x4 rigid transform as float array; raises ValueError on anything else."""
    T = np.asarray(T_world_camera, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_camera must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("T_world_camera has non-finite entries")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise ValueError(f"T_world_camera's last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError("T_world_camera's rotation is not a rotation (orthonormal, det +1)")
    return T


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera for a camera at `eye` whose optical axis points at `target` (ENU up)."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight up or down
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def back_project(depth_m: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray,
                 rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World points of every pixel with a positive finite depth, and that pixel mask."""
    h, w = depth_m.shape
    rays = intrinsics.rays(w, h) if rays is None else rays
    valid = np.isfinite(depth_m) & (depth_m > 0)
    pts_cam = rays[valid] * depth_m[valid][:, None]
    return pts_cam @ T_world_camera[:3, :3].T + T_world_camera[:3, 3], valid


# --- rendering -------------------------------------------------------------------------


def _hit_box(o, d, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    t1 = np.where(np.isnan(t1), -np.inf, t1)
    t2 = np.where(np.isnan(t2), np.inf, t2)
    tmin = np.minimum(t1, t2).max(axis=1)
    tmax = np.maximum(t1, t2).min(axis=1)
    hit = (tmax >= np.maximum(tmin, 0.0))
    t = np.where(tmin > 0, tmin, 0.0)
    return np.where(hit, t, np.inf)


def _hit_sphere(o, d, c, r):
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * np.einsum("ij,ij->i", oc, d)
    cc = np.einsum("ij,ij->i", oc, oc) - r * r
    disc = b * b - 4 * a * cc
    sq = np.sqrt(np.maximum(disc, 0))
    t0 = (-b - sq) / (2 * a)
    t1 = (-b + sq) / (2 * a)
    t = np.where(t0 > 0, t0, np.where(t1 > 0, 0.0, np.inf))
    return np.where(disc >= 0, t, np.inf)


def _hit_cylinder(o, d, c, r, z0, z1):
    oxy = o[:, :2] - c
    dxy = d[:, :2]
    a = np.einsum("ij,ij->i", dxy, dxy)
    b = 2 * np.einsum("ij,ij->i", oxy, dxy)
    cc = np.einsum("ij,ij->i", oxy, oxy) - r * r
    best = np.full(len(o), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4 * a * cc
        sq = np.sqrt(np.maximum(disc, 0))
        for t in ((-b - sq) / (2 * a), (-b + sq) / (2 * a)):
            z = o[:, 2] + t * d[:, 2]
            ok = (disc >= 0) & (a > 0) & (t > 0) & (z >= z0) & (z <= z1)
            best = np.where(ok & (t < best), t, best)
        for zc in (z0, z1):
            t = (zc - o[:, 2]) / d[:, 2]
            p = o[:, :2] + t[:, None] * dxy - c
            ok = (t > 0) & (np.einsum("ij,ij->i", p, p) <= r * r)
            best = np.where(ok & (t < best), t, best)
    inside = (cc <= 0) & (o[:, 2] >= z0) & (o[:, 2] <= z1)
    return np.where(inside, 0.0, best)


def _hit(shape, o, d):
    if isinstance(shape, Box):
        return _hit_box(o, d, shape.min, shape.max)
    if isinstance(shape, Sphere):
        return _hit_sphere(o, d, shape.center, shape.radius)
    if isinstance(shape, Cylinder):
        z0, z1 = shape.z if shape.z is not None else (-np.inf, np.inf)
        return _hit_cylinder(o, d, shape.center, shape.radius, z0, z1)
    raise TypeError(f"cannot render {type(shape).__name__}")


def render_depth(world: World, intrinsics, T_world_camera, width: int, height: int,
                 max_range_m: float = 10.0, time_s: float | None = None, ground: bool = True) -> np.ndarray:
    """Exact depth image of a 3D world's solids (and the ground plane z = 0 when `ground`).

    Pixels that see nothing within `max_range_m` are 0. With `time_s`, the world's moving
    obstacles are drawn where they are at that time.
    """
    if world.dims != 3:
        raise ValueError("depth images need a 3D world")
    K = Intrinsics.parse(intrinsics)
    T = check_pose(T_world_camera)
    rays_cam = K.rays(width, height).reshape(-1, 3)
    d = rays_cam @ T[:3, :3].T  # world directions, scaled so that t is the optical depth
    o = np.broadcast_to(T[:3, 3], d.shape)
    t = np.full(len(d), np.inf)
    shapes = list(world.obstacles)
    if time_s is not None:
        shapes += [dyn.shape_at(time_s, world.bounds_min, world.bounds_max) for dyn in world.dynamic_obstacles]
    for shape in shapes:
        t = np.minimum(t, _hit(shape, o, d))
    if ground:
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = np.where(d[:, 2] < 0, -o[:, 2] / d[:, 2], np.inf)
        t = np.minimum(t, np.where(tg > 0, tg, np.inf))
    t = np.where(t <= max_range_m, t, 0.0)
    return t.reshape(height, width)
