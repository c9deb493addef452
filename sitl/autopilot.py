"""PX4-like flight modes, arming rules, battery and the referee's view (pure: time as input).

Modes are PX4's (custom_mode = main_mode << 16 | sub_mode << 24): AUTO.TAKEOFF,
AUTO.LOITER (hold, and where DO_REPOSITION sends it), AUTO.LAND, AUTO.RTL, OFFBOARD and
POSCTL (flown by hand from MANUAL_CONTROL sticks, as QGroundControl's virtual joystick
does). Commands return a MAV_RESULT so the MAVLink edge only translates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl.vehicle import Setpoint, VehicleParams, VehicleState, controller_acceleration, step

# PX4 main modes and AUTO sub modes (px4_custom_mode.h)
MAIN_MANUAL, MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 1, 3, 4, 6
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4

OFFBOARD_TIMEOUT_S = 0.5  # PX4's COM_OF_LOSS_T default
OFFBOARD_STREAM_S = 0.5  # setpoints must have arrived this recently to enter OFFBOARD
MANUAL_LOSS_S = 0.5  # PX4's COM_RC_LOSS_T default: sticks silent this long in POSCTL -> hold
STICK_DEADBAND = 0.05
LAND_DISARM_DELAY_S = 2.0  # PX4's COM_DISARM_LAND: it disarms this long after detecting the landing
MAX_REPOSITION_M = 10_000.0  # a go-to further than this from home is a typo, not a flight


@dataclass(frozen=True)
class Mode:
    main: int
    sub: int = 0

    @property
    def name(self) -> str:
        if self.main == MAIN_OFFBOARD:
            return "OFFBOARD"
        if self.main == MAIN_AUTO:
            return "AUTO." + {SUB_READY: "READY", SUB_TAKEOFF: "TAKEOFF", SUB_LOITER: "LOITER",
                              SUB_MISSION: "MISSION", SUB_RTL: "RTL", SUB_LAND: "LAND"}.get(self.sub, str(self.sub))
        return {MAIN_MANUAL: "MANUAL", MAIN_POSCTL: "POSCTL"}.get(self.main, f"MAIN{self.main}")

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)


HOLD = Mode(MAIN_AUTO, SUB_LOITER)
TAKEOFF = Mode(MAIN_AUTO, SUB_TAKEOFF)
LAND = Mode(MAIN_AUTO, SUB_LAND)
RTL = Mode(MAIN_AUTO, SUB_RTL)
OFFBOARD = Mode(MAIN_OFFBOARD)
POSCTL = Mode(MAIN_POSCTL)
ARMING_MODES = (HOLD, TAKEOFF, OFFBOARD, POSCTL)


@dataclass(frozen=True)
class Sticks:
    """Normalised MANUAL_CONTROL: forward, right, yaw in [-1, 1], throttle in [0, 1] (0.5 holds height)."""

    forward: float = 0.0
    right: float = 0.0
    throttle: float = 0.5
    yaw: float = 0.0

    @property
    def centred(self) -> bool:
        return max(abs(self.forward), abs(self.right), abs(self.throttle - 0.5) * 2, abs(self.yaw)) < STICK_DEADBAND


@dataclass(frozen=True)
class BatteryParams:
    capacity_mah: float = 5000.0
    voltage_full_v: float = 16.8
    voltage_empty_v: float = 13.2
    nominal_v: float = 14.8  # the dissertation's 4S pack
    idle_current_a: float = 1.0  # electronics, motors off (the dissertation's 1 A)
    full_thrust_current_a: float = 40.0


@dataclass
class Battery:
    params: BatteryParams = field(default_factory=BatteryParams)
    used_mah: float = 0.0
    current_a: float = 0.0

    def update(self, thrust_fraction: float, armed: bool, dt: float) -> None:
        p = self.params
        self.current_a = p.idle_current_a + (p.full_thrust_current_a * thrust_fraction ** 1.5 if armed else 0.0)
        self.used_mah += self.current_a * dt / 3.6

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.used_mah / self.params.capacity_mah)

    @property
    def voltage_v(self) -> float:
        p = self.params
        return p.voltage_empty_v + (p.voltage_full_v - p.voltage_empty_v) * self.remaining


@dataclass
class Event:
    time_s: float
    text: str
    severity: int = 6  # MAV_SEVERITY_INFO


class Autopilot:
    """The simulated flight controller: modes, commands, setpoint tracking, battery."""

    def __init__(self, start_enu: np.ndarray, params: VehicleParams | None = None,
                 battery: BatteryParams | None = None, default_takeoff_m: float | None = None,
                 rng: np.random.Generator | None = None):
        self.params = params or VehicleParams()
        self._rng = rng or np.random.default_rng(0)
        self._estimate_bias = np.zeros(3)  # see VehicleParams.estimate_bias_*
        start = np.asarray(start_enu, dtype=float)
        self.home = np.array([start[0], start[1], 0.0])
        self.state = VehicleState(position_m=self.home.copy())
        self.default_takeoff_m = float(default_takeoff_m if default_takeoff_m is not None else max(start[2], 1.0))
        self.battery = Battery(battery or BatteryParams())
        self.armed = False
        self.mode = HOLD
        self.crashed = False
        self._landed_at: float | None = None  # when a landing was detected, until it disarms
        self.events: list[Event] = []
        self._hold_point = self.home.copy()
        self._hold_yaw = 0.0
        self._target_alt = self.default_takeoff_m
        self._integral = np.zeros(3)
        self._offboard_sp: Setpoint | None = None
        self._offboard_sp_time = -math.inf
        self._sticks = Sticks()
        self._sticks_time = -math.inf
        self.time_s = 0.0

    # --- commands (MAV_RESULT) ---------------------------------------------------------

    def arm(self, arm: bool, force: bool = False) -> int:
        if arm:
            if self.armed:
                return ACCEPTED
            if self.crashed:
                return self._deny("Arming denied: vehicle crashed")
            if self.battery.remaining < 0.1 and not force:
                return self._deny("Arming denied: battery too low")
            if self.mode in (LAND, RTL) and not force:
                # PX4's words for it (a mode that forbids arming is a failed health check),
                # which is all a client gets after a landing, still in LAND.
                return self._deny("Arming denied: Resolve system health failures first")
            if self.mode not in ARMING_MODES and not force:
                return self._deny(f"Arming denied: not in a mode that allows it ({self.mode.name})")
            self.armed = True
            self._hold_point = self.state.position_m.copy()
            self._hold_yaw = self.state.yaw_rad
            self._event("Armed by external command")
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if not self.state.on_ground and not force:
            return self._deny("Disarming denied: vehicle is flying")
        self.armed = False
        self._event("Disarmed by external command")
        return ACCEPTED

    @property
    def armable(self) -> bool:
        """What PX4's pre-arm checks would say now (SYS_STATUS's PREARM_CHECK health bit)."""
        return not self.crashed and self.battery.remaining >= 0.1 and self.mode in ARMING_MODES

    def takeoff(self, altitude_m: float | None = None) -> int:
        if not self.armed:
            return self._deny("Takeoff denied: not armed")
        if self.crashed:
            return self._deny("Takeoff denied: vehicle crashed")
        self._target_alt = float(altitude_m) if altitude_m is not None and math.isfinite(altitude_m) and altitude_m > 0 \
            else self.default_takeoff_m
        self._hold_point = np.array([self.state.position_m[0], self.state.position_m[1], self._target_alt])
        self._hold_yaw = self.state.yaw_rad
        self._set_mode(TAKEOFF)
        return ACCEPTED

    def land(self) -> int:
        """Land where the vehicle is, as PX4's AUTO.LAND does (its land point is set on
        entering the mode). Left at the last hold point, a switch straight from OFFBOARD
        flew the descent back toward the take-off point, and into a block beside the goal."""
        if not self.armed:
            return self._deny("Land denied: not armed")
        if self.mode != LAND:
            self._hold_here()
        self._set_mode(LAND)
        return ACCEPTED

    def return_to_launch(self) -> int:
        if not self.armed:
            return self._deny("RTL denied: not armed")
        self._set_mode(RTL)
        return ACCEPTED

    def set_mode(self, mode: Mode) -> int:
        if mode == OFFBOARD:
            if self.time_s - self._offboard_sp_time > OFFBOARD_STREAM_S:
                return self._deny("Switching to OFFBOARD denied: no setpoints streaming")
            self._set_mode(OFFBOARD)
            return ACCEPTED
        if mode == HOLD:
            self._hold_here()
            self._set_mode(HOLD)
            return ACCEPTED
        if mode == POSCTL:
            if self.time_s - self._sticks_time > MANUAL_LOSS_S:
                return self._deny("Switching to Position mode denied: no manual control")
            self._hold_here()
            self._set_mode(POSCTL)
            return ACCEPTED
        if mode == TAKEOFF:
            return self.takeoff()
        if mode == LAND:
            return self.land()
        if mode == RTL:
            return self.return_to_launch()
        return UNSUPPORTED

    def reposition(self, target_m: np.ndarray, yaw_rad: float | None = None) -> int:
        """Fly to `target_m` (NaN components: keep the current one) and hold there (PX4's DO_REPOSITION)."""
        if not self.armed or self.state.on_ground:
            return self._deny("Reposition denied: not flying")
        if self.crashed:
            return self._deny("Reposition denied: vehicle crashed")
        target = np.where(np.isnan(target_m), self.state.position_m, target_m)
        if np.linalg.norm(target[:2] - self.home[:2]) > MAX_REPOSITION_M:
            return self._deny("Reposition denied: target too far from home")
        self._hold_point = np.array([target[0], target[1], max(target[2], 0.3)])
        if yaw_rad is not None and math.isfinite(yaw_rad):
            self._hold_yaw = float(yaw_rad)
        self._set_mode(HOLD)
        return ACCEPTED

    def manual_control(self, sticks: Sticks) -> None:
        self._sticks = sticks
        self._sticks_time = self.time_s

    def offboard_setpoint(self, sp: Setpoint) -> None:
        self._offboard_sp = sp
        self._offboard_sp_time = self.time_s

    def crash(self, text: str) -> None:
        if self.crashed:
            return
        self.crashed = True
        self.state.velocity_m_s[:] = 0.0  # the impact stops it; then it falls
        self._event(text, severity=2)  # MAV_SEVERITY_CRITICAL

    # --- time ------------------------------------------------------------------------

    def update(self, dt: float, wind_m_s: np.ndarray | None = None) -> None:
        """Advance the autopilot and the vehicle by `dt` seconds."""
        self.time_s += dt
        if self.crashed:
            # A crashed vehicle falls and stays down, motors off.
            self.armed = False
            self.state = step(self.state, np.zeros(3), None, None, dt, self.params, armed=False)
            self.battery.update(0.0, False, dt)
            return
        sp = self._current_setpoint()
        acc = controller_acceleration(self._estimated_state(dt), sp, self.params, self._integral, dt)
        self.state = step(self.state, acc, sp.yaw_rad, sp.yaw_rate_rad_s, dt, self.params, self.armed, wind_m_s)
        self.battery.update(self.state.thrust_fraction, self.armed, dt)
        self._transitions()

    def _current_setpoint(self) -> Setpoint:
        if self.mode == OFFBOARD:
            if self.time_s - self._offboard_sp_time > OFFBOARD_TIMEOUT_S:
                self._event("Offboard setpoints lost: switching to hold", severity=4)
                self._hold_here()
                self._set_mode(HOLD)
            elif self._offboard_sp is not None:
                return self._offboard_sp
        if self.mode == POSCTL:
            if self.time_s - self._sticks_time > MANUAL_LOSS_S:
                self._event("Manual control lost: switching to hold", severity=4)
                self._hold_here()
                self._set_mode(HOLD)
            else:
                return self._stick_setpoint()
        if self.mode == LAND:
            return Setpoint(position_m=np.array([self._hold_point[0], self._hold_point[1], np.nan]),
                            velocity_m_s=np.array([0.0, 0.0, -0.7]), yaw_rad=self._hold_yaw)
        if self.mode == RTL:
            p = self.state.position_m
            cruise = max(self.default_takeoff_m, p[2])
            if np.linalg.norm(p[:2] - self.home[:2]) > 0.3:
                return Setpoint(position_m=np.array([self.home[0], self.home[1], cruise]), yaw_rad=self._hold_yaw)
            return Setpoint(position_m=np.array([self.home[0], self.home[1], np.nan]),
                            velocity_m_s=np.array([0.0, 0.0, -0.7]), yaw_rad=self._hold_yaw)
        return Setpoint(position_m=self._hold_point, yaw_rad=self._hold_yaw)

    def _stick_setpoint(self) -> Setpoint:
        """POSCTL: sticks command velocity in the heading frame and yaw rate; centred sticks hold."""
        k, p = self._sticks, self.params
        if k.centred:
            return Setpoint(position_m=self._hold_point, yaw_rad=self._hold_yaw)
        yaw = self.state.yaw_rad
        fwd, right = k.forward * p.max_speed_m_s, k.right * p.max_speed_m_s
        climb = (k.throttle - 0.5) * 2
        climb *= p.max_climb_m_s if climb > 0 else p.max_descent_m_s
        velocity = np.array([fwd * math.cos(yaw) + right * math.sin(yaw), fwd * math.sin(yaw) - right * math.cos(yaw),
                             climb])
        self._hold_here()  # where the sticks are released is where it stops
        return Setpoint(velocity_m_s=velocity, yaw_rate_rad_s=-k.yaw * math.radians(p.yaw_rate_max_deg_s))

    def _transitions(self) -> None:
        s = self.state
        if self.mode == TAKEOFF and abs(s.position_m[2] - self._target_alt) < 0.15:
            self._event("Takeoff complete: holding")
            self._set_mode(HOLD)  # holding the take-off point, at the target altitude
        if self.mode in (LAND, RTL) and s.on_ground and self.armed and abs(s.velocity_m_s[2]) < 0.05:
            # Like PX4: detect the landing, disarm a little later, and stay in LAND (or RTL).
            if self._landed_at is None:
                self._landed_at = self.time_s
                self._event("Landing detected")
            elif self.time_s - self._landed_at >= LAND_DISARM_DELAY_S:
                self.armed = False
                self._landed_at = None
                self._event("Disarmed by landing")
                self._hold_here()
        elif self._landed_at is not None and not s.on_ground:
            self._landed_at = None

    # --- helpers ---------------------------------------------------------------------

    @property
    def reported_velocity_m_s(self) -> np.ndarray:
        """The velocity as the autopilot reports it (LOCAL_POSITION_NED): like PX4's, the one
        its controller holds, which the position it reports moves beyond by the estimate's
        bias (`VehicleParams.estimate_bias_*`). A companion can see that drift on the wire,
        as it can on PX4 (`companion.tracking_error.VelocityBiasEstimator`)."""
        return self.state.velocity_m_s + self._estimate_bias

    def _estimated_state(self, dt: float) -> VehicleState:
        """The state as the controller sees it: the velocity with the estimate's bias (airborne)."""
        p = self.params
        sigma = np.array([p.estimate_bias_xy_m_s, p.estimate_bias_xy_m_s, p.estimate_bias_z_m_s])
        if not sigma.any():
            return self.state
        if self.state.on_ground or not self.armed:
            self._estimate_bias[:] = 0.0
            return self.state
        a = np.exp(-dt / p.estimate_bias_tau_s)
        self._estimate_bias = a * self._estimate_bias + sigma * np.sqrt(1 - a * a) * self._rng.standard_normal(3)
        seen = self.state.copy()
        seen.velocity_m_s = seen.velocity_m_s + self._estimate_bias
        return seen

    def _hold_here(self) -> None:
        self._hold_point = self.state.position_m.copy()
        self._hold_yaw = self.state.yaw_rad

    def _set_mode(self, mode: Mode) -> None:
        if mode != self.mode:
            self.mode = mode
            self._event(f"Mode: {mode.name}")

    def _deny(self, text: str) -> int:
        self._event(text, severity=4)  # MAV_SEVERITY_WARNING
        return DENIED

    def _event(self, text: str, severity: int = 6) -> None:
        self.events.append(Event(self.time_s, text, severity))

    @property
    def landed(self) -> bool:
        return self.state.on_ground
