"""Quadrotor dynamics and a PX4-like position/velocity controller (pure: no I/O, time as input).

The model is the one most multirotor simulators reduce to: the controller asks for an
acceleration; the attitude that produces it is tracked with a first-order lag (as the
dissertation's simplified model, Eq. 5.6, treats the velocity response), tilt and
collective thrust are limited, linear drag and gravity act, the ground stops the vehicle.
Everything is in the world's ENU frame, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float = 1.5
    max_thrust_to_weight: float = 2.0
    max_tilt_deg: float = 35.0
    attitude_time_constant_s: float = 0.12
    yaw_rate_max_deg_s: float = 90.0
    drag_per_s: float = 0.25  # linear drag acceleration per m/s of airspeed
    max_speed_m_s: float = 3.0  # controller's horizontal speed limit
    max_climb_m_s: float = 1.5
    max_descent_m_s: float = 1.0
    position_gain: float = 1.0  # 1/s, position error -> velocity
    velocity_gain: float = 2.5  # 1/s, velocity error -> acceleration
    velocity_integral_gain: float = 1.0  # 1/s^2, removes the steady error drag and wind leave
    integral_limit_m_s2: float = 2.0
    # PX4's estimate moves under its controller (GPS corrections): modelled as a bias on the
    # velocity the controller sees, an Ornstein-Uhlenbeck process per axis (std m/s, time
    # constant s). The vehicle then wanders from a fixed setpoint as PX4 SIH does (0 = exact).
    estimate_bias_xy_m_s: float = 0.0
    estimate_bias_z_m_s: float = 0.0
    estimate_bias_tau_s: float = 3.0


# The response of PX4 SIH (PX4-Autopilot a70a558, default parameters), as Trilha's manoeuvre
# sequence measured it (`companion.response`, `trilha bench response`): MPC_XY_P 0.95,
# MPC_XY_VEL_P_ACC 1.8, MPC_XY_VEL_I_ACC 0.4, MPC_TILTMAX_AIR 45, and a fixed setpoint held
# within 0.5-0.6 m (p95) by its estimate. The default of Trilha's SITL. (An attitude time
# constant of 0.2 s fits six recorded PX4 runs of that sequence better, `scripts/
# fit_sitl_response.py`: turns and stops at p95 0.21 and 0.31 m against PX4's 0.28 and 0.46 m,
# where 0.12 s gives 0.14 and 0.27 m; but with the companion's outer loop it flew 1.7-2.1 m/s
# on a 1 m/s plan at x2 and hit a wall in 1 of 4 flights, which PX4 at x1 does not: kept out.)
PX4_SIH = VehicleParams(max_tilt_deg=45.0, position_gain=0.95, velocity_gain=1.8, velocity_integral_gain=0.4,
                        max_speed_m_s=5.0, max_climb_m_s=3.0, max_descent_m_s=1.5,
                        estimate_bias_xy_m_s=0.25, estimate_bias_z_m_s=0.12, estimate_bias_tau_s=3.0)
# The SITL before it was calibrated: a vehicle that follows its setpoints within centimetres.
IDEAL = VehicleParams()
RESPONSES = {"px4": PX4_SIH, "ideal": IDEAL}


@dataclass
class VehicleState:
    position_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # Attitude in the body FLU frame (x forward, y left, z up): roll about x (positive =
    # right side down), pitch about y (positive = nose down, thrust tilted forward),
    # yaw = ENU heading (0 = east, counter-clockwise). MAVLink's FRD/NED angles are
    # roll, -pitch and 90 deg - yaw; the endpoint converts.
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    thrust_fraction: float = 0.0  # collective thrust / max thrust, 0..1
    on_ground: bool = True

    def copy(self) -> "VehicleState":
        return VehicleState(self.position_m.copy(), self.velocity_m_s.copy(), self.roll_rad, self.pitch_rad,
                            self.yaw_rad, self.thrust_fraction, self.on_ground)


@dataclass(frozen=True)
class Setpoint:
    """What the controller should track; None fields are ignored (PX4's type_mask)."""

    position_m: np.ndarray | None = None
    velocity_m_s: np.ndarray | None = None
    acceleration_m_s2: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def controller_acceleration(state: VehicleState, sp: Setpoint, p: VehicleParams,
                            integral: np.ndarray | None = None, dt: float = 0.0) -> np.ndarray:
    """Cascaded P position / PI velocity loop with feed-forward, as PX4's multicopter controller.

    Axes without a position setpoint use the velocity setpoint (0 if none), so a
    velocity-only setpoint flies at that velocity and a position-only one stops there.
    `integral` (3,) is the velocity loop's integrator, updated in place over `dt`.
    """
    vel_sp = np.zeros(3) if sp.velocity_m_s is None else np.where(np.isnan(sp.velocity_m_s), 0.0, sp.velocity_m_s)
    if sp.position_m is not None:
        err = np.where(np.isnan(sp.position_m), 0.0, sp.position_m - state.position_m)
        vel_sp = vel_sp + p.position_gain * err
    horizontal = np.linalg.norm(vel_sp[:2])
    if horizontal > p.max_speed_m_s:
        vel_sp[:2] *= p.max_speed_m_s / horizontal
    vel_sp[2] = float(np.clip(vel_sp[2], -p.max_descent_m_s, p.max_climb_m_s))
    err_v = vel_sp - state.velocity_m_s
    acc = p.velocity_gain * err_v
    if integral is not None:
        if not state.on_ground:
            integral += p.velocity_integral_gain * err_v * dt
            np.clip(integral, -p.integral_limit_m_s2, p.integral_limit_m_s2, out=integral)
        else:
            integral[:] = 0.0
        acc = acc + integral
    if sp.acceleration_m_s2 is not None:
        acc = acc + np.where(np.isnan(sp.acceleration_m_s2), 0.0, sp.acceleration_m_s2)
    return acc


def step(state: VehicleState, acc_cmd: np.ndarray, yaw_target: float | None, yaw_rate: float | None,
         dt: float, p: VehicleParams, armed: bool, wind_m_s: np.ndarray | None = None) -> VehicleState:
    """Advance the vehicle by `dt` seconds toward the commanded acceleration (ENU)."""
    s = state.copy()
    if not armed:
        s.thrust_fraction = 0.0
        acc_cmd = np.array([0.0, 0.0, -GRAVITY_M_S2])
    # Desired specific force (thrust direction) = commanded acceleration + gravity.
    f = np.asarray(acc_cmd, dtype=float) + np.array([0.0, 0.0, GRAVITY_M_S2])
    f[2] = max(f[2], 0.1 * GRAVITY_M_S2) if armed else max(f[2], 0.0)
    max_tilt = math.radians(p.max_tilt_deg)
    horizontal = math.hypot(f[0], f[1])
    if horizontal > f[2] * math.tan(max_tilt):  # keep altitude, give up horizontal authority
        scale = f[2] * math.tan(max_tilt) / horizontal
        f[0] *= scale
        f[1] *= scale
    f_norm = float(np.linalg.norm(f))
    max_acc = p.max_thrust_to_weight * GRAVITY_M_S2
    thrust_cmd = min(f_norm, max_acc) / max_acc if armed else 0.0
    # Tilt that points the thrust along f, in the body's yaw frame (roll about x fwd, pitch about y left).
    cy, sy = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
    fwd = cy * f[0] + sy * f[1]
    left = -sy * f[0] + cy * f[1]
    pitch_cmd = math.atan2(fwd, f[2]) if armed else 0.0  # positive tilts thrust forward
    roll_cmd = math.atan2(-left, math.hypot(fwd, f[2])) if armed else 0.0
    alpha = 1.0 - math.exp(-dt / p.attitude_time_constant_s)
    s.roll_rad += alpha * (roll_cmd - s.roll_rad)
    s.pitch_rad += alpha * (pitch_cmd - s.pitch_rad)
    s.thrust_fraction += alpha * (thrust_cmd - s.thrust_fraction)
    if armed:
        max_rate = math.radians(p.yaw_rate_max_deg_s)
        if yaw_target is not None and not math.isnan(yaw_target):
            rate = float(np.clip(_wrap(yaw_target - s.yaw_rad) / 0.3, -max_rate, max_rate))
        elif yaw_rate is not None and not math.isnan(yaw_rate):
            rate = float(np.clip(yaw_rate, -max_rate, max_rate))
        else:
            rate = 0.0
        s.yaw_rad = _wrap(s.yaw_rad + rate * dt)
    # Thrust along the body z axis given the achieved attitude.
    thrust = s.thrust_fraction * max_acc
    cr, sr = math.cos(s.roll_rad), math.sin(s.roll_rad)
    cp, sp_ = math.cos(s.pitch_rad), math.sin(s.pitch_rad)
    body_fwd = sp_ * cr
    body_left = -sr
    up = cp * cr
    thrust_vec = thrust * np.array([cy * body_fwd - sy * body_left, sy * body_fwd + cy * body_left, up])
    air = s.velocity_m_s - (np.zeros(3) if wind_m_s is None else wind_m_s)
    acc = thrust_vec - p.drag_per_s * air - np.array([0.0, 0.0, GRAVITY_M_S2])
    s.velocity_m_s = s.velocity_m_s + acc * dt
    s.position_m = s.position_m + s.velocity_m_s * dt
    if s.position_m[2] <= 0.0:  # ground contact: no sinking, friction stops sliding
        s.position_m[2] = 0.0
        if s.velocity_m_s[2] < 0:
            s.velocity_m_s[2] = 0.0
        s.on_ground = thrust < GRAVITY_M_S2 * 1.001
        if s.on_ground:
            s.velocity_m_s[:] = 0.0
            s.roll_rad = s.pitch_rad = 0.0
    else:
        s.on_ground = False
    return s
