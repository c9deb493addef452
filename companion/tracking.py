"""Moving obstacles: tracks from detections, constant-velocity prediction, conflict checks.

The dissertation (Sec. 5.8, Alg. 13) tracks an obstacle over two steps to get its
direction, then decides whether it will cross the path. Here each detected id keeps a
short history; its velocity is the least-squares slope of position over time, and it is
predicted forward at constant velocity (the world format's obstacles move in straight
lines). A conflict is a predicted pass within the robot radius plus the obstacle's radius
plus a margin (the risk zone) of where the vehicle's timed trajectory will be then.

What the companion does about one (Sec. 5.8's "deviate or wait", with time in it): wait
when the point it would wait at stays clear of the prediction; when the obstacle is
coming at that point, side-step out of its way (`evasion_targets`, perpendicular to its
motion) and replan around its predicted sweep (`swept`), which is also what a wait that
lasts too long turns into.
"""

from __future__ import annotations

import math

from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from planners.trajectory import Trajectory


@dataclass
class Track:
    id: int
    radius_m: float
    history: deque = field(default_factory=lambda: deque(maxlen=12))  # (t, position)
    first_map_frame: int = 0  # the map frame that could show it when it was first detected
    # The operating area (low, high corners), when known: a mover inside it is predicted to
    # turn back at its faces, not to go on through them (`predict`).
    bounds_m: tuple[np.ndarray, np.ndarray] | None = None

    def add(self, time_s: float, position_m: np.ndarray) -> None:
        if self.history and time_s <= self.history[-1][0]:
            return
        self.history.append((time_s, np.asarray(position_m, dtype=float)))

    @property
    def velocity_m_s(self) -> np.ndarray:
        if len(self.history) < 2:
            return np.zeros(3)
        t = np.array([h[0] for h in self.history])
        p = np.array([h[1] for h in self.history])
        t = t - t.mean()
        denom = float((t * t).sum())
        return (t[:, None] * (p - p.mean(axis=0))).sum(axis=0) / denom if denom > 0 else np.zeros(3)

    def predict(self, time_s: float) -> np.ndarray:
        """Where it will be at `time_s`: on at constant velocity, turned back at the area's
        faces (its radius inside them) when it moves inside the area. Why: a mover that walks
        to a wall and back was predicted through the wall, "passed", and met on its way back
        by a vehicle that had moved into its lane (generated movers worlds, SITL x2)."""
        t_last, p_last = self.history[-1]
        p = p_last + self.velocity_m_s * (time_s - t_last)
        if self.bounds_m is None:
            return p
        lo, hi = (np.asarray(b, dtype=float) + s * self.radius_m for b, s in zip(self.bounds_m, (1.0, -1.0)))
        inside = np.all(p_last >= lo) and np.all(p_last <= hi) and np.all(hi > lo)
        return reflected_within(p, lo, hi) if inside else p


def reflected_within(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """`p` folded back into [lo, hi] per axis, as a point bouncing off the faces would be."""
    span = hi - lo
    m = np.mod(p - lo, 2.0 * span)
    return lo + np.where(m <= span, m, 2.0 * span - m)


@dataclass(frozen=True)
class Lane:
    """The line a mover moved along when it was last tracked: where it may come back along
    once it is out of view (a camera that looks ahead does not see it return from the side)."""

    id: int
    point_m: np.ndarray  # where it was last seen
    direction: np.ndarray  # unit, horizontal
    radius_m: float
    speed_m_s: float
    z_range_m: tuple[float, float]  # the heights its centre was seen at
    last_seen_s: float

    def distance_m(self, points_m: np.ndarray) -> np.ndarray:
        """Horizontal distance of each point from the lane's line."""
        rel = np.asarray(points_m, dtype=float)[:, :2] - self.point_m[:2]
        return np.abs(rel[:, 0] * self.direction[1] - rel[:, 1] * self.direction[0])

    def heading_deg(self, sign: float = 1.0) -> float:
        """ENU heading of looking along the lane (`sign` -1: the other way)."""
        return float(np.degrees(np.arctan2(sign * self.direction[1], sign * self.direction[0])))


LANE_MIN_SPEED_M_S = 0.1  # slower than this a mover has no lane (it is standing, or moves up and down)
TRAIL_SPACING_M = 0.25
MAX_TRAIL_POINTS = 4000
BACKFILL_S = 2.0  # how far back along its velocity a new track's trail reaches (see _backfill)


class Movers(NamedTuple):
    """Moving obstacles as the planning grid must see them (`with_moving_obstacles`):
    `now` where they are or just were, `trail` where they have been, with map frames."""

    now: list
    trail: list


class ObstacleTracker:
    """Tracks of moving obstacles from their detections.

    A track not detected for `forget_after_s` is dropped, unless the camera could not have
    seen it: predicted out of view (`update`'s `in_view`), it is kept, and predicted, for
    up to `out_of_view_s`. Why: a mover on a collision course with a vehicle that flies
    faster than it comes at a constant bearing, and at some speeds that bearing is just
    outside the camera's view. One such mover, seen for half a second 8 m away, was dropped
    2 s later and hit the vehicle 4 s after that, from 47-52 degrees off its heading
    (generated movers worlds, SITL x2, an 87-degree camera)."""

    def __init__(self, forget_after_s: float = 2.0, bounds_m=None, out_of_view_s: float = 8.0):
        self.tracks: dict[int, Track] = {}
        self.forget_after_s = forget_after_s
        self.out_of_view_s = out_of_view_s
        self.bounds_m = bounds_m  # the operating area, given to each track (`Track.predict`)
        # Where each mover has been seen, kept after its track is forgotten: the voxels it
        # left there are not walls (the camera may never look back to clear them). Each
        # point is [position, map frame]: until which map frame the mover was there.
        self.trails: dict[int, tuple[float, list[list]]] = {}
        self.lanes: dict[int, Lane] = {}  # each mover's line of motion when it was last tracked

    def update(self, time_s: float, detections, map_frame: int = 0, in_view=None) -> None:
        """Add detections made at `time_s`; `map_frame` is the last map frame that may show
        the movers where they are now (see `trail`). `in_view(point_m, radius_m)`: whether
        the camera would have detected a mover there at `time_s`; a track it would have, and
        did not, is dropped after `forget_after_s`, one it could not have is kept for
        `out_of_view_s` (without `in_view`: every track is dropped after `forget_after_s`)."""
        for det in detections:
            track = self.tracks.get(det.id)
            if track is None:
                track = self.tracks[det.id] = Track(det.id, float(det.radius_m), first_map_frame=int(map_frame),
                                                    bounds_m=self.bounds_m)
            track.add(time_s, det.position_m)
            radius, trail = self.trails.setdefault(det.id, (float(det.radius_m), []))
            p = np.asarray(det.position_m, dtype=float)
            if trail and np.linalg.norm(p - trail[-1][0]) < TRAIL_SPACING_M:
                trail[-1][1] = max(trail[-1][1], int(map_frame))  # still here
            elif len(trail) < MAX_TRAIL_POINTS:
                trail.append([p, int(map_frame)])
            if len(track.history) == 3 and trail:
                self._backfill(track, trail)
            self._remember_lane(track)
        for ident in [i for i, tr in self.tracks.items() if self._gone(tr, time_s, in_view)]:
            del self.tracks[ident]  # not seen for a while where it could have been: no longer predicted

    def _gone(self, track: Track, time_s: float, in_view) -> bool:
        unseen_s = time_s - track.history[-1][0]
        if unseen_s <= self.forget_after_s:
            return False
        if in_view is None or unseen_s > self.out_of_view_s or len(track.history) < 3:
            return True
        return bool(in_view(track.predict(time_s), track.radius_m))

    def _remember_lane(self, track: Track) -> None:
        if len(track.history) < 3:
            return
        v = track.velocity_m_s
        speed = float(np.hypot(v[0], v[1]))
        if speed < LANE_MIN_SPEED_M_S:
            return
        t, p = track.history[-1]
        heights = [float(h[1][2]) for h in track.history]
        old = self.lanes.get(track.id)
        if old is not None:
            heights += list(old.z_range_m)
        self.lanes[track.id] = Lane(track.id, p.copy(), np.array([v[0], v[1]]) / speed, track.radius_m, speed,
                                    (min(heights), max(heights)), float(t))

    def lost_lanes(self, now_s: float, memory_s: float, unseen_s: float = 0.5) -> list[Lane]:
        """The lanes of movers seen within `memory_s` but not for `unseen_s`: out of view."""
        return [lane for lane in self.lanes.values()
                if unseen_s < now_s - self._last_seen_s(lane) <= memory_s]

    def _last_seen_s(self, lane: Lane) -> float:
        track = self.tracks.get(lane.id)
        return max(lane.last_seen_s, track.history[-1][0]) if track is not None else lane.last_seen_s

    def _backfill(self, track: Track, trail: list) -> None:
        """Once a track's velocity is known, add where it came from to its trail.

        A detection is the obstacle's centre in view; its near surface is in the depth
        frames earlier (a 1.5 m cylinder's edge, seconds before its centre: measured in
        dynamic-down-2d), and those voxels are not walls either. Back along the estimated
        velocity for `BACKFILL_S`, valid up to the first detection's map frame."""
        v = track.velocity_m_s
        speed = float(np.linalg.norm(v))
        if speed < 0.05:
            return
        _, first_p = track.history[0]
        frame = track.first_map_frame
        steps = np.arange(TRAIL_SPACING_M, speed * BACKFILL_S + 1e-9, TRAIL_SPACING_M) / speed
        trail[:0] = [[first_p - v * dt, frame] for dt in steps[::-1]][: max(MAX_TRAIL_POINTS - len(trail), 0)]

    def trusted(self) -> list[Track]:
        return [t for t in self.tracks.values() if len(t.history) >= 3]  # enough to trust a velocity

    def threatens(self, point_m: np.ndarray, now_s: float, robot_radius_m: float, margin_m: float,
                  lookahead_s: float = 4.0, step_s: float = 0.1) -> Track | None:
        """The first track predicted to pass too close to a vehicle holding at `point_m`."""
        times = np.arange(now_s, now_s + lookahead_s, step_s)
        for track in self.trusted():
            obstacle = np.array([track.predict(t) for t in times])
            gap = np.linalg.norm(obstacle - point_m, axis=1) - track.radius_m - robot_radius_m
            if (gap < margin_m).any():
                return track
        return None

    def current(self, now_s: float) -> list[tuple[np.ndarray, float]]:
        """Where each tracked obstacle is predicted to be now and where it was just seen,
        with its radius (recent tracks count even before their velocity is trusted)."""
        out = []
        for t in self.tracks.values():
            out += [(p, t.radius_m) for _, p in t.history]
            # (not where a track kept out of view is predicted to be: the voxels there are
            # taken out of the map, and a wrong prediction must not take a wall out with them)
            if len(t.history) >= 3 and now_s - t.history[-1][0] <= self.forget_after_s:
                out.append((t.predict(now_s), t.radius_m))
        return out

    def trail(self) -> list[tuple[np.ndarray, float, int]]:
        """Everywhere a mover has been seen: (centre, radius, last map frame it was there).
        The voxels it left there are its trail, not walls, unless the map has observed them
        again since (a wall the mover passed)."""
        return [(p, radius, frame) for radius, points in self.trails.values() for p, frame in points]

    def snapshot(self, now_s: float) -> "Movers":
        return Movers(self.current(now_s), self.trail())

    def swept(self, now_s: float, horizon_s: float = 4.0, step_s: float = 0.2) -> list[tuple[np.ndarray, float]]:
        """Each trusted track's predicted centres over the horizon, with its radius."""
        times = np.arange(now_s, now_s + horizon_s + 1e-9, step_s)
        return [(np.array([t.predict(x) for x in times]), t.radius_m) for t in self.trusted()]

    def conflict(self, trajectory: Trajectory, trajectory_t0: float, now_s: float, robot_radius_m: float,
                 margin_m: float, lookahead_s: float = 4.0, step_s: float = 0.1,
                 resume_from_rate: float = 1.0, ramp_s: float = 0.0, anywhere_up_to: bool = False) -> Track | None:
        """The first track predicted to come too close to the vehicle within `lookahead_s`.

        `resume_from_rate`, `ramp_s`: a held trajectory resumes at that share of its speed and
        takes `ramp_s` to be back at full speed (the flight's acceleration limit), so the
        vehicle is where that slower start takes it, not where the trajectory's own clock
        would: taken at full speed at once, a wait ended as "passed" with the mover still
        coming, and the vehicle, crawling off, met it (2 generated movers worlds).
        `anywhere_up_to`: the vehicle counts as anywhere along the trajectory from where it
        is to where it would be at each time, for deciding to move off a hold: it has
        started slower than any trajectory clock says (1 m in 2.8 s, into a mover, after a
        wait ended as "passed" on the ramp alone)."""
        if not self.tracks:
            return None
        times = np.arange(now_s, now_s + lookahead_s, step_s)
        dt = times - now_s
        r0 = float(np.clip(resume_from_rate, 0.0, 1.0))
        if r0 < 1.0 and ramp_s > 0:
            ramp = np.minimum(dt, ramp_s)
            tau = r0 * ramp + (1.0 - r0) * ramp ** 2 / (2.0 * ramp_s) + np.maximum(dt - ramp_s, 0.0)
        else:
            tau = dt
        base = now_s - trajectory_t0
        vehicle = np.array([trajectory.sample(base + x).position_m for x in tau])
        for track in self.trusted():
            obstacle = np.array([track.predict(t) for t in times])
            if anywhere_up_to:
                # The vehicle may be anywhere from where it is to where it would be by then
                # (a slower start, a rate held down for unseen space): the nearest of those.
                d = np.linalg.norm(vehicle[None, :, :] - obstacle[:, None, :], axis=2)
                reach = np.arange(len(times))[None, :] <= np.arange(len(times))[:, None]
                near = np.where(reach, d, np.inf).min(axis=1)
            else:
                near = np.linalg.norm(vehicle - obstacle, axis=1)
            gap = near - track.radius_m - robot_radius_m
            if (gap < margin_m).any():
                return track
        return None


def evasion_targets(track: Track, position_m: np.ndarray, now_s: float, clearance_m: float,
                    velocity_m_s: np.ndarray | None = None, accel_m_s2: float = 1.5,
                    prefer_direction: np.ndarray | None = None) -> list[np.ndarray]:
    """Points `clearance_m` beyond the obstacle's predicted line, perpendicular to its motion:
    to either side, above and below; the caller keeps the first one its map says is free.

    They come soonest reached first, from `velocity_m_s` within `accel_m_s2` (`reach_time_s`),
    except that one along `prefer_direction` (the side taken from this mover a moment ago)
    comes first. Without a velocity, the side the vehicle is on comes first.

    Why: a vehicle crossing a mover's lane at 0.9 m/s, 0.1-0.3 m past its line, was sent back
    to "its" side, then forward, then back as the fitted velocity tilted the line, and was hit
    1.8 s after it saw the mover (PX4 SIH, indoor-dynamic-3d, astar, at 5815442): the side its
    momentum carries it to is reached sooner, and a side once taken is kept."""
    o = track.predict(now_s)
    u = track.velocity_m_s
    speed = float(np.linalg.norm(u))
    if speed < 0.05:  # not moving: step directly away from it
        away = position_m - o
        n = away / max(np.linalg.norm(away), 1e-9)
        return [o + n * clearance_m]
    u = u / speed
    rel = position_m - o
    perp = rel - u * float(rel @ u)  # the vehicle's offset from the obstacle's line
    side = np.cross(u, [0.0, 0.0, 1.0])
    if np.linalg.norm(side) < 1e-6:  # a vertical mover: any horizontal direction is across it
        side = np.array([1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    if float(perp @ side) < 0:
        side = -side
    up = np.cross(side, u)
    up = up if up[2] >= 0 else -up
    nearest_on_line = o + u * float(rel @ u)
    out = []
    for direction in (side, -side, up, -up):
        # keep the offset across `direction`, set the one along it to the clearance
        keep = perp - direction * float(perp @ direction)
        out.append(nearest_on_line + keep + direction * clearance_m)
    if velocity_m_s is None and prefer_direction is None:
        return out
    v = np.zeros(3) if velocity_m_s is None else np.asarray(velocity_m_s, dtype=float)

    def key(target):
        step = target - position_m
        preferred = prefer_direction is not None and float(step @ prefer_direction) > \
            0.7 * float(np.linalg.norm(step)) * float(np.linalg.norm(prefer_direction))
        return (not preferred, reach_time_s(step, v, accel_m_s2))

    return sorted(out, key=key)  # (stable: ties keep the vehicle's own side first)


def reach_time_s(step_m: np.ndarray, velocity_m_s: np.ndarray, accel_m_s2: float) -> float:
    """How long a vehicle moving at `velocity_m_s` takes to cover `step_m`, accelerating at
    `accel_m_s2` along it from the start (the velocity across the step is ignored): moving
    the other way, it first stops."""
    d = float(np.linalg.norm(step_m))
    if d < 1e-9:
        return 0.0
    v = float(np.asarray(velocity_m_s, dtype=float) @ (step_m / d))
    a = max(float(accel_m_s2), 1e-6)
    return (math.sqrt(v * v + 2.0 * a * d) - v) / a
