"""Look along a mover's lane before crossing it, when the mover is out of view.

A camera that looks where the vehicle flies sees a mover crossing ahead, tracks it, and
gives way (`companion.tracking`). Once the mover has left the view its track is dropped;
if it turns back (a person pacing a corridor, a cart going to and fro, a generated sphere
bouncing off the area's side) it comes at the vehicle from the side, where the camera
does not look, and is seen too late to give way: 1-2 of 10 generated `movers` worlds
ended so (`trilha bench stress`, issue 18).

So, like a pedestrian at a road, a vehicle about to enter the lane of a mover it has lost
from view stops short of it, turns to look along it one way and then the other, and only
then crosses; a mover seen meanwhile is tracked again and given way to as usual. Pure:
trajectory points, lanes and times in; a lane or a yaw schedule out.
"""

from __future__ import annotations

import numpy as np

from companion.tracking import Lane

LOOK_RATE_DEG_S = 75.0  # the turn's rate (Trilha's SITL turns at up to 90 deg/s)
LOOK_DWELL_S = 0.5  # held looking along each way: frames for the tracker to trust a velocity
LANE_EXTRA_M = 0.2  # the lane's band is this much wider than the mover and the vehicle with the margin


def lane_band_m(lane: Lane, robot_radius_m: float, margin_m: float) -> float:
    """Half the width of the band along a lane that the vehicle does not enter unlooked."""
    return lane.radius_m + robot_radius_m + margin_m + LANE_EXTRA_M


def in_lane(lane: Lane, points_m: np.ndarray, robot_radius_m: float, margin_m: float) -> np.ndarray:
    """Which points lie in the lane's band, across and in height."""
    points = np.atleast_2d(np.asarray(points_m, dtype=float))
    lo, hi = lane.z_range_m
    reach = lane.radius_m + robot_radius_m + margin_m
    return (lane.distance_m(points) < lane_band_m(lane, robot_radius_m, margin_m)) \
        & (points[:, 2] > lo - reach) & (points[:, 2] < hi + reach)


def lane_ahead(ahead_m: np.ndarray, here_m: np.ndarray, lanes: list[Lane], robot_radius_m: float,
               margin_m: float, cleared_until: dict[int, float], now_s: float) -> Lane | None:
    """The first of `lanes` that the path `ahead_m` (the trajectory's next seconds, in
    order) enters, unless it was looked along lately (`cleared_until`), or the vehicle is
    in it already (it goes on through: stopping there would be worse)."""
    if len(ahead_m) < 2 or np.linalg.norm(ahead_m[-1] - ahead_m[0]) < 0.05:
        return None
    found, first = None, len(ahead_m)
    for lane in lanes:
        if cleared_until.get(lane.id, -np.inf) > now_s:
            continue
        if in_lane(lane, np.vstack([here_m, ahead_m[:1]]), robot_radius_m, margin_m).any():
            continue
        inside = np.flatnonzero(in_lane(lane, ahead_m, robot_radius_m, margin_m))
        if len(inside) and inside[0] < first:
            found, first = lane, int(inside[0])
    return found


def look_schedule(now_s: float, yaw_deg: float, lane: Lane) -> tuple[tuple[float, float], ...]:
    """The yaw to turn through from `now_s`: from `yaw_deg` to along the lane one way, held,
    back, to along it the other way, held, and back (through the way ahead each time, so
    that what lies ahead is seen again too). The nearer way first."""
    def short(target: float, start: float) -> float:
        return start + (target - start + 180.0) % 360.0 - 180.0

    ways = [short(lane.heading_deg(1.0), yaw_deg), short(lane.heading_deg(-1.0), yaw_deg)]
    ways.sort(key=lambda y: abs(y - yaw_deg))
    track = [(now_s, yaw_deg)]
    t = now_s
    for way in ways:
        t += abs(way - yaw_deg) / LOOK_RATE_DEG_S
        track.append((t, way))
        t += LOOK_DWELL_S
        track.append((t, way))
        t += abs(way - yaw_deg) / LOOK_RATE_DEG_S
        track.append((t, yaw_deg))
    return tuple(track)


def cleared_for_s(lane: Lane, robot_radius_m: float, margin_m: float, speed_m_s: float, look_ahead_s: float) -> float:
    """How long a look along a lane lets the vehicle cross it: to reach the band and through it."""
    return look_ahead_s + 2.0 * lane_band_m(lane, robot_radius_m, margin_m) / max(speed_m_s, 0.1) + 1.0
