"""Load and validate `trilha-world/1` files (see docs/world-format.md).

A world is ground truth in the local ENU frame (metres, z up). Loading checks every
field and raises one `WorldError` naming the file and the field's path, so a user
with a malformed file gets a sentence, not a traceback.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

WORLD_FORMAT = "trilha-world/1"
OBSTACLE_TYPES = ("box", "cylinder", "sphere")
MOTIONS = ("linear", "bounce")
TOP_LEVEL_KEYS = ("format", "name", "description", "source", "dims", "bounds", "resolution",
                  "robot_radius", "start", "goal", "obstacles", "dynamic_obstacles")
OBSTACLE_KEYS = {
    "box": ("type", "min", "max", "tag"),
    "cylinder": ("type", "center", "radius", "z", "tag"),
    "sphere": ("type", "center", "radius", "tag"),
}
DYNAMIC_KEYS = ("id", "type", "radius", "position", "velocity", "start_time", "motion", "z", "tag")


class WorldError(ValueError):
    """A world file is malformed. The message names the file and the field."""

    def __init__(self, source: str, field_path: str, problem: str):
        self.source = source
        self.field_path = field_path
        self.problem = problem
        where = f"{source}: {field_path}" if field_path else source
        super().__init__(f"{where}: {problem}")


def _box_distance(d: np.ndarray) -> np.ndarray:
    """Signed distance from per-axis excesses `d` (positive outside a slab, last axis)."""
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(d.max(axis=-1), 0.0)
    return outside + inside


@dataclass(frozen=True)
class Box:
    min: np.ndarray
    max: np.ndarray
    tag: str = ""
    type: str = "box"

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        return self.min, self.max

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance from each point to the box surface (negative inside)."""
        return _box_distance(np.maximum(self.min - points, points - self.max))


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder (a disc in 2D worlds): centre (x, y), radius, z = (bottom, top)."""

    center: np.ndarray
    radius: float
    z: tuple[float, float] | None
    tag: str = ""
    type: str = "cylinder"

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        lo = self.center - self.radius
        hi = self.center + self.radius
        if self.z is None:
            return lo, hi
        return np.append(lo, self.z[0]), np.append(hi, self.z[1])

    def distance(self, points: np.ndarray) -> np.ndarray:
        radial = np.linalg.norm(points[..., :2] - self.center, axis=-1) - self.radius
        if self.z is None:
            return radial
        z = points[..., 2]
        axial = np.maximum(self.z[0] - z, z - self.z[1])
        return _box_distance(np.stack([radial, axial], axis=-1))


@dataclass(frozen=True)
class Sphere:
    center: np.ndarray
    radius: float
    tag: str = ""
    type: str = "sphere"

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        return self.center - self.radius, self.center + self.radius

    def distance(self, points: np.ndarray) -> np.ndarray:
        return np.linalg.norm(points - self.center, axis=-1) - self.radius


Obstacle = Box | Cylinder | Sphere


@dataclass(frozen=True)
class DynamicObstacle:
    """A solid moving at constant velocity from `position` at `start_time_s`."""

    id: int | str
    shape: Cylinder | Sphere
    velocity_m_s: np.ndarray
    start_time_s: float
    motion: str
    position_m: np.ndarray  # at start_time_s, with as many coordinates as the world has dims

    def position_at(self, time_s: float, bounds_min: np.ndarray, bounds_max: np.ndarray) -> np.ndarray:
        """Centre at `time_s` (it waits at its start position until `start_time_s`).

        `linear` keeps going; `bounce` reflects off the bounds, its radius kept inside.
        """
        dt = max(time_s - self.start_time_s, 0.0)
        p = self.position_m + self.velocity_m_s * dt
        if self.motion != "bounce":
            return p
        lo = np.asarray(bounds_min, dtype=float)[: len(p)] + self.shape.radius
        hi = np.asarray(bounds_max, dtype=float)[: len(p)] - self.shape.radius
        span = np.maximum(hi - lo, 1e-12)
        # a triangle wave between lo and hi
        phase = np.mod(p - lo, 2 * span)
        return lo + np.where(phase <= span, phase, 2 * span - phase)

    def shape_at(self, time_s: float, bounds_min: np.ndarray, bounds_max: np.ndarray) -> Cylinder | Sphere:
        p = self.position_at(time_s, bounds_min, bounds_max)
        if isinstance(self.shape, Sphere):
            return Sphere(p, self.shape.radius, self.shape.tag)
        return Cylinder(p[:2], self.shape.radius, self.shape.z, self.shape.tag)


@dataclass(frozen=True)
class World:
    name: str
    dims: int
    bounds_min: np.ndarray
    bounds_max: np.ndarray
    resolution_m: float
    robot_radius_m: float
    start: np.ndarray
    goal: np.ndarray
    obstacles: tuple[Obstacle, ...]
    dynamic_obstacles: tuple[DynamicObstacle, ...] = ()
    description: str = ""
    source: str = ""
    path: str = field(default="", compare=False)

    def ground_below_start(self) -> np.ndarray:
        """Where a vehicle stands before it flies this world: the ground (z = 0) under the start;
        the local origin of an autopilot that booted there."""
        return np.array([float(self.start[0]), float(self.start[1]), 0.0])

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point to the nearest static obstacle surface (negative inside).

        `points` is (N, dims) or (dims,). Worlds with no obstacles return +inf.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        best = np.full(pts.shape[0], np.inf)
        for obstacle in self.obstacles:
            np.minimum(best, obstacle.distance(pts), out=best)
        return best

    def collides(self, points: np.ndarray, radius_m: float | None = None) -> np.ndarray:
        """True where a point is inside an obstacle grown by the robot radius (boundary included)."""
        radius = self.robot_radius_m if radius_m is None else radius_m
        return self.clearance(points) <= radius

    def in_bounds(self, points: np.ndarray) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all((pts >= self.bounds_min) & (pts <= self.bounds_max), axis=-1)


def load_world(path: str | Path) -> World:
    """Read and validate a world file; raises `WorldError` on anything malformed."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise WorldError(source, "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise WorldError(source, "", f"cannot be read ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise WorldError(source, "", f"is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    return parse_world(data, source=source)


def parse_world(data: Any, source: str = "<world>") -> World:
    """Validate a decoded JSON object as a `trilha-world/1` world."""
    v = _Validator(source)
    if not isinstance(data, dict):
        v.fail("", "the top level must be a JSON object")
    v.known_keys(data, TOP_LEVEL_KEYS, "")
    fmt = data.get("format")
    if fmt != WORLD_FORMAT:
        v.fail("format", f"must be {WORLD_FORMAT!r}, got {fmt!r}")
    dims = data.get("dims")
    if dims not in (2, 3) or isinstance(dims, bool):
        v.fail("dims", f"must be 2 or 3, got {dims!r}")

    bounds = v.require(data, "bounds", dict)
    v.known_keys(bounds, ("min", "max"), "bounds")
    bmin = v.point(bounds, "min", dims, "bounds.min")
    bmax = v.point(bounds, "max", dims, "bounds.max")
    if np.any(bmin >= bmax):
        v.fail("bounds", f"min {bmin.tolist()} must be below max {bmax.tolist()} on every axis")

    resolution = v.positive(data, "resolution")
    robot_radius = v.non_negative(data, "robot_radius")
    start = v.point(data, "start", dims, "start")
    goal = v.point(data, "goal", dims, "goal")

    raw_obstacles = data.get("obstacles", [])
    if not isinstance(raw_obstacles, list):
        v.fail("obstacles", "must be a list")
    obstacles = tuple(v.obstacle(o, dims, f"obstacles[{i}]") for i, o in enumerate(raw_obstacles))

    raw_dynamic = data.get("dynamic_obstacles", [])
    if not isinstance(raw_dynamic, list):
        v.fail("dynamic_obstacles", "must be a list")
    dynamic = tuple(v.dynamic(o, dims, f"dynamic_obstacles[{i}]") for i, o in enumerate(raw_dynamic))

    for key in ("name", "description", "source"):
        if key in data and not isinstance(data[key], str):
            v.fail(key, "must be a string")

    world = World(
        name=data.get("name") or Path(source).stem,
        dims=dims,
        bounds_min=bmin,
        bounds_max=bmax,
        resolution_m=resolution,
        robot_radius_m=robot_radius,
        start=start,
        goal=goal,
        obstacles=obstacles,
        dynamic_obstacles=dynamic,
        description=data.get("description", ""),
        source=data.get("source", ""),
        path=source,
    )
    for key, point in (("start", start), ("goal", goal)):
        if not world.in_bounds(point)[0]:
            v.fail(key, f"{point.tolist()} is outside bounds {bmin.tolist()}..{bmax.tolist()}")
        if world.collides(point)[0]:
            v.fail(key, f"{point.tolist()} is inside an obstacle (grown by robot_radius {robot_radius} m)")
    return world


class _Validator:
    """Field checks that raise `WorldError` with the field's path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, field_path: str, problem: str):
        raise WorldError(self.source, field_path, problem)

    def known_keys(self, obj: dict, known: tuple[str, ...], path: str) -> None:
        """Unknown keys are errors: a misspelt `obstacles` must not load as an empty world."""
        for key in obj:
            if key not in known:
                where = f"{path}.{key}" if path else str(key)
                self.fail(where, f"unknown field (expected one of: {', '.join(known)})")

    def require(self, obj: dict, key: str, kind: type, path: str | None = None):
        path = path or key
        if key not in obj:
            self.fail(path, "is missing")
        value = obj[key]
        if not isinstance(value, kind):
            self.fail(path, f"must be a {kind.__name__}, got {type(value).__name__}")
        return value

    def number(self, value: Any, path: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(path, f"must be a finite number, got {value!r}")
        return float(value)

    def positive(self, obj: dict, key: str, path: str | None = None) -> float:
        path = path or key
        if key not in obj:
            self.fail(path, "is missing")
        value = self.number(obj[key], path)
        if value <= 0:
            self.fail(path, f"must be positive, got {value}")
        return value

    def non_negative(self, obj: dict, key: str, path: str | None = None) -> float:
        path = path or key
        if key not in obj:
            self.fail(path, "is missing")
        value = self.number(obj[key], path)
        if value < 0:
            self.fail(path, f"must not be negative, got {value}")
        return value

    def point(self, obj: dict, key: str, n: int, path: str) -> np.ndarray:
        if key not in obj:
            self.fail(path, "is missing")
        value = obj[key]
        if not isinstance(value, list) or len(value) != n:
            self.fail(path, f"must be a list of {n} numbers for a {n}D world, got {value!r}")
        return np.array([self.number(x, f"{path}[{i}]") for i, x in enumerate(value)])

    def obstacle(self, obj: Any, dims: int, path: str) -> Obstacle:
        if not isinstance(obj, dict):
            self.fail(path, "must be an object")
        kind = obj.get("type")
        tag = obj.get("tag", "")
        if not isinstance(tag, str):
            self.fail(f"{path}.tag", "must be a string")
        if kind in OBSTACLE_KEYS:
            self.known_keys(obj, OBSTACLE_KEYS[kind], path)
        if kind == "box":
            lo = self.point(obj, "min", dims, f"{path}.min")
            hi = self.point(obj, "max", dims, f"{path}.max")
            if np.any(lo > hi):
                self.fail(path, f"min {lo.tolist()} is above max {hi.tolist()}")
            return Box(lo, hi, tag)
        if kind == "cylinder":
            center = self.point(obj, "center", 2, f"{path}.center")
            radius = self.non_negative(obj, "radius", f"{path}.radius")
            if dims == 2:
                if "z" in obj:
                    self.fail(f"{path}.z", "2D cylinders are discs and take no z")
                return Cylinder(center, radius, None, tag)
            z = self.point(obj, "z", 2, f"{path}.z")
            if z[0] > z[1]:
                self.fail(f"{path}.z", f"bottom {z[0]} is above top {z[1]}")
            return Cylinder(center, radius, (float(z[0]), float(z[1])), tag)
        if kind == "sphere":
            if dims == 2:
                self.fail(f"{path}.type", "spheres are not used in 2D worlds (use a cylinder)")
            center = self.point(obj, "center", 3, f"{path}.center")
            radius = self.non_negative(obj, "radius", f"{path}.radius")
            return Sphere(center, radius, tag)
        self.fail(f"{path}.type", f"unknown obstacle type {kind!r} (known: {', '.join(OBSTACLE_TYPES)})")

    def dynamic(self, obj: Any, dims: int, path: str) -> DynamicObstacle:
        if not isinstance(obj, dict):
            self.fail(path, "must be an object")
        kind = obj.get("type")
        self.known_keys(obj, DYNAMIC_KEYS, path)
        radius = self.non_negative(obj, "radius", f"{path}.radius")
        position = self.point(obj, "position", dims, f"{path}.position")
        velocity = self.point(obj, "velocity", dims, f"{path}.velocity")
        if kind == "sphere" and dims == 3:
            shape: Cylinder | Sphere = Sphere(position, radius)
        elif kind == "cylinder":
            if dims == 3:
                z = self.point(obj, "z", 2, f"{path}.z") if "z" in obj else None
                shape = Cylinder(position[:2], radius, None if z is None else (float(z[0]), float(z[1])))
            else:
                shape = Cylinder(position, radius, None)
        else:
            self.fail(f"{path}.type", f"dynamic obstacles are spheres (3D) or cylinders, got {kind!r}")
        start_time = self.number(obj.get("start_time", 0.0), f"{path}.start_time")
        motion = obj.get("motion", "linear")
        if motion not in MOTIONS:
            self.fail(f"{path}.motion", f"must be one of {', '.join(MOTIONS)}, got {motion!r}")
        ident = obj.get("id", path)
        if not isinstance(ident, (int, str)) or isinstance(ident, bool):
            self.fail(f"{path}.id", "must be an integer or a string")
        return DynamicObstacle(ident, shape, velocity, start_time, motion, position)
