"""Pinhole depth cameras: back-projection of depth frames and exact rendering from worlds.

Frames follow Open3D / OpenCV: the optical frame has x right, y down, z forward; pixel
(u, v) = (column, row) sees the ray ((u - cx) / fx, (v - cy) / fy, 1); a depth image
holds z (metres along the optical axis), 0 or NaN where there is no return.
`T_world_camera` is the 4x4 pose of the optical frame in the world's ENU frame.

`render_depth` ray-casts a world's solids analytically (compiled, `mapping.render_kernels`):
it is what the SITL's depth camera and the mapping benchmark see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapping.world import World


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


def render_depth(world: World, intrinsics, T_world_camera, width: int, height: int,
                 max_range_m: float = 10.0, time_s: float | None = None, ground: bool = True) -> np.ndarray:
    """Exact (H, W) float32 depth image of a 3D world's solids (and the ground plane z = 0).

    Pixels that see nothing within `max_range_m` are 0. With `time_s`, the world's moving
    obstacles are drawn where they are at that time.
    """
    from mapping import render_kernels

    if world.dims != 3:
        raise ValueError("depth images need a 3D world")
    K = Intrinsics.parse(intrinsics)
    T = check_pose(T_world_camera)
    shapes = list(world.obstacles)
    if time_s is not None:
        shapes += [dyn.shape_at(time_s, world.bounds_min, world.bounds_max) for dyn in world.dynamic_obstacles]
    prims, lo, hi = render_kernels.pack_primitives(shapes)
    return render_kernels.render(prims, lo, hi, T, K.fx, K.fy, K.cx, K.cy, width, height, 0.0, max_range_m, ground)
