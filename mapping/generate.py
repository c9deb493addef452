"""Worlds nobody wrote down: seeded generators of hard `trilha-world/1` layouts.

The shared scenarios are open rooms and a sparse forest. Real unknown spaces also have
switchbacks and mazes under low ceilings, walls with one window, rooms joined by doors,
overhangs to pass under or over, clutter that moves, dense forests, and goals that no
route reaches. Each family here returns a world dict (the file format), so it can be
saved, loaded through the usual validation and flown by `trilha demo --world FILE`.

`generate(family, seed, ...)` draws until its own check holds: start and goal free, a
route between them with `ROUTE_MARGIN_M` beyond the robot radius when the family promises
one, and none even with the flight's least margin when it promises none (`route_exists`:
connected free space in the inflated known map).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

ROBOT_RADIUS_M = 0.3


# Beyond the robot radius. A promised route keeps ROUTE_MARGIN_M: a vehicle that tracks like
# PX4 (error p95 0.3-0.5 m) cannot thread a gap that only the flight's least margin (0.1 m)
# fits. A sealed goal has no route even with the least margin.
ROUTE_MARGIN_M = 0.3
LEAST_MARGIN_M = 0.1


def _world(name: str, description: str, size, start, goal, obstacles, dynamic=()) -> dict:
    world = {"format": "trilha-world/1", "name": name, "description": description, "dims": 3,
             "bounds": {"min": [0.0, 0.0, 0.0], "max": [float(v) for v in size]}, "resolution": 0.1,
             "robot_radius": ROBOT_RADIUS_M, "start": [float(v) for v in start], "goal": [float(v) for v in goal],
             "obstacles": obstacles}
    if dynamic:
        world["dynamic_obstacles"] = list(dynamic)
    return world


def _box(lo, hi, tag: str = "") -> dict:
    box = {"type": "box", "min": [float(v) for v in lo], "max": [float(v) for v in hi]}
    if tag:
        box["tag"] = tag
    return box


def _slab(size, thickness: float = 0.2) -> dict:
    """A ceiling the camera can see, at the top of the area."""
    sx, sy, sz = size
    return _box((0.0, 0.0, sz - thickness), (sx, sy, sz), "ceiling")


def switchback(seed: int = 0, ceiling_m: float = 3.0, legs: int = 3, length_m: float | None = None) -> dict:
    """A corridor that turns back `legs - 1` times: walls from the floor to a low ceiling
    (a slab), each open at the other end, gaps 1.4-2.0 m wide. The goal lies behind the
    last wall, so the way on is round each wall's end and back along the next leg."""
    rng = np.random.default_rng(seed)
    leg_width = rng.uniform(1.8, 2.4, legs)
    length = float(rng.uniform(12.0, 16.0) if length_m is None else rng.uniform(0.85, 1.0) * length_m)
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


# --- families: (seed, rng, size, density) -> world dict --------------------------------------


def _forest(seed, rng, size, density):
    """Trunks (`density` per 100 m^2, 0.15-0.4 m radius, at least 1.2 m apart) and low branches."""
    sx, sy, sz = size
    area = (sx - 6.0) * sy
    w = dense_forest(seed, size=size, trunks=max(1, int(round(density * area / 100.0))), min_gap_m=1.2)
    w["name"] = f"forest-{seed}"
    return w


def _switchback(seed, rng, size, density):
    legs = int(np.clip(round(density), 2, 5)) if density else 3
    w = switchback(seed, ceiling_m=float(size[2]) - 0.3, legs=legs, length_m=float(size[0]))
    return w


def _maze(seed, rng, size, density):
    """A perfect maze (one way between any two cells) of 2.4 m cells under a ceiling, its
    walls 0.2 m thick from the floor up; start and goal in opposite corner cells."""
    sx, sy, sz = size
    cell = 2.4
    nx, ny = max(2, int(sx // cell)), max(2, int(sy // cell))
    sx, sy = nx * cell, ny * cell
    visited = np.zeros((nx, ny), dtype=bool)
    open_walls: set[tuple[int, int, int, int]] = set()
    stack = [(0, 0)]
    visited[0, 0] = True
    while stack:  # recursive backtracker, seeded
        x, y = stack[-1]
        options = [(x + dx, y + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                   if 0 <= x + dx < nx and 0 <= y + dy < ny and not visited[x + dx, y + dy]]
        if not options:
            stack.pop()
            continue
        nxt = options[int(rng.integers(len(options)))]
        open_walls.add((x, y, *nxt))
        open_walls.add((*nxt, x, y))
        visited[nxt] = True
        stack.append(nxt)
    t, top = 0.2, sz - 0.2
    obstacles = [_slab((sx, sy, sz))]
    for x in range(nx):
        for y in range(ny):
            if x + 1 < nx and (x, y, x + 1, y) not in open_walls:
                obstacles.append(_box(((x + 1) * cell - t / 2, y * cell, 0.0),
                                      ((x + 1) * cell + t / 2, (y + 1) * cell, top), "wall"))
            if y + 1 < ny and (x, y, x, y + 1) not in open_walls:
                obstacles.append(_box((x * cell, (y + 1) * cell - t / 2, 0.0),
                                      ((x + 1) * cell, (y + 1) * cell + t / 2, top), "wall"))
    start, goal = (cell / 2, cell / 2, 1.2), (sx - cell / 2, sy - cell / 2, 1.2)
    return _world(f"maze-{seed}", f"{nx}x{ny} maze of {cell:g} m cells under a {sz:g} m ceiling",
                  (sx, sy, sz), start, goal, obstacles)


def _window(seed, rng, size, density):
    """A wall across the room whose only opening is a window of 1.4-1.8 m at a random place
    and height; start and goal on either side at random heights."""
    sx, sy, sz = size
    x0 = float(rng.uniform(0.4, 0.6) * sx)
    wide, high = float(rng.uniform(1.4, 1.8)), float(rng.uniform(1.4, 1.8))
    y0 = float(rng.uniform(0.5, sy - wide - 0.5))
    z0 = float(rng.uniform(0.4, max(0.5, sz - high - 0.4)))
    t = 0.3
    obstacles = [_box((x0, 0, 0), (x0 + t, y0, sz), "wall"), _box((x0, y0 + wide, 0), (x0 + t, sy, sz), "wall"),
                 _box((x0, y0, 0), (x0 + t, y0 + wide, z0), "wall below the window"),
                 _box((x0, y0, z0 + high), (x0 + t, y0 + wide, sz), "wall above the window")]
    start = (1.5, float(rng.uniform(1.0, sy - 1.0)), float(rng.uniform(1.0, min(2.5, sz - 0.8))))
    goal = (sx - 1.5, float(rng.uniform(1.0, sy - 1.0)), float(rng.uniform(1.0, min(2.5, sz - 0.8))))
    return _world(f"window-{seed}", f"a wall at x = {x0:.1f} m with one {wide:.1f} x {high:.1f} m window "
                  f"at y = {y0:.1f}, z = {z0:.1f} m", size, start, goal, obstacles)


def _rooms(seed, rng, size, density):
    """Rooms in a row under a ceiling, each wall between them with a door (1.4-1.8 m wide,
    2.2 m high) at a random place; start in the first room, goal in the last."""
    sx, sy, sz = size
    rooms = int(np.clip(round(density), 2, 6)) if density else 3
    t = 0.2
    obstacles = [_slab(size)]
    walls_x = np.linspace(0.0, sx, rooms + 1)[1:-1] + rng.uniform(-0.5, 0.5, rooms - 1)
    for x in walls_x:
        wide = float(rng.uniform(1.4, 1.8))
        y0 = float(rng.uniform(0.4, sy - wide - 0.4))
        door_top = min(2.2, sz - 0.6)
        obstacles += [_box((x, 0, 0), (x + t, y0, sz), "wall"), _box((x, y0 + wide, 0), (x + t, sy, sz), "wall"),
                      _box((x, y0, door_top), (x + t, y0 + wide, sz), "lintel")]
    start = (1.2, float(rng.uniform(1.0, sy - 1.0)), 1.2)
    goal = (sx - 1.2, float(rng.uniform(1.0, sy - 1.0)), 1.2)
    return _world(f"rooms-{seed}", f"{rooms} rooms in a row joined by doors", size, start, goal, obstacles)


def _overhang(seed, rng, size, density):
    """A corridor of full-width blocks, alternately hanging from the ceiling (pass under)
    and standing on the floor (pass over), 3-4.5 m apart."""
    sx, sy, sz = size
    obstacles = [_slab(size)]
    x, hanging = 3.0, bool(rng.integers(2))
    while x < sx - 3.5:
        depth = float(rng.uniform(0.4, 1.2))
        if hanging:
            bottom = float(rng.uniform(1.6, 2.2))
            obstacles.append(_box((x, 0, bottom), (x + depth, sy, sz), "pass-under"))
        else:
            top = float(rng.uniform(1.2, sz - 1.8))
            obstacles.append(_box((x, 0, 0), (x + depth, sy, top), "pass-over"))
        x += depth + float(rng.uniform(3.0, 4.5))
        hanging = not hanging
    start, goal = (1.5, sy / 2, 1.0), (sx - 1.5, sy / 2, 1.2)
    return _world(f"overhang-{seed}", f"{len(obstacles) - 1} blocks to pass under and over under a "
                  f"{sz:g} m ceiling", size, start, goal, obstacles)


def _ledges(seed, rng, size, density):
    """A climb among blocks hanging at the heights it climbs through: `density` blocks per
    100 m^2, 0.4-1.5 m across, their bottoms 1.6-3.0 m up, four of them within 0.8-2.2 m
    of the start; and two columns (floor to ceiling) 2-4 m ahead of the start, so that the
    way on turns aside while it climbs. The goal is 1.5-2.5 m above the start. A forward
    camera (+-29 degrees) sees such blocks late, or only in part: the block hanging over
    indoor-unstructured-3d's start area, in general."""
    sx, sy, sz = size
    start = (1.5, float(rng.uniform(0.35, 0.65) * sy), 1.0)
    goal = (sx - 1.5, float(rng.uniform(0.25, 0.75) * sy), float(min(start[2] + rng.uniform(1.5, 2.5), sz - 1.0)))
    obstacles = []
    for _ in range(2):
        x, y = start[0] + float(rng.uniform(2.0, 4.0)), start[1] + float(rng.uniform(-1.5, 1.5))
        obstacles.append({"type": "cylinder", "center": [x, y], "radius": float(rng.uniform(0.3, 0.6)),
                          "z": [0.0, sz], "tag": "column"})
    count = max(4, int(round(density * sx * sy / 100.0)))
    for i in range(count):
        if i < 4:  # round the start, where the vehicle begins its climb
            angle, reach = float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(0.8, 2.2))
            x, y = start[0] + reach * np.cos(angle), start[1] + reach * np.sin(angle)
        else:
            x, y = float(rng.uniform(2.0, sx - 2.0)), float(rng.uniform(0.5, sy - 0.5))
        a, b = rng.uniform(0.4, 1.5, 2).tolist()
        bottom = float(rng.uniform(1.6, 3.0))
        top = float(min(bottom + rng.uniform(0.5, 2.0), sz))
        obstacles.append(_box((x - a / 2, y - b / 2, bottom), (x + a / 2, y + b / 2, top), "hanging"))
    return _world(f"ledges-{seed}", f"{count} blocks hanging over a climb of {goal[2] - start[2]:.1f} m, "
                  f"and 2 columns", size, start, goal, obstacles)


def _movers(seed, rng, size, density):
    """Clutter (boxes and columns, `density` per 100 m^2) and three obstacles that move
    across the way at 0.4-0.9 m/s, bouncing off the bounds."""
    sx, sy, sz = size
    obstacles = []
    for _ in range(max(1, int(round(density * (sx - 6) * sy / 100.0)))):
        x, y = float(rng.uniform(3.0, sx - 3.0)), float(rng.uniform(0.5, sy - 0.5))
        if rng.random() < 0.5:
            r = float(rng.uniform(0.2, 0.5))
            obstacles.append({"type": "cylinder", "center": [x, y], "radius": r, "z": [0.0, sz], "tag": "column"})
        else:
            a, b, h = rng.uniform(0.4, 1.2, 2).tolist() + [float(rng.uniform(0.6, sz))]
            obstacles.append(_box((x - a / 2, y - b / 2, 0.0), (x + a / 2, y + b / 2, h), "crate"))
    dynamic = []
    for i in range(3):
        x = float(sx * (i + 1) / 4)
        speed = float(rng.uniform(0.4, 0.9)) * (1 if rng.random() < 0.5 else -1)
        dynamic.append({"id": i + 1, "type": "sphere", "radius": 0.5,
                        "position": [x, float(rng.uniform(1.0, sy - 1.0)), float(rng.uniform(1.0, 1.6))],
                        "velocity": [0.0, speed, 0.0], "start_time": 0.0, "motion": "bounce"})
    start, goal = (1.5, sy / 2, 1.3), (sx - 1.5, sy / 2, 1.3)
    return _world(f"movers-{seed}", f"{len(obstacles)} pieces of clutter and 3 moving obstacles", size, start, goal,
                  obstacles, dynamic)


def _sealed(seed, rng, size, density):
    """No route: the goal in a closed room (walls from the floor to the area's ceiling),
    or behind a wall across the whole area, by the seed."""
    sx, sy, sz = size
    start = (1.5, sy / 2, 1.2)
    if seed % 2 == 0:
        cx, cy = float(rng.uniform(0.6, 0.8) * sx), float(rng.uniform(0.3, 0.7) * sy)
        # Walls up to the area's ceiling: a roof below it could only be seen from above by
        # a camera that looks level (see the closing note of issue 18).
        half, t = float(rng.uniform(1.2, 2.0)), 0.2
        lo, hi = (cx - half, cy - half), (cx + half, cy + half)
        obstacles = [_box((lo[0] - t, lo[1] - t, 0), (hi[0] + t, lo[1], sz), "room wall"),
                     _box((lo[0] - t, hi[1], 0), (hi[0] + t, hi[1] + t, sz), "room wall"),
                     _box((lo[0] - t, lo[1], 0), (lo[0], hi[1], sz), "room wall"),
                     _box((hi[0], lo[1], 0), (hi[0] + t, hi[1], sz), "room wall")]
        goal = (cx, cy, 1.2)
        what = f"the goal inside a closed {2 * half:.1f} m room"
    else:
        x = float(rng.uniform(0.45, 0.7) * sx)
        obstacles = [_box((x, 0, 0), (x + 0.3, sy, sz), "wall across the area")]
        goal = (sx - 1.5, float(rng.uniform(1.0, sy - 1.0)), 1.2)
        what = f"a wall across the whole area at x = {x:.1f} m"
    return _world(f"sealed-{seed}", f"{what}: no route", size, start, goal, obstacles)


@dataclass(frozen=True)
class Family:
    make: Callable
    size: tuple[float, float, float]
    density: float  # the family's meaning of --density (see its docstring); 0: none
    reachable: bool
    summary: str


FAMILIES: dict[str, Family] = {
    "forest": Family(_forest, (30.0, 15.0, 5.0), 20.0, True, "trunks per 100 m^2 and low branches"),
    "switchback": Family(_switchback, (16.0, 7.0, 3.3), 3.0, True,
                         "a corridor turning back under a ceiling (legs; its width follows them)"),
    "maze": Family(_maze, (12.0, 9.6, 3.0), 0.0, True, "a perfect maze of 2.4 m cells under a ceiling"),
    "window": Family(_window, (16.0, 8.0, 4.0), 0.0, True, "a wall with one window at a random place and height"),
    "rooms": Family(_rooms, (21.0, 8.0, 3.0), 3.0, True, "rooms in a row joined by doors (rooms)"),
    "overhang": Family(_overhang, (24.0, 6.0, 4.0), 0.0, True, "blocks to pass under and over"),
    "ledges": Family(_ledges, (16.0, 8.0, 5.0), 10.0, True, "hanging blocks per 100 m^2 over a climb"),
    "movers": Family(_movers, (24.0, 10.0, 4.0), 4.0, True, "clutter per 100 m^2 and three moving spheres"),
    "sealed": Family(_sealed, (20.0, 10.0, 4.0), 0.0, False, "no route: a closed room or a wall across"),
}


class GenerateError(ValueError):
    """A family or option that cannot make a world, or no valid draw."""


def route_exists(world, margin_m: float = LEAST_MARGIN_M) -> tuple[bool, bool, bool]:
    """(start free, goal free, a route between them) for the robot plus `margin_m` in the
    world's known static map, the bounds as walls. The route is judged as a flight's
    planner would make one: connected free cells (face neighbours only when claiming a
    route, all 26 neighbours when claiming none, so both claims hold for any planner)."""
    from mapping.connectivity import joined
    from mapping.raster import inflate, rasterise

    grid = rasterise(world)
    free = ~inflate(grid, world.robot_radius_m + margin_m).occupied
    cells = [tuple(np.clip(grid.cell_of(p), 0, np.array(grid.shape) - 1)) for p in (world.start, world.goal)]
    start_free, goal_free = bool(free[cells[0]]), bool(free[cells[1]])
    if not (start_free and goal_free):
        return start_free, goal_free, False
    if joined(free, *cells, diagonal=False):
        return True, True, True
    if joined(free, *cells, diagonal=True):
        raise GenerateError("a route only through diagonal squeezes: neither reachable nor sealed")
    return True, True, False


def generate(family: str, seed: int = 0, size=None, density: float | None = None, tries: int = 50) -> dict:
    """A world of `family` (see `FAMILIES`), redrawn (seed, seed + 1000, ...) until start
    and goal are free and a route exists exactly when the family promises one."""
    from mapping.world import parse_world

    if family not in FAMILIES:
        raise GenerateError(f"unknown family {family!r}; families: {', '.join(FAMILIES)}")
    spec = FAMILIES[family]
    size = tuple(float(v) for v in (size or spec.size))
    if len(size) != 3 or not all(np.isfinite(size)) or min(size) <= 0:
        raise GenerateError(f"--size must be three positive numbers X,Y,Z in metres, got {size}")
    if min(size[:2]) < 4.0 or size[2] < 2.0:
        raise GenerateError(f"--size {','.join(f'{v:g}' for v in size)}: too small to fly in (at least 4,4,2 m)")
    density = spec.density if density is None else float(density)
    if not np.isfinite(density) or density < 0:
        raise GenerateError(f"--density must be a non-negative number, got {density}")
    last = ""
    for attempt in range(tries):
        draw = seed + 1000 * attempt
        try:
            data = spec.make(draw, np.random.default_rng(draw), size, density)
            world = parse_world(data, f"{family}-{seed}")
            start_free, goal_free, route = route_exists(world, ROUTE_MARGIN_M if spec.reachable else LEAST_MARGIN_M)
        except (GenerateError, ValueError) as exc:
            last = str(exc)
            continue
        if start_free and goal_free and route == spec.reachable:
            data["name"] = f"{family}-{seed}"
            data["source"] = (f"trilha world generate {family} --seed {seed} --size {','.join(f'{v:g}' for v in size)}"
                              f" --density {density:g}; checked: start and goal free, "
                              + (f"a route exists (robot radius + {ROUTE_MARGIN_M:g} m)" if route
                                 else f"no route (robot radius + {LEAST_MARGIN_M:g} m)"))
            return data
        last = f"start free {start_free}, goal free {goal_free}, route {route}"
    raise GenerateError(f"{family} --seed {seed}: no valid world in {tries} draws ({last})")
