"""Worlds nobody wrote down: seeded generators of hard `trilha-world/1` layouts.

The shared scenarios are open rooms and a sparse forest. Real unknown spaces also have
switchbacks under low ceilings (the way on runs back behind a wall) and dense forests.
Each generator returns a world dict (the file format) so it can be saved, loaded through
the usual validation (`mapping.world.load_world`) and flown by `trilha demo --world FILE`.
"""

from __future__ import annotations

import numpy as np

ROBOT_RADIUS_M = 0.3


def _world(name: str, description: str, size, start, goal, obstacles) -> dict:
    return {"format": "trilha-world/1", "name": name, "description": description, "dims": 3,
            "bounds": {"min": [0.0, 0.0, 0.0], "max": [float(v) for v in size]}, "resolution": 0.1,
            "robot_radius": ROBOT_RADIUS_M, "start": [float(v) for v in start], "goal": [float(v) for v in goal],
            "obstacles": obstacles}


def switchback(seed: int = 0, ceiling_m: float = 3.0, legs: int = 3) -> dict:
    """A corridor that turns back `legs - 1` times: walls from the floor to a low ceiling
    (a slab), each open at the other end, gaps 1.4-2.0 m wide. The goal lies behind the
    last wall, so the way on is round each wall's end and back along the next leg."""
    rng = np.random.default_rng(seed)
    leg_width = rng.uniform(1.8, 2.4, legs)
    length = float(rng.uniform(12.0, 16.0))
    gap = rng.uniform(1.4, 2.0, legs - 1)
    width = float(leg_width.sum() + 0.2 * (legs - 1))
    obstacles = [{"type": "box", "min": [0.0, 0.0, ceiling_m], "max": [length, width, ceiling_m + 0.3],
                  "tag": "ceiling"}]
    y = 0.0
    for i in range(legs - 1):
        y += float(leg_width[i])
        open_at_far_end = i % 2 == 0
        x0, x1 = (0.0, length - gap[i]) if open_at_far_end else (gap[i], length)
        obstacles.append({"type": "box", "min": [x0, y, 0.0], "max": [x1, y + 0.2, ceiling_m], "tag": f"wall {i}"})
        y += 0.2
    start = [1.0, leg_width[0] / 2, 1.2]
    last_centre = width - leg_width[-1] / 2
    goal = [length - 1.0 if legs % 2 else 1.0, last_centre, 1.5]
    return _world(f"switchback-{seed}", f"{legs} legs of a {length:.0f} m corridor under a {ceiling_m:g} m ceiling, "
                  f"walls open at alternate ends (gaps {', '.join(f'{g:.1f}' for g in gap)} m)",
                  (length, width, ceiling_m + 0.3), start, goal, obstacles)


def dense_forest(seed: int = 0, size=(30.0, 15.0, 5.0), trunks: int = 90, min_gap_m: float = 1.3) -> dict:
    """Trunks of 0.15-0.35 m radius and spheres (foliage) at random, at least `min_gap_m`
    apart at the surface, keeping the start and goal clear: about twice the shared forest's density."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    start, goal = np.array([1.5, sy / 2, 1.5]), np.array([sx - 1.5, sy / 2, 1.5])
    placed: list[tuple[float, float, float]] = []
    obstacles = []
    for _ in range(trunks * 30):
        if len(placed) >= trunks:
            break
        x, y, r = rng.uniform(3.0, sx - 3.0), rng.uniform(0.5, sy - 0.5), rng.uniform(0.15, 0.35)
        if any(np.hypot(x - px, y - py) < r + pr + min_gap_m for px, py, pr in placed):
            continue
        placed.append((x, y, r))
        obstacles.append({"type": "cylinder", "center": [float(x), float(y)], "radius": float(r), "z": [0.0, sz]})
    for _ in range(trunks // 6):  # low branches: spheres between the trunks
        x, y, z = rng.uniform(4.0, sx - 4.0), rng.uniform(1.0, sy - 1.0), rng.uniform(1.0, 3.5)
        r = rng.uniform(0.3, 0.6)
        if all(np.hypot(x - px, y - py) > r + pr + min_gap_m for px, py, pr in placed):
            obstacles.append({"type": "sphere", "center": [float(x), float(y), float(z)], "radius": float(r)})
    return _world(f"dense-forest-{seed}", f"{sx:g}x{sy:g}x{sz:g} m, {len(placed)} trunks at least "
                  f"{min_gap_m:g} m apart and low branches", size, start, goal, obstacles)
