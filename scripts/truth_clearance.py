"""Clearance from obstacles along the ground-truth tracks of followed PX4 flights.

The referee stops recording at a vehicle's first collision; this reads the whole truth
track each follower report keeps (`trilha sitl --follow ... --truth ...`) and gives, per
flight, the least clearance beyond the robot radius from the static and the moving
obstacles, and from the area's four sides while airborne (no camera sees them: the vehicle
keeps off them only by its estimate), with where that was. Usage: .venv/bin/python scripts/truth_clearance.py docs/results/flights-px4-truth/reports
"""

from __future__ import annotations

import glob
import json
import sys

import numpy as np

from mapping.resolve import resolve_world
from mapping.world import Sphere


AIRBORNE_ABOVE_M = 0.35  # the truth's height above the area's floor that counts as flying


def side_clearance(referee: dict) -> tuple[float, np.ndarray | None]:
    """The least clearance beyond the robot radius from the area's four sides while airborne,
    and the truth's position there (None: never airborne)."""
    world = resolve_world(referee["world"])
    points = np.array(referee["truth_track"])[:, 1:4]
    lo, hi = np.asarray(world.bounds_min, dtype=float), np.asarray(world.bounds_max, dtype=float)
    points = points[points[:, 2] > lo[2] + AIRBORNE_ABOVE_M]
    if not len(points):
        return float("inf"), None
    gaps = np.minimum(points[:, :2] - lo[:2], hi[:2] - points[:, :2]).min(axis=1) - world.robot_radius_m
    i = int(np.argmin(gaps))
    return float(gaps[i]), points[i]


def clearances(referee: dict) -> tuple[float, float]:
    world = resolve_world(referee["world"])
    track = np.array(referee["truth_track"])
    points, radius = track[:, 1:4], world.robot_radius_m
    static = float((world.clearance(points) - radius).min()) if world.obstacles else float("inf")
    moving = float("inf")
    for t, p in zip(track[:, 0], points):
        for mover in world.dynamic_obstacles:
            shape = mover.shape_at(t, world.bounds_min, world.bounds_max)
            gap = float(shape.distance(p[None, :])[0]) if isinstance(shape, Sphere) else \
                float(np.linalg.norm(p[:2] - shape.center) - shape.radius)
            moving = min(moving, gap - radius)
    return static, moving


def main(folder: str) -> None:
    for path in sorted(glob.glob(f"{folder}/*-referee.json")):
        referee = json.loads(open(path).read())
        if "truth_track" not in referee:
            print(f"{path}: no truth track (flown without --truth)")
            continue
        static, moving = clearances(referee)
        sides, where = side_clearance(referee)
        at = f" at {np.round(where, 2).tolist()}" if where is not None else ""
        print(f"{path.split('/')[-1][:-len('-referee.json')]}: static {static:.3f} m, moving {moving:.3f} m, "
              f"sides {sides:.3f} m{at}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/results/flights-px4-truth/reports")
