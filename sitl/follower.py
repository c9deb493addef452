"""An external autopilot's vehicle, placed in a Trilha world from its telemetry (pure, sync).

`trilha sitl --follow` has no physics of its own: an autopilot (PX4's SITL, or a second
Trilha SITL) flies the vehicle, and this module turns the messages it streams to a ground
station (LOCAL_POSITION_NED, ATTITUDE, HEARTBEAT, EXTENDED_SYS_STATE, SYS_STATUS,
BATTERY_STATUS) into the state the camera renders from and the referee judges. The
autopilot's local frame has its origin where it booted; `origin_enu` says where that is in
the world (by default the ground under the world's start).

`FollowedVehicle` offers what `DepthCamera` and `Referee` read from an `Autopilot`:
`state`, `time_s`, `mode.name`, `armed`, `crashed`, `crash()`, `battery`, `home`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mapping.sensor_wire import DepthFrame, Detection, Detections
from sitl.autopilot import MAIN_AUTO, Mode
from mapping.frames import ned_to_enu, yaw_ned_to_enu
from sitl.vehicle import VehicleState


TOUCHDOWN_HEIGHT_M = 0.05  # landing, an estimate this near the ground (or below it) is a touch-down


@dataclass
class FollowedBattery:
    used_mah: float = 0.0
    remaining: float = 1.0  # 0..1, as the autopilot reports it


LANDING_MODES = ("AUTO.LAND", "AUTO.RTL")  # the modes that land, by `mode_name`


@dataclass(frozen=True)
class FollowedMode:
    name: str


def mode_name(custom_mode: int, base_mode: int) -> str:
    """PX4's mode name from HEARTBEAT's custom_mode (main << 16 | sub << 24), as `Autopilot` names them."""
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return "UNKNOWN"
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return Mode(main, sub if main == MAIN_AUTO else 0).name


class FollowedVehicle:
    def __init__(self, origin_enu):
        self.origin_enu = np.asarray(origin_enu, dtype=float)
        self.state = VehicleState(position_m=self.origin_enu.copy())
        self.home = self.origin_enu.copy()
        self.time_s = 0.0  # the autopilot's clock (time since its boot), seconds
        self.first_time_s: float | None = None  # ... when it was first heard: the world's t = 0
        self.armed = False
        self.mode = FollowedMode("UNKNOWN")
        self.crashed = False
        self.battery = FollowedBattery()
        self.events: list[str] = []
        self.autopilot_id: tuple[int, int] | None = None  # (system, component) of the autopilot
        self.poses = 0
        self.estimator_flags: int | None = None  # ESTIMATOR_STATUS flags, once heard
        self._landed_state: int | None = None
        self._parked_at: np.ndarray | None = None  # where the autopilot said it is on the ground
        # What the autopilot's controller is flying to (POSITION_TARGET_LOCAL_NED): autopilot
        # time s, position and velocity target, local ENU. Beside the companion's own log
        # of what it sent, it shows how late the setpoints arrive.
        self.targets: list[list[float]] = []

    @property
    def has_pose(self) -> bool:
        return self.poses > 0

    @property
    def world_time_s(self) -> float:
        """Time on the world's clock (moving obstacles start at 0 when the autopilot is first heard)."""
        return 0.0 if self.first_time_s is None else self.time_s - self.first_time_s

    def crash(self, text: str) -> None:
        """A collision the referee saw: recorded; the autopilot flies on (it is not ours to stop)."""
        self.crashed = True
        self.events.append(text)

    def on_message(self, msg) -> bool:
        """Update from one MAVLink message; True when it brought a new position."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.type == mavlink.MAV_TYPE_GCS:
                return False  # another ground station or companion on the same port
            self.autopilot_id = (msg.get_srcSystem(), msg.get_srcComponent())
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = FollowedMode(mode_name(msg.custom_mode, msg.base_mode))
            self._update_on_ground()
            return False
        if self.autopilot_id is not None and msg.get_srcSystem() != self.autopilot_id[0]:
            return False  # telemetry of some other system
        if kind == "LOCAL_POSITION_NED":
            self._clock(msg.time_boot_ms)
            if self._parked_at is None:
                self.state.position_m = self.origin_enu + ned_to_enu(np.array([msg.x, msg.y, msg.z]))
                self.state.velocity_m_s = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]))
            self.poses += 1
            self._update_on_ground()
            return True
        if kind == "ATTITUDE":
            self._clock(msg.time_boot_ms)
            # FRD/NED to the SITL's FLU/ENU convention (see VehicleState).
            self.state.roll_rad, self.state.pitch_rad = float(msg.roll), -float(msg.pitch)
            self.state.yaw_rad = yaw_ned_to_enu(float(msg.yaw))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            position = ned_to_enu(np.array([msg.x, msg.y, msg.z], dtype=float))
            velocity = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz], dtype=float))
            if np.all(np.isfinite(position)):
                self.targets.append([round(msg.time_boot_ms / 1000.0, 3), *np.round(position, 3).tolist(),
                                     *np.round(np.nan_to_num(velocity), 3).tolist()])
        elif kind == "EXTENDED_SYS_STATE":
            self._landed_state = int(msg.landed_state)
            if self._landed_state == mavlink.MAV_LANDED_STATE_LANDING and self.mode.name not in LANDING_MODES:
                # PX4 says it is landing before its next HEARTBEAT (1 Hz) names the mode: until
                # then the referee would count the descent to the floor as a collision (seen
                # on PX4: the floor "hit" at 0.29 m, 16 ms before AUTO.LAND was heard of).
                self.mode = FollowedMode("AUTO.LAND")
            self._update_on_ground()
        elif kind == "ESTIMATOR_STATUS":
            self.estimator_flags = int(msg.flags)
        elif kind == "SYS_STATUS" and msg.battery_remaining >= 0:
            self.battery.remaining = msg.battery_remaining / 100.0
        elif kind == "BATTERY_STATUS" and msg.current_consumed >= 0:
            self.battery.used_mah = float(msg.current_consumed)
        return False

    def _clock(self, time_boot_ms: int) -> None:
        t = time_boot_ms / 1000.0
        if self.first_time_s is not None and t < self.time_s - 5.0:
            self.events.append(f"the autopilot's clock went back from {self.time_s:.1f}s to {t:.1f}s (reboot?)")
            self.first_time_s = None
        if self.first_time_s is None:
            self.first_time_s, self.time_s = t, t
        self.time_s = max(self.time_s, t)  # messages of one instant may come slightly out of order

    def _update_on_ground(self) -> None:
        """On the ground by the autopilot's landed state (else: low and disarmed). A vehicle
        the autopilot says is on the ground stays where it was when it said so: PX4 SIH's
        position estimate wanders there by up to a metre (GPS), and that is not motion
        (one such drift, 0.8 m in the seconds before the disarm, took a landed vehicle into
        a block beside it)."""
        if self._landed_state is not None and self._landed_state != mavlink.MAV_LANDED_STATE_UNDEFINED:
            # Landing, with its estimate at the ground or below it, it is on the ground: PX4's
            # land detector says so seconds later, while its estimate slides on (0.9 m, into a
            # block beside the landing spot, with the estimate 0.28 m below the floor).
            touched = self._landed_state == mavlink.MAV_LANDED_STATE_LANDING \
                and self.state.position_m[2] - self.origin_enu[2] <= TOUCHDOWN_HEIGHT_M
            self.state.on_ground = self._landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND or touched
            if self.state.on_ground and self._parked_at is None and self.poses:
                self._parked_at = self.state.position_m.copy()
                self.state.velocity_m_s = np.zeros(3)
            elif not self.state.on_ground:
                self._parked_at = None
        else:  # no landed state: low, slow and disarmed is on the ground
            self.state.on_ground = not self.armed and self.state.position_m[2] - self.origin_enu[2] < 0.1

    # --- the camera's output in the autopilot's frame ---------------------------------

    def to_local(self, frame: tuple[DepthFrame, Detections]) -> tuple[DepthFrame, Detections]:
        """A (depth, detections) pair rendered in world coordinates, re-expressed in the
        autopilot's local frame and stamped with its clock: the companion never needs the
        world's coordinates."""
        depth, detections = frame
        T = np.array(depth.T_world_camera, dtype=float)
        T[:3, 3] -= self.origin_enu
        local_items = tuple(Detection(d.id, np.asarray(d.position_m, dtype=float) - self.origin_enu, d.radius_m)
                            for d in detections.items)
        return replace(depth, time_s=self.time_s, T_world_camera=T), Detections(self.time_s, local_items)


def open_field():
    """No world: an empty field around the local origin, where the vehicle starts (the
    `--world none` of a SITL that stands in for an autopilot that knows no world)."""
    from mapping.world import World

    return World(name="open field", dims=3, bounds_min=np.array([-1000.0, -1000.0, 0.0]),
                 bounds_max=np.array([1000.0, 1000.0, 200.0]), resolution_m=1.0, robot_radius_m=0.25,
                 start=np.array([0.0, 0.0, 2.5]), goal=np.array([0.0, 0.0, 2.5]), obstacles=(),
                 description="an open field: no obstacles, the vehicle at the local origin")


def parse_origin(text: str) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise ValueError
    except ValueError:
        raise ValueError(f"--origin expects X,Y,Z in metres (the world's ENU), got {text!r}") from None
    return np.array(values)
