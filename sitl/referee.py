"""Ground truth of a flight, independent of what any companion believes (pure)."""

from __future__ import annotations

import math

import numpy as np

from mapping.world import Sphere, World
from sitl.autopilot import Autopilot


# The bounds are the operating area, which the vehicle must stay inside, the floor first;
# taking off from and landing on the ground are the only times it may come near that.
BOUNDS_EXEMPT_MODES = ("AUTO.READY", "AUTO.TAKEOFF", "AUTO.LAND", "AUTO.RTL")
# A touchdown in any mode (a companion lands under its own setpoints): coming down onto the
# floor no faster than this, and moving across no faster than that, is not a floor strike.
TOUCHDOWN_MAX_DESCENT_M_S = 0.5
TOUCHDOWN_MAX_ACROSS_M_S = 0.5
# ... begun within this much above the robot's radius off the floor, and over once it is that
# high again: a followed PX4's height estimate crept up 0.2 m/s on the ground after an
# OFFBOARD touchdown, to 0.44 m, and fell back (read as a climb, it made a floor strike).
TOUCHDOWN_ZONE_M = 0.5
# ... and over once it falls faster than this: begun slow in the zone, a drop onto the floor
# is a strike (a landing's last part under PX4 or the companion is at 0.3-0.7 m/s).
TOUCHDOWN_MAX_FALL_M_S = 1.0
# Judged by how its positions move, not by the velocity it reports: a followed PX4's velocity
# estimate carries a bias of up to 0.4 m/s that its positions do not show.
MOTION_SMOOTHING_S = 0.3
FACE_NAMES = ("west side", "east side", "south side", "north side", "floor", "ceiling")


class Referee:
    """Watches the true vehicle: collisions, clearance, path length, airborne time, modes."""

    def __init__(self, world: World, autopilot: Autopilot):
        self.world = world
        self.ap = autopilot
        self.collisions: list[dict] = []
        self.min_clearance_m = math.inf
        self.min_clearance_at: dict | None = None  # when, where, in which mode and to what
        self.path_length_m = 0.0
        self.airborne_s = 0.0
        self.modes: list[dict] = []
        self._last_pos = autopilot.state.position_m.copy()
        self._last_t = 0.0
        self._last_mode = None
        self._start_mah = autopilot.battery.used_mah
        self._risen = False  # above the ground by more than the robot radius since it left it
        self._touchdown = False  # coming down onto the floor at a landing's pace (`_touching_down`)
        self._motion_m_s = np.zeros(len(autopilot.state.position_m))

    def _dynamic_clearance(self, p: np.ndarray, t: float) -> tuple[float, object]:
        best, who = math.inf, None
        for dyn in self.world.dynamic_obstacles:
            shape = dyn.shape_at(t, self.world.bounds_min, self.world.bounds_max)
            d = float(shape.distance(p[None, :])[0]) if isinstance(shape, Sphere) else \
                float(np.linalg.norm(p[:2] - shape.center) - shape.radius)
            if d < best:
                best, who = d, dyn.id
        return best, who

    def check(self, t: float) -> None:
        s = self.ap.state
        p = s.position_m
        dt = t - self._last_t
        self._last_t = t
        if not s.on_ground:
            self.airborne_s += dt
        self.path_length_m += float(np.linalg.norm(p - self._last_pos))
        if dt > 0:  # the velocity its positions show, smoothed over `MOTION_SMOOTHING_S`
            share = min(1.0, dt / MOTION_SMOOTHING_S)
            self._motion_m_s = (1.0 - share) * self._motion_m_s + share * (p - self._last_pos) / dt
        self._last_pos = p.copy()
        if self.ap.mode != self._last_mode:
            self._last_mode = self.ap.mode
            self.modes.append({"t_s": round(t, 3), "mode": self.ap.mode.name})
        if s.on_ground and not self.ap.armed:
            return  # parked: its clearance is not a flight's
        static = float(self.world.clearance(p)[0]) if self.world.obstacles else math.inf
        face = None
        height = float(p[-1] - self.world.bounds_min[-1])
        if height > self.world.robot_radius_m + TOUCHDOWN_ZONE_M:
            self._touchdown = False
        if s.on_ground:
            self._risen = False
        elif self.ap.armed and height > self.world.robot_radius_m + 0.1:
            # Up and clear of the ground since it left it. Armed: a followed autopilot's
            # estimate can read 0.5 m up while it still stands on the ground, unarmed.
            self._risen = True
        if not s.on_ground and self.ap.mode.name not in BOUNDS_EXEMPT_MODES:
            gaps = np.concatenate([p[: self.world.dims] - self.world.bounds_min, self.world.bounds_max - p[: self.world.dims]])
            self._touchdown = self._touching_down(height)
            if not self._risen or self._touchdown:  # not the floor yet, or coming down onto it
                gaps[self.world.dims - 1] = np.inf
            which = int(np.argmin(gaps))
            if gaps[which] < static:
                static = float(gaps[which])
                face = FACE_NAMES[2 * (which % self.world.dims) + which // self.world.dims]
        dynamic, who = self._dynamic_clearance(p, t)
        radius = self.world.robot_radius_m
        clearance = min(static, dynamic) - radius
        if clearance >= self.min_clearance_m and (clearance > 0 or self.ap.crashed):  # nothing to record
            return
        kind = "moving obstacle " + str(who) if dynamic < static else \
            ("obstacle" if face is None else f"the {face} of the bounds")
        if clearance < self.min_clearance_m:
            self.min_clearance_m = clearance
            self.min_clearance_at = {"t_s": round(t, 3), "position": np.round(p, 3).tolist(),
                                     "mode": self.ap.mode.name, "to": kind}
        if clearance <= 0 and not self.ap.crashed:
            self.collisions.append({"t_s": round(t, 3), "position": np.round(p, 3).tolist(), "with": kind})
            self.ap.crash(f"COLLISION with {kind} at {np.round(p, 2).tolist()}")

    def _touching_down(self, height_m: float) -> bool:
        """Coming down onto the floor at a landing's pace: within `TOUCHDOWN_ZONE_M` above the
        robot's radius off it, descending not faster than `TOUCHDOWN_MAX_DESCENT_M_S` and
        across not faster than `TOUCHDOWN_MAX_ACROSS_M_S`; once so, until it moves across
        faster, falls faster than `TOUCHDOWN_MAX_FALL_M_S` or is out of that zone again (`check`): a followed autopilot's estimate
        wanders up and down on the ground until the autopilot says it landed."""
        v = self._motion_m_s
        across, up = float(np.linalg.norm(v[: self.world.dims - 1])), float(v[self.world.dims - 1])
        if across > TOUCHDOWN_MAX_ACROSS_M_S or up < -TOUCHDOWN_MAX_FALL_M_S:
            return False
        if self._touchdown:
            return True
        return height_m <= self.world.robot_radius_m + TOUCHDOWN_ZONE_M and -TOUCHDOWN_MAX_DESCENT_M_S <= up < -0.02

    def log_record(self) -> dict:
        s = self.ap.state
        return {
            "t_s": round(self.ap.time_s, 3),
            "position": np.round(s.position_m, 4).tolist(),
            "velocity": np.round(s.velocity_m_s, 4).tolist(),
            "attitude_deg": [round(math.degrees(a), 2) for a in (s.roll_rad, s.pitch_rad, s.yaw_rad)],
            "mode": self.ap.mode.name,
            "armed": self.ap.armed,
            "battery": round(self.ap.battery.remaining, 4),
        }

    def report(self) -> dict:
        return {
            "world": self.world.name,
            "sim_time_s": round(self.ap.time_s, 3),
            "collisions": self.collisions,
            "min_clearance_m": None if math.isinf(self.min_clearance_m) else round(self.min_clearance_m, 4),
            "min_clearance_at": self.min_clearance_at,
            "path_length_m": round(self.path_length_m, 3),
            "airborne_s": round(self.airborne_s, 3),
            "battery_used_mah": round(self.ap.battery.used_mah - self._start_mah, 2),
            "battery_remaining": round(self.ap.battery.remaining, 4),
            "modes": self.modes,
            "crashed": self.ap.crashed,
            "final_position": np.round(self.ap.state.position_m, 3).tolist(),
        }
