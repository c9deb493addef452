"""Where a followed PX4 SIH vehicle really is, beside where its estimator says it is (pure, sync).

PX4's SIH streams its simulated ground truth as HIL_STATE_QUATERNION (25 Hz, to UDP
19410 for instance 0). Its estimate, which PX4 flies on and reports as
LOCAL_POSITION_NED, wanders from that truth (measured: median 0.44 m, p95 1.1 m, mostly
vertical). A real vehicle lives with exactly that: the camera sees from where it really
is, the companion places what it sees where the estimate says, and the walls are hit at
the truth. `GroundTruth` turns the stream into the world's ENU frame: the first sample is
taken where the vehicle stood at boot, which is the follower's local origin in the world.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mapping.frames import geodetic_to_enu, yaw_ned_to_enu
from mapping.sensor_wire import Detection
from sitl.vehicle import VehicleState


def euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of a body-FRD-to-NED quaternion, in MAVLink's ATTITUDE convention."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


class GroundTruth:
    """The truth of one vehicle from its HIL_STATE_QUATERNION stream, in world ENU."""

    def __init__(self, origin_enu):
        self.origin_enu = np.asarray(origin_enu, dtype=float)
        self.state = VehicleState(position_m=self.origin_enu.copy())
        self.anchor: tuple[float, float, float] | None = None  # lat, lon, alt of the first sample: the boot spot
        self.quaternion_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # body FRD to NED
        self.samples = 0

    @property
    def has_pose(self) -> bool:
        return self.samples > 0

    def on_message(self, msg) -> bool:
        """Update from one MAVLink message; True when it was a usable truth sample."""
        if msg.get_type() != "HIL_STATE_QUATERNION":
            return False
        lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0
        w, x, y, z = (float(q) for q in msg.attitude_quaternion)
        if not all(math.isfinite(v) for v in (lat, lon, alt, w, x, y, z)) or (lat == 0 and lon == 0):
            return False
        if self.anchor is None:
            self.anchor = (lat, lon, alt)
        self.state.position_m = self.origin_enu + geodetic_to_enu(lat, lon, alt, self.anchor)
        self.state.velocity_m_s = np.array([msg.vy, msg.vx, -msg.vz], dtype=float) / 100.0  # cm/s NED -> m/s ENU
        self.quaternion_wxyz = (w, x, y, z)
        roll, pitch, yaw = euler_from_quaternion(w, x, y, z)
        # FRD/NED to the SITL's FLU/ENU convention (see VehicleState), as the follower does for ATTITUDE.
        self.state.roll_rad, self.state.pitch_rad, self.state.yaw_rad = roll, -pitch, yaw_ned_to_enu(yaw)
        self.samples += 1
        return True


class TruthVehicle:
    """What `Referee` reads of a vehicle, at its truth: the position from `GroundTruth`, the
    rest (mode, arming, on the ground, battery) from the followed autopilot's telemetry."""

    def __init__(self, truth: GroundTruth, followed):
        self.truth, self.followed = truth, followed
        self.crashed = False
        self.events: list[str] = []

    @property
    def state(self) -> VehicleState:
        self.truth.state.on_ground = self.followed.state.on_ground
        return self.truth.state

    @property
    def time_s(self) -> float:
        return self.followed.time_s

    @property
    def mode(self):
        return self.followed.mode

    @property
    def armed(self) -> bool:
        return self.followed.armed

    @property
    def battery(self):
        return self.followed.battery

    def crash(self, text: str) -> None:
        self.crashed = True
        self.events.append(text)


class TruthTrack:
    """Truth beside estimate over a flight: the rows a report carries and the estimate's error."""

    def __init__(self):
        # world time s, truth xyz, estimate xyz, truth velocity xyz, estimate velocity xyz (world ENU)
        self.rows: list[list[float]] = []
        self._airborne_errors_m: list[float] = []

    def add(self, time_s: float, truth: VehicleState, estimate: VehicleState) -> None:
        self.rows.append([round(time_s, 3), *np.round(truth.position_m, 3).tolist(),
                          *np.round(estimate.position_m, 3).tolist(), *np.round(truth.velocity_m_s, 3).tolist(),
                          *np.round(estimate.velocity_m_s, 3).tolist()])
        if not estimate.on_ground:
            self._airborne_errors_m.append(float(np.linalg.norm(estimate.position_m - truth.position_m)))

    def error_summary(self) -> dict | None:
        """The estimate's distance from the truth while airborne: p50, p95, max (m)."""
        errors = np.asarray(self._airborne_errors_m)
        if not len(errors):
            return None
        return {"p50": round(float(np.percentile(errors, 50)), 3), "p95": round(float(np.percentile(errors, 95)), 3),
                "max": round(float(errors.max()), 3), "samples": int(len(errors))}


def capture_at_estimate(camera, truth_state: VehicleState, estimate_state: VehicleState, time_s: float):
    """A depth frame and detections seen from where the vehicle is, placed where it thinks it is."""
    depth, detections = camera.capture(truth_state, time_s)
    at_estimate = camera.pose(estimate_state)
    items = camera_at_estimate(depth.T_world_camera, at_estimate, detections.items)
    return replace(depth, T_world_camera=at_estimate), replace(detections, items=items)


def camera_at_estimate(T_truth: np.ndarray, T_estimate: np.ndarray, detections):
    """Detections rendered from the true camera pose, placed as the vehicle would place them:
    through its estimated camera pose (a detector measures relative to the camera)."""
    to_estimate = T_estimate @ np.linalg.inv(T_truth)
    out = []
    for d in detections:
        p = to_estimate @ np.append(np.asarray(d.position_m, dtype=float), 1.0)
        out.append(Detection(d.id, p[:3], d.radius_m))
    return tuple(out)
