"""The planning seam: one `Problem` in, one `PlanResult` out, one `PlanningError` type.

A `Problem` is a configuration-space grid (obstacles already grown by the robot radius,
as `mapping.planning_layers` builds it) plus start, goal, risk costs, seed and budget.
Planners import nothing else of Trilha's, so the grid is plain numpy.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from planners import kernels


class PlanStatus(str, enum.Enum):
    OK = "ok"
    NO_PATH = "no_path"
    TIMEOUT = "timeout"
    INVALID_START = "invalid_start"
    INVALID_GOAL = "invalid_goal"


class PlanningError(RuntimeError):
    """Planning did not produce a path; `status` says why."""

    def __init__(self, status: PlanStatus, message: str, raw_collided: bool = False, exhaustive: bool = False):
        self.status = PlanStatus(status)
        self.raw_collided = raw_collided  # the planner's own answer crossed an obstacle and was rejected
        self.exhaustive = exhaustive  # the search covered everything reachable: the grid has no path
        super().__init__(message)


@dataclass(frozen=True, eq=False)
class Problem:
    """A path query on a grid in the local ENU frame (metres).

    occupied: bool (nx, ny) or (nx, ny, nz); True where the robot's centre may not be.
    risk_cost: optional float per cell, extra cost per metre travelled in that cell (>= 0).
    robot_radius_m: the radius the grid was inflated by (kept for planners and reports).
    """

    occupied: np.ndarray
    origin_m: np.ndarray
    resolution_m: float
    start: np.ndarray
    goal: np.ndarray
    robot_radius_m: float = 0.0
    risk_cost: np.ndarray | None = None
    seed: int = 0
    time_limit_s: float = 10.0
    name: str = field(default="")

    def __post_init__(self):
        occ = np.asarray(self.occupied, dtype=bool)
        if occ.ndim not in (2, 3):
            raise ValueError(f"occupied must be a 2D or 3D array, got shape {occ.shape}")
        dims = occ.ndim
        object.__setattr__(self, "occupied", occ)
        for key in ("origin_m", "start", "goal"):
            value = np.asarray(getattr(self, key), dtype=float).reshape(-1)
            if value.shape != (dims,):
                raise ValueError(f"{key} must have {dims} coordinates for a {dims}D grid, got {value.tolist()}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{key} must be finite, got {value.tolist()}")
            object.__setattr__(self, key, value)
        if not self.resolution_m > 0:
            raise ValueError(f"resolution_m must be positive, got {self.resolution_m}")
        if not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s must be positive, got {self.time_limit_s}")
        if self.risk_cost is not None:
            risk = np.asarray(self.risk_cost, dtype=np.float32)
            if risk.shape != occ.shape:
                raise ValueError(f"risk_cost has shape {risk.shape}, the grid {occ.shape}")
            if np.any(risk < 0) or not np.all(np.isfinite(risk)):
                raise ValueError("risk_cost must be finite and non-negative")
            object.__setattr__(self, "risk_cost", risk)

    # --- geometry --------------------------------------------------------------------

    @property
    def dims(self) -> int:
        return self.occupied.ndim

    @property
    def shape(self) -> tuple[int, ...]:
        return self.occupied.shape

    @property
    def bounds_min(self) -> np.ndarray:
        return self.origin_m

    @property
    def bounds_max(self) -> np.ndarray:
        return self.origin_m + np.array(self.shape) * self.resolution_m

    @cached_property
    def grid3(self) -> np.ndarray:
        """The occupancy as a C-contiguous uint8 (nx, ny, nz) array for the kernels."""
        occ = self.occupied if self.dims == 3 else self.occupied[:, :, None]
        return np.ascontiguousarray(occ, dtype=np.uint8)

    @cached_property
    def has_risk(self) -> bool:
        return self.risk_cost is not None and bool(self.risk_cost.any())

    @cached_property
    def risk3(self) -> np.ndarray:
        if self.risk_cost is None:
            return np.zeros(self.grid3.shape, dtype=np.float32)
        risk = self.risk_cost if self.dims == 3 else self.risk_cost[:, :, None]
        return np.ascontiguousarray(risk, dtype=np.float32)

    def to_cells3(self, points: np.ndarray) -> np.ndarray:
        """Metres (N, dims) to continuous cell coordinates (N, 3) for the kernels."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        cells = (pts - self.origin_m) / self.resolution_m
        if self.dims == 2:
            cells = np.column_stack([cells, np.full(len(cells), 0.5)])
        return np.ascontiguousarray(cells)

    def cell_index(self, point: np.ndarray) -> tuple[int, ...]:
        return tuple(int(i) for i in np.floor((np.asarray(point, float) - self.origin_m) / self.resolution_m))

    def cell_center(self, cells: np.ndarray) -> np.ndarray:
        """Centres in metres of integer cells (N, dims) or (N, 3) with the z column ignored in 2D."""
        cells = np.atleast_2d(np.asarray(cells))[:, : self.dims]
        return self.origin_m + (cells + 0.5) * self.resolution_m

    def points_free(self, points: np.ndarray) -> np.ndarray:
        """True for each point (N, dims) inside the grid and in a free cell."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        idx = np.floor((pts - self.origin_m) / self.resolution_m).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < np.array(self.shape)), axis=1)
        free = np.zeros(len(pts), dtype=bool)
        if inside.any():
            free[inside] = ~self.occupied[tuple(idx[inside].T)]
        return free

    def segment_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Exact check: every cell the segment a-b crosses is free."""
        ca, cb = self.to_cells3(np.vstack([a, b]))
        return bool(kernels.segment_free(self.grid3, *ca, *cb))

    def path_free(self, points: np.ndarray) -> bool:
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if len(pts) == 1:
            return bool(self.points_free(pts)[0])
        return bool(kernels.polyline_free(self.grid3, self.to_cells3(pts)))

    def joined(self, diagonal: bool = True) -> bool:
        """Whether free cells join the start's cell to the goal's: over all 26 (8 in 2D)
        neighbours, or face ones only (`diagonal` False: what a voxel walk can follow).

        Not joined over all neighbours means no planner on this grid has a path. (The
        same labelling as `mapping.connectivity`, which planners may not import.)"""
        from scipy import ndimage

        free = ~self.occupied
        structure = np.ones((3,) * free.ndim, dtype=bool) if diagonal else ndimage.generate_binary_structure(
            free.ndim, 1)
        a, b = self.cell_index(self.start), self.cell_index(self.goal)
        if not (free[a] and free[b]):
            return False
        labels, _ = ndimage.label(free, structure=structure)
        return bool(labels[a] == labels[b])

    def with_risk_zone_blocked(self) -> "Problem | None":
        """This problem with every risk-zone cell blocked, or None if start or goal is in the zone."""
        strict = self.occupied | (self.risk_cost > 0) if self.risk_cost is not None else self.occupied
        for point in (self.start, self.goal):
            if strict[self.cell_index(point)]:
                return None
        return replace(self, occupied=strict, risk_cost=None)

    def check_endpoints(self) -> None:
        """Raise `PlanningError` for a start or goal outside the grid or in a blocked cell."""
        for status, label, point in (
            (PlanStatus.INVALID_START, "start", self.start),
            (PlanStatus.INVALID_GOAL, "goal", self.goal),
        ):
            if np.any(point < self.bounds_min) or np.any(point > self.bounds_max):
                raise PlanningError(status, f"{label} {point.tolist()} is outside the map "
                                            f"{self.bounds_min.tolist()}..{self.bounds_max.tolist()}")
            if not self.points_free(point)[0]:
                raise PlanningError(status, f"{label} {point.tolist()} is in an obstacle or too close to one: "
                                            f"its {self.resolution_m:g} m cell comes within the robot radius "
                                            f"({self.robot_radius_m:g} m) of an occupied cell")


def path_length(points: np.ndarray) -> float:
    pts = np.asarray(points, dtype=float)
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


@dataclass(frozen=True)
class PlanResult:
    """A collision-free path in metres, and how it was found."""

    planner: str
    path: np.ndarray  # (N, dims), post-processed when smoothing is on
    raw_path: np.ndarray  # (M, dims), as the planner produced it
    plan_time_s: float
    iterations: int
    smoothed: bool
    status: PlanStatus = PlanStatus.OK
    info: dict = field(default_factory=dict)  # planner-specific facts (e.g. a swarm's raw optimum)

    @property
    def length_m(self) -> float:
        return path_length(self.path)

    @property
    def raw_length_m(self) -> float:
        return path_length(self.raw_path)

    def to_json(self) -> dict:
        return {
            "planner": self.planner,
            "status": self.status.value,
            "path": np.round(self.path, 4).tolist(),
            "length_m": round(self.length_m, 4),
            "raw_length_m": round(self.raw_length_m, 4),
            "plan_time_s": round(self.plan_time_s, 6),
            "iterations": int(self.iterations),
            "smoothed": self.smoothed,
            "info": {k: (v.item() if isinstance(v, np.generic) else v) for k, v in self.info.items()},
        }
