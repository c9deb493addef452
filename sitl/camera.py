"""The onboard depth camera: ray casting of the world, noise, outliers, detections.

Two renderers give the same image. `analytic` (the default) intersects each pixel's ray
exactly with the world's primitives in compiled code (`mapping.render_kernels`), about 1 ms
a frame; `open3d` puts the static solids and the ground into an Open3D `RaycastingScene`
(Embree) once, about 4-8 ms a frame on two cores, and is the reference the analytic one is
tested against. Moving obstacles, which a static Embree scene cannot move, always go
through the analytic kernel and the nearer hit wins. Defaults are a RealSense D435's:
87 x 58 deg, 0.3-8 m, depth noise growing with the square of the range, a few outlier pixels.
"""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d

from mapping import render_kernels
from mapping.depth import Intrinsics
from mapping.sensor_wire import Detection, Detections, DepthFrame
from mapping.world import Box, Cylinder, Sphere, World
from sitl.vehicle import VehicleState

# The optical frame (x right, y down, z forward) in the body's FLU frame.
R_BODY_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def body_rotation(state: VehicleState) -> np.ndarray:
    """World-from-body rotation for FLU body axes and ENU world axes (yaw, then pitch, then roll)."""
    cr, sr = math.cos(state.roll_rad), math.sin(state.roll_rad)
    cp, sp = math.cos(state.pitch_rad), math.sin(state.pitch_rad)
    cy, sy = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def _mesh(obstacle) -> o3d.geometry.TriangleMesh:
    if isinstance(obstacle, Box):
        size = np.maximum(obstacle.max - obstacle.min, 1e-3)
        mesh = o3d.geometry.TriangleMesh.create_box(*size)
        mesh.translate(obstacle.min)
    elif isinstance(obstacle, Cylinder):
        z0, z1 = obstacle.z
        mesh = o3d.geometry.TriangleMesh.create_cylinder(obstacle.radius, max(z1 - z0, 1e-3), resolution=48)
        mesh.translate([obstacle.center[0], obstacle.center[1], (z0 + z1) / 2])
    elif isinstance(obstacle, Sphere):
        mesh = o3d.geometry.TriangleMesh.create_sphere(obstacle.radius, resolution=24)
        mesh.translate(obstacle.center)
    else:
        raise TypeError(type(obstacle).__name__)
    return mesh


RENDERERS = ("analytic", "open3d")


class DepthCamera:
    def __init__(self, world: World, size=(320, 240), hfov_deg=87.0, vfov_deg=58.0, min_range_m=0.3,
                 max_range_m=8.0, outlier_share=0.005, noise=(0.005, 0.001), rng=None, threads=0,
                 mount_m=(0.1, 0.0, 0.05), renderer: str = "analytic"):
        if renderer not in RENDERERS:
            raise ValueError(f"unknown renderer {renderer!r}; choose one of {', '.join(RENDERERS)}")
        self.world = world
        self.width, self.height = size
        fx = (self.width / 2) / math.tan(math.radians(hfov_deg) / 2)
        fy = (self.height / 2) / math.tan(math.radians(vfov_deg) / 2)
        self.K = Intrinsics(fx, fy, (self.width - 1) / 2, (self.height - 1) / 2)
        self.min_range_m, self.max_range_m = min_range_m, max_range_m
        self.outlier_share = outlier_share
        self.noise = noise  # sigma = a * z + b * z^2
        self.rng = rng or np.random.default_rng(0)
        self.threads = threads
        self.mount_m = np.asarray(mount_m, dtype=float)  # camera position in the body frame (FLU)
        self.renderer = renderer
        # Depth noise comes from a bank of standard normals at a random offset per frame:
        # a fresh 320x240 draw costs ~0.7 ms, as much as rendering the frame.
        self._noise_bank = self.rng.standard_normal(8 * self.width * self.height, dtype=np.float32)
        self._static = render_kernels.pack_primitives(world.obstacles)
        self._out = np.empty((self.height, self.width), dtype=np.float32)
        render_kernels.warm_up()  # load the compiled kernel now, not in the first frame of a flight
        self.scene = None
        if renderer == "open3d":
            self.scene = o3d.t.geometry.RaycastingScene()
            for obstacle in world.obstacles:
                self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_mesh(obstacle)))
            span = world.bounds_max - world.bounds_min
            ground = o3d.geometry.TriangleMesh.create_box(span[0] + 200, span[1] + 200, 0.01)
            ground.translate([world.bounds_min[0] - 100, world.bounds_min[1] - 100, -0.01])
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(ground))
            self._rays_cam = self.K.rays(self.width, self.height).reshape(-1, 3).astype(np.float32)
            self._ray_buf = np.empty((len(self._rays_cam), 6), dtype=np.float32)  # origin | direction

    def pose(self, state: VehicleState) -> np.ndarray:
        R = body_rotation(state)
        T = np.eye(4)
        T[:3, :3] = R @ R_BODY_CAMERA
        T[:3, 3] = state.position_m + R @ self.mount_m
        return T

    def render(self, T: np.ndarray, time_s: float) -> np.ndarray:
        """Exact optical-axis depth (0 where nothing is within range), before sensor effects."""
        K = self.K
        if self.renderer == "analytic":
            prims, lo, hi = self._frame_primitives(time_s)
            return render_kernels.render(prims, lo, hi, T, K.fx, K.fy, K.cx, K.cy, self.width, self.height,
                                         self.min_range_m, self.max_range_m, ground=True, out=self._out).copy()
        buf = self._ray_buf
        buf[:, :3] = T[:3, 3]
        np.matmul(self._rays_cam, T[:3, :3].T.astype(np.float32), out=buf[:, 3:])  # z = 1 in the camera: t is depth
        t = self.scene.cast_rays(o3d.core.Tensor.from_numpy(buf), nthreads=self.threads)["t_hit"].numpy()
        t = t.reshape(self.height, self.width)
        if self.world.dynamic_obstacles:
            moving = render_kernels.pack_primitives(self._moving_shapes(time_s))
            t_moving = render_kernels.render(*moving, T, K.fx, K.fy, K.cx, K.cy, self.width, self.height,
                                             0.0, np.inf, ground=False)
            t = np.where((t_moving > 0) & (t_moving < t), t_moving, t)
        return np.where((t >= self.min_range_m) & (t <= self.max_range_m), t, np.float32(0)).astype(np.float32)

    def _moving_shapes(self, time_s: float) -> list:
        w = self.world
        return [dyn.shape_at(time_s, w.bounds_min, w.bounds_max) for dyn in w.dynamic_obstacles]

    def _frame_primitives(self, time_s: float):
        if not self.world.dynamic_obstacles:
            return self._static
        moving = render_kernels.pack_primitives(self._moving_shapes(time_s))
        return tuple(np.concatenate([a, b]) for a, b in zip(self._static, moving))

    def capture(self, state: VehicleState, time_s: float) -> tuple[DepthFrame, Detections]:
        T = self.pose(state)
        depth = self.render(T, time_s)
        valid = depth > 0
        a, b = self.noise
        offset = self.rng.integers(0, len(self._noise_bank) - depth.size + 1)
        unit = self._noise_bank[offset:offset + depth.size].reshape(depth.shape)
        noisy = depth + unit * (a * depth + b * depth * depth)
        n_out = self.rng.binomial(depth.size, self.outlier_share)
        where = self.rng.integers(0, depth.size, n_out)
        noisy.ravel()[where] = self.rng.uniform(self.min_range_m, self.max_range_m, n_out)
        outliers = np.zeros(depth.shape, dtype=bool)
        outliers.ravel()[where] = True
        outliers &= valid
        noisy = np.where(valid, np.clip(noisy, self.min_range_m, self.max_range_m), np.float32(0)).astype(np.float32)
        frame = DepthFrame(time_s, noisy, (self.K.fx, self.K.fy, self.K.cx, self.K.cy), T,
                           self.min_range_m, self.max_range_m)
        return frame, Detections(time_s, tuple(self.detections(T, time_s)))

    def detections(self, T: np.ndarray, time_s: float) -> list[Detection]:
        out = []
        R, o = T[:3, :3], T[:3, 3]
        for dyn in self.world.dynamic_obstacles:
            p = dyn.position_at(time_s, self.world.bounds_min, self.world.bounds_max)
            p3 = p if len(p) == 3 else np.append(p, o[2])
            c = R.T @ (p3 - o)
            if not (self.min_range_m <= c[2] <= self.max_range_m):
                continue
            u = self.K.fx * c[0] / c[2] + self.K.cx
            v = self.K.fy * c[1] / c[2] + self.K.cy
            if 0 <= u < self.width and 0 <= v < self.height:
                ident = dyn.id if isinstance(dyn.id, int) else abs(hash(dyn.id)) % (2**31)
                out.append(Detection(ident, p3, dyn.shape.radius))
        return out
