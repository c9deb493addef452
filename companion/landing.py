"""Where to land: a spot near the vehicle whose column down to the ground is clear.

An autopilot's own landing (PX4's AUTO.LAND) descends where it is, and a vehicle that
tracks loosely drifts on the way down: PX4 SIH drifted 0.73 m during one landing at
indoor-unstructured-3d's goal, 1 m from a 2.2 m block, into the block. So before handing
the landing over, the companion picks a spot whose column, from where the vehicle flies
down to the ground, keeps the robot radius plus a landing margin from everything mapped
(and from the sides of the operating area), reachable straight across at the current
altitude, and descends there itself, under its own setpoints, to a hand-over height.
Pure: positions and voxel centres in, a spot out.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from companion import guard

SEARCH_STEP_M = 0.25  # the spacing of the candidate spots
# The way across to a spot keeps this much beyond the robot radius (or the landing margin,
# if less): a vehicle whose estimate wanders flew 2.5 m across to a spot past a block with
# the bare radius asked of the way, and hit the block (Trilha's SITL on PX4's estimate error).
ACROSS_MARGIN_M = 0.2
# Where no spot has the room wanted, the roomiest wins less this much room per metre across:
# a move across is itself flown near what is mapped.
ROOM_PER_METRE_MOVED_M = 0.05
# Room beyond what is wanted counts this far: a spot that only just has the wanted room
# is passed over for one a step away with this much more (the want is a guess at a drift).
ROOM_SPARE_M = 0.1


class LandingSpot(NamedTuple):
    point_m: np.ndarray  # above the spot, at the hand-over height
    clearance_m: float  # the column's least distance from the robot's centre to what is mapped
    moved_m: float  # how far across from where the vehicle is


def choose_spot(position_m, centres: np.ndarray, resolution_m: float, robot_radius_m: float, margin_m: float,
                bounds_min, bounds_max, handover_m: float, search_m: float = 3.0,
                widen_to_m: float | None = None, side_room_m: float = 0.0) -> LandingSpot:
    """`spot_within` `search_m`; where its column would not clear the robot radius plus
    `ACROSS_MARGIN_M` (or `margin_m`, if less), the search doubles, up to `widen_to_m`: a
    vehicle under a wide overhang or in a cluttered corner must not land into what is over
    or beside it when a clear column lies a little further off. The roomiest found wins.
    `side_room_m`: as for `spot_within`."""
    wanted = robot_radius_m + min(ACROSS_MARGIN_M, margin_m)
    best = spot_within(position_m, centres, resolution_m, robot_radius_m, margin_m, bounds_min, bounds_max,
                       handover_m, search_m, side_room_m)
    reach = search_m
    while widen_to_m is not None and reach < widen_to_m - 1e-9 and not best.clearance_m >= wanted:
        reach = min(2.0 * reach, widen_to_m)
        wider = spot_within(position_m, centres, resolution_m, robot_radius_m, margin_m, bounds_min, bounds_max,
                            handover_m, reach, side_room_m)
        if wider.clearance_m > best.clearance_m or not np.isfinite(best.clearance_m):
            best = wider
    return best


def spot_within(position_m, centres: np.ndarray, resolution_m: float, robot_radius_m: float, margin_m: float,
                bounds_min, bounds_max, handover_m: float, search_m: float = 3.0,
                side_room_m: float = 0.0) -> LandingSpot:
    """The spot within `search_m` (horizontally) of `position_m` whose column, from the
    vehicle's altitude to the ground, has the most room (counted up to the robot radius
    plus `margin_m` plus `ROOM_SPARE_M`), less `ROOM_PER_METRE_MOVED_M` per metre across,
    among those whose way across at the current altitude clears the robot radius. The way across
    keeps `ACROSS_MARGIN_M` (or `margin_m`, if less) beyond the radius, or comes no nearer
    anything than the vehicle already is. Returns it at `handover_m` above the floor.

    The area's sides count `side_room_m` nearer than they are: no camera sees them, and the
    vehicle knows where they are only as well as its estimate knows where it is (PX4 SIH: a
    spot moved 0.35 m toward the north side, 0.48 m beyond the robot from it by the estimate,
    came down through it with the truth 0.49 m north; indoor-simple-3d, at 738bf66).

    Voxels on the floor itself (the ground the camera saw) do not count: that is where it
    lands. Space under the vehicle that the camera never saw counts as free: a level
    camera does not see the ground under it.
    """
    p = np.asarray(position_m, dtype=float)
    lo, hi = np.asarray(bounds_min, dtype=float), np.asarray(bounds_max, dtype=float)
    floor = float(lo[2])
    pts = np.asarray(centres, dtype=float).reshape(-1, 3)
    pts = pts[pts[:, 2] > floor + resolution_m]
    # The sides of the area count; the floor (where it lands) and the ceiling (above where
    # it already is) lie far away here.
    room = max(float(side_room_m), 0.0)
    clearance = guard.Clearance(pts, resolution_m, [lo[0] + room, lo[1] + room, floor - 1e6],
                                [hi[0] - room, hi[1] - room, hi[2] + 1e6])
    top, bottom = max(float(p[2]), floor + handover_m), floor
    heights = np.arange(bottom, top + 1e-9, resolution_m)
    steps = np.arange(-search_m, search_m + 1e-9, SEARCH_STEP_M)
    dx, dy = np.meshgrid(steps, steps, indexing="ij")
    offsets = np.column_stack([dx.ravel(), dy.ravel()])
    offsets = offsets[np.hypot(offsets[:, 0], offsets[:, 1]) <= search_m + 1e-9]
    offsets = offsets[np.argsort(np.hypot(offsets[:, 0], offsets[:, 1]), kind="stable")]
    xy = p[:2] + offsets
    inside = np.all((xy >= lo[:2] + robot_radius_m) & (xy <= hi[:2] - robot_radius_m), axis=1)
    xy, offsets = xy[inside], offsets[inside]
    if not len(xy):
        return LandingSpot(np.array([p[0], p[1], floor + handover_m]), float("nan"), 0.0)
    columns = np.column_stack([np.repeat(xy, len(heights), axis=0), np.tile(heights, len(xy))])
    column_room = clearance(columns).reshape(len(xy), len(heights)).min(axis=1)
    across_room = np.array([_segment_room(clearance, p, np.array([x, y, p[2]]), resolution_m) for x, y in xy])
    # (a way from where the vehicle already is nearer than that need only not come nearer)
    here_room = float(clearance(p[None, :])[0])
    reachable = across_room >= min(robot_radius_m + min(ACROSS_MARGIN_M, margin_m), here_room - 1e-6)
    moved = np.hypot(offsets[:, 0], offsets[:, 1])
    counted = np.minimum(column_room, robot_radius_m + margin_m + ROOM_SPARE_M)
    score = np.where(reachable, counted - ROOM_PER_METRE_MOVED_M * moved, -np.inf)
    best = int(np.argmax(score)) if np.isfinite(score).any() else 0  # ties: the nearest (sorted by distance)
    x, y = xy[best]
    return LandingSpot(np.array([x, y, floor + handover_m]), float(column_room[best]),
                       float(np.hypot(*offsets[best])))


def _segment_room(clearance: guard.Clearance, a: np.ndarray, b: np.ndarray, step_m: float) -> float:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step_m)) + 1)
    return float(clearance(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)).min())
