"""`trilha sitl --follow`: render and referee a vehicle flown by an external autopilot (asyncio edge).

Listens to the autopilot's ground-station stream (PX4 sends it to UDP 14550), places the
vehicle in the world (`sitl.follower`), renders the depth camera and the moving-obstacle
detections from its pose on the usual sensor stream, in the autopilot's own local frame
and clock, and referees collisions against the world. A frame is rendered only from a
pose that just arrived: when the autopilot falls silent the frames stop (and the companion
holds, as it does whenever its sensors go quiet), and the report says so.

With PX4 SIH's ground truth (`truth`) the camera renders from the truth; with
`vision_odometry` the follower is also the vehicle's tracking camera, sending PX4 drifting
visual odometry made from that truth (`sitl.visual_odometry`), as a vehicle flies indoors.
"""

from __future__ import annotations

import asyncio
import sys
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from scipy.spatial.transform import Rotation

from mapping.frames import ned_to_enu
from mapping.world import World
from sitl.follower import FollowedVehicle
from sitl.referee import Referee
from sitl.server import handle_signals, write_report
from sitl.truth import GroundTruth, TruthTrack, TruthVehicle, capture_at_estimate
from sitl.udp_link import UdpLink
from sitl.visual_odometry import OdometrySample, VisualOdometry

FOLLOWER_SYSTEM_ID, FOLLOWER_COMPONENT_ID = 254, mavlink.MAV_COMP_ID_MISSIONPLANNER
TELEMETRY_RATE_HZ = 50.0  # asked of the autopilot for LOCAL_POSITION_NED and ATTITUDE
LANDED_STATE_RATE_HZ = 10.0  # ... for EXTENDED_SYS_STATE
TARGET_RATE_HZ = 10.0  # ... and for POSITION_TARGET_LOCAL_NED
ODOMETRY_SETTLE_SAMPLES = 25  # a second of odometry (SIH's truth comes at 25 Hz) before the global origin
ODOMETRY_SETTLE_NO_STATUS_SAMPLES = 250  # ten seconds, from an autopilot that sends no ESTIMATOR_STATUS
ESTIMATOR_STATUS_RATE_HZ = 5.0
# The estimator's flags that say it has a horizontal velocity and a relative horizontal position.
ESTIMATOR_AIDED = mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_POS_HORIZ_REL
TRUTH_FRESH_S = 0.2  # wall seconds: an older ground truth is not rendered from (the estimate is)


@dataclass
class FollowConfig:
    follow: str = "udpin:127.0.0.1:14550"
    origin_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sensors: str = "tcp:127.0.0.1:5600"
    report: str | None = None
    camera_rate_hz: float = 15.0  # of the autopilot's clock
    camera_size: tuple[int, int] = (320, 240)
    renderer: str = "analytic"
    stale_after_s: float = 0.5  # wall seconds without a position: the autopilot is silent
    seed: int = 0
    # Where the autopilot's simulated ground truth arrives (PX4 SIH: HIL_STATE_QUATERNION to
    # udpin:127.0.0.1:19410). Given, the camera renders from the truth, its frames are placed
    # at the estimate (as the vehicle would place them), and the referee judges the truth.
    truth: str | None = None
    # With `truth`: also be the vehicle's visual odometry camera, sending PX4 drifting
    # ODOMETRY made from the truth (`sitl.visual_odometry`), as a tracking camera would.
    # PX4 must be booted to fuse it (`companion.px4_sitl.VISION_PARAMETERS`).
    vision_odometry: bool = False


def odometry_message(parser, time_usec: int, sample: OdometrySample, reset_counter: int = 0):
    """The MAVLink ODOMETRY message PX4's receiver turns into vehicle_visual_odometry."""
    nan = float("nan")
    pose_cov = [nan] * 21
    vel_cov = [nan] * 21
    # Upper-right triangle, row-major: x, y, z variances are entries 0, 6, 11; the angles unknown.
    pose_cov[0] = pose_cov[6] = pose_cov[11] = sample.position_variance_m2
    vel_cov[0] = vel_cov[6] = vel_cov[11] = sample.velocity_variance_m2_s2
    # The velocity goes in the body frame (child_frame_id BODY_FRD), which PX4 requires.
    w, x, y, z = sample.quaternion_wxyz
    v_body = Rotation.from_quat([x, y, z, w]).inv().apply(np.asarray(sample.velocity_ned_m_s, dtype=float))
    px, py, pz = (float(v) for v in sample.position_ned_m)
    return parser.odometry_encode(int(time_usec), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                  px, py, pz, [float(w), float(x), float(y), float(z)],
                                  float(v_body[0]), float(v_body[1]), float(v_body[2]), nan, nan, nan,
                                  pose_cov, vel_cov, reset_counter, mavlink.MAV_ESTIMATOR_TYPE_VIO, 100)


class Follower:
    def __init__(self, world: World, config: FollowConfig):
        if world.dims != 3:
            raise ValueError(f"{world.name} is a 2D world; the follower renders 3D worlds")
        self.world, self.config = world, config
        self.vehicle = FollowedVehicle(config.origin_enu)
        self.referee: Referee | None = None  # made at the first pose, so the flight starts there
        # With `truth`: the referee judges the truth; `estimate_referee` judges the estimate
        # only for a report that no truth ever arrived for. (The estimate's own clearance means
        # nothing then: the camera sees from the truth, so what the companion maps is placed
        # by the estimate, not where the world has it.)
        self.truth = GroundTruth(config.origin_enu) if config.truth else None
        self.estimate_referee: Referee | None = None
        self.truth_link: UdpLink | None = None
        self.truth_parser = mavlink.MAVLink(None)
        self.truth_parser.robust_parsing = True
        self._truth_wall: float | None = None
        self.truth_track = TruthTrack()
        if config.vision_odometry and not config.truth:
            raise ValueError("visual odometry is made from the autopilot's ground truth: give the truth's URL too")
        self.odometry = (VisualOdometry(np.random.default_rng(config.seed + 7919)) if config.vision_odometry
                         else None)
        self.odometry_sent = 0
        self._origin_sent = False
        self._aided_from: int | None = None  # odometry samples sent when the estimator first said it was aided
        self._origin_after: int | None = None  # odometry samples sent when the origin went out
        self.parser = mavlink.MAVLink(None, srcSystem=FOLLOWER_SYSTEM_ID, srcComponent=FOLLOWER_COMPONENT_ID)
        self.parser.robust_parsing = True
        self.link: UdpLink | None = None
        self.camera = None
        self.sensor_server = None
        self.frames_rendered = 0
        self.messages = 0
        self.bad_data = 0
        self.stale_events: list[dict] = []
        self._stale_since: float | None = None
        self._last_pose_wall: float | None = None
        self._next_frame_t = -np.inf
        self._render_due = False
        self._rates_asked = False
        self._stop: asyncio.Event | None = None
        self._wall_started = time.monotonic()

    def _log(self, text: str) -> None:
        print(f"sitl follow: {text}", file=sys.stderr)

    # --- incoming telemetry (sync, called from the datagram protocol) ----------------

    def _decoded(self, parser, data: bytes) -> list:
        """The messages in one datagram; what does not decode is counted as bad data."""
        try:
            messages = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            self.bad_data += 1
            return []
        good = [m for m in messages if m.get_type() != "BAD_DATA"]
        self.bad_data += len(messages) - len(good)
        self.messages += len(good)
        return good

    def _taken(self, take, msg, what: str = "") -> bool:
        """`take(msg)`'s answer; False, counted and logged, for a message that decodes but is unusable."""
        try:
            return bool(take(msg))
        except Exception as exc:
            self.bad_data += 1
            self._log(f"ignored {what}{msg.get_type()}: {exc}")
            return False

    def receive(self, data: bytes) -> None:
        for msg in self._decoded(self.parser, data):
            moved = self._taken(self.vehicle.on_message, msg)
            if self.vehicle.autopilot_id is not None and not self._rates_asked:
                self._ask_rates()
            if moved:
                self._on_pose()

    def _on_pose(self) -> None:
        now_wall = time.monotonic()
        if self._stale_since is not None:
            silent = now_wall - self._stale_since
            self.stale_events[-1]["resumed_after_s"] = round(silent + self.config.stale_after_s, 2)
            self._log(f"autopilot telemetry back after {silent + self.config.stale_after_s:.1f}s: rendering again")
            self._stale_since = None
        self._last_pose_wall = now_wall
        v = self.vehicle
        if self.truth is None:
            if self.referee is None:
                self.referee = Referee(self.world, v)
            self.referee.check(v.world_time_s)
        elif self.referee is None:  # no truth yet: judged at the estimate until one comes
            if self.estimate_referee is None:
                self.estimate_referee = Referee(self.world, v)
            self.estimate_referee.check(v.world_time_s)
        if v.time_s >= self._next_frame_t and not self._render_due:
            # Rendered once the datagrams at hand are read: after a stall, the telemetry
            # queued meanwhile is judged pose by pose but pictured only at its newest pose.
            # Frames of poses already past would reach the companion seconds late.
            self._render_due = True
            try:
                asyncio.get_running_loop().call_soon(self._render_newest)
            except RuntimeError:  # driven by hand, without an event loop: at once
                self._render_newest()

    def _render_newest(self) -> None:
        self._render_due = False
        self._next_frame_t = self.vehicle.time_s + 1.0 / self.config.camera_rate_hz
        self._render()

    def receive_truth(self, data: bytes) -> None:
        """Ground-truth datagrams: the referee judges the vehicle where it really is."""
        for msg in self._decoded(self.truth_parser, data):
            if not self._taken(self.truth.on_message, msg, "ground truth "):
                continue
            if self.odometry is not None:
                self._send_odometry()
            if not self.vehicle.has_pose:
                continue  # judged from the first estimate on, as without the truth
            self._truth_wall = time.monotonic()
            if self.referee is None:
                self.referee = Referee(self.world, TruthVehicle(self.truth, self.vehicle))
            self.referee.check(self.vehicle.world_time_s)
            self.truth_track.add(self.vehicle.world_time_s, self.truth.state, self.vehicle.state)

    def _send_odometry(self) -> None:
        """What the vehicle's tracking camera tells the autopilot at this truth sample."""
        if self.link is None or self.link.remote is None or self.vehicle.autopilot_id is None:
            return  # the autopilot is not heard yet
        truth = self.truth
        # The truth's local frame has its origin at the boot spot, as the autopilot's has.
        sample = self.odometry.sample(truth.state.position_m - truth.origin_enu, truth.state.velocity_m_s,
                                      truth.quaternion_wxyz)
        # Stamped on the autopilot's clock (SIH leaves the truth's own stamp at 0). PX4 stamps
        # it on arrival anyway while no TIMESYNC converges on this link (the follower answers none).
        self._send(odometry_message(self.parser, int(self.vehicle.time_s * 1e6), sample))
        self.odometry_sent += 1
        if not self._origin_sent and self._estimate_follows_odometry(sample):
            self._send_global_origin()

    def _estimate_follows_odometry(self, sample) -> bool:
        """Whether PX4's estimate has taken up the odometry: a second of it sent since the
        estimator said it has a horizontal position and velocity (ESTIMATOR_STATUS; without
        GPS, only the odometry gives them), and the estimate within 0.5 m of it. (The 0.5 m
        alone proves nothing at the boot spot, where both are near zero: on PX4, with the
        follower slow to start, the origin went out before EKF2 fused the odometry, and the
        estimate's height jumped by the home altitude, 489 m, 1 flight in 13.) An autopilot
        that never sends ESTIMATOR_STATUS gets the origin after `ODOMETRY_SETTLE_NO_STATUS_SAMPLES`."""
        if not self.vehicle.has_pose:
            return False
        if self.vehicle.estimator_flags is None:
            if self.odometry_sent < ODOMETRY_SETTLE_NO_STATUS_SAMPLES:
                return False
        elif self.vehicle.estimator_flags & ESTIMATOR_AIDED != ESTIMATOR_AIDED:
            self._aided_from = None
            return False
        else:
            if self._aided_from is None:
                self._aided_from = self.odometry_sent
            if self.odometry_sent - self._aided_from < ODOMETRY_SETTLE_SAMPLES:
                return False
        estimate_local_enu = self.vehicle.state.position_m - self.vehicle.origin_enu
        return float(np.linalg.norm(estimate_local_enu - ned_to_enu(sample.position_ned_m))) < 0.5

    def _send_global_origin(self) -> None:
        """Without GPS, EKF2 has a global position (which PX4's hold, take-off and landing need)
        only once told where its local origin is on the Earth, as a ground station does
        indoors: the boot spot. Once, and only after the estimate has taken up the odometry:
        set before EKF2 had aligned, the estimate's height jumped by the home altitude (489 m,
        in 3 flights and a boot; the vehicle's truth climbed into the ceiling); set once
        aligned, it has not (50 flights and a boot)."""
        lat, lon, alt = self.truth.anchor
        self._send(self.parser.set_gps_global_origin_encode(self.vehicle.autopilot_id[0], round(lat * 1e7),
                                                            round(lon * 1e7), round(alt * 1000)))
        self._origin_sent = True
        self._origin_after = self.odometry_sent

    def _truth_is_fresh(self) -> bool:
        return self._truth_wall is not None and time.monotonic() - self._truth_wall < TRUTH_FRESH_S

    def _render(self) -> None:
        if self.camera is None or self.sensor_server is None or not self.sensor_server.has_clients():
            return
        if self._truth_is_fresh():
            captured = capture_at_estimate(self.camera, self.truth.state, self.vehicle.state, self.vehicle.world_time_s)
        else:
            captured = self.camera.capture(self.vehicle.state, self.vehicle.world_time_s)
        frame = self.vehicle.to_local(captured)
        self.frames_rendered += 1
        asyncio.get_running_loop().create_task(self.sensor_server.publish(frame))

    def _ask_rates(self) -> None:
        """Ask for position and attitude at 50 Hz (PX4's GCS stream sends them slower), the
        landed state at 10 Hz (a landing is known from it before the next 1 Hz HEARTBEAT)
        and the controller's target at 10 Hz, addressed to the autopilot's own component,
        as the protocol wants."""
        self._rates_asked = True
        system, component = self.vehicle.autopilot_id
        for message_id, rate_hz in ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, TELEMETRY_RATE_HZ),
                                    (mavlink.MAVLINK_MSG_ID_ATTITUDE, TELEMETRY_RATE_HZ),
                                    (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, LANDED_STATE_RATE_HZ),
                                    (mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, TARGET_RATE_HZ),
                                    (mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, ESTIMATOR_STATUS_RATE_HZ)):
            self._send(self.parser.command_long_encode(system, component, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                       message_id, 1e6 / rate_hz, 0, 0, 0, 0, 0))

    def _send(self, message) -> None:
        if self.link is not None:
            self.link.send(message.pack(self.parser))

    # --- the loop --------------------------------------------------------------------

    async def _heartbeats(self) -> None:
        while True:
            self._send(self.parser.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE))
            await asyncio.sleep(1.0)

    async def _watch_staleness(self) -> None:
        while True:
            await asyncio.sleep(0.05)
            last = self._last_pose_wall
            if last is None or self._stale_since is not None:
                continue
            silent = time.monotonic() - last
            if silent > self.config.stale_after_s:
                self._stale_since = time.monotonic()
                self.stale_events.append({"autopilot_time_s": round(self.vehicle.time_s, 3),
                                          "wall_s": round(time.monotonic() - self._wall_started, 3)})
                self._log(f"autopilot telemetry stale (no position for {silent:.1f}s): not rendering")

    async def run(self) -> dict:
        self._stop = asyncio.Event()
        handle_signals(self._stop, self._write_report if self.config.report else None)
        # Answer (heartbeats, rate requests) where the autopilot speaks from, until it is known.
        self.link = UdpLink(self.config.follow, lambda data, addr: self.receive(data),
                            learn_remote=lambda link: link.remote is None or self.vehicle.autopilot_id is None)
        self.link.start()
        if self.truth is not None:
            self.truth_link = UdpLink(self.config.truth, lambda data, addr: self.receive_truth(data))
            self.truth_link.start()
        from sitl.camera import DepthCamera
        from sitl.sensor_server import SensorServer

        self.camera = DepthCamera(self.world, size=self.config.camera_size, rng=np.random.default_rng(self.config.seed),
                                  renderer=self.config.renderer)
        self.sensor_server = SensorServer(self.config.sensors)
        await self.sensor_server.start()
        origin = np.round(self.vehicle.origin_enu, 3).tolist()
        self._log(f"following {self.config.follow} in {self.world.name}, local origin at {origin}; "
                  f"sensors {self.config.sensors}")
        tasks = [asyncio.create_task(self._heartbeats()), asyncio.create_task(self._watch_staleness())]
        try:
            await self._stop.wait()
        finally:
            for task in tasks:
                task.cancel()
            await self.sensor_server.stop()
            for link in (self.link, self.truth_link):
                if link is not None:
                    link.close()
        return self._write_report()

    def report(self) -> dict:
        # Judged at the truth when it came; without it (none given, or none arrived) at the estimate.
        judge = self.referee if self.referee is not None else self.estimate_referee
        if judge is not None:
            out = judge.report()
        else:
            out = {"world": self.world.name, "collisions": [], "min_clearance_m": None, "crashed": False}
        wall = max(time.monotonic() - self._wall_started, 1e-9)
        out["followed"] = self.config.follow
        out["origin_enu"] = np.round(self.vehicle.origin_enu, 3).tolist()
        out["autopilot"] = None if self.vehicle.autopilot_id is None else list(self.vehicle.autopilot_id)
        out["autopilot_time_s"] = round(self.vehicle.time_s, 3)
        out["real_time_factor"] = round(self.vehicle.world_time_s / wall, 2)
        out["depth_frames_sent"] = self.frames_rendered
        out["telemetry_stale"] = self.stale_events
        out["mavlink"] = {"received": self.messages, "bad_data": self.bad_data}
        out["events"] = self.vehicle.events
        if self.vehicle.targets:
            out["autopilot_targets"] = self.vehicle.targets  # t s, target xyz, velocity xyz (local ENU)
        if self.truth is not None:
            out["judged_at"] = "truth" if self.referee is not None else \
                f"the estimate: no ground truth arrived at {self.config.truth}"
            if self.referee is not None:  # the collisions seen at the truth
                out["events"] = self.vehicle.events + self.referee.ap.events
            out["estimate_error_m"] = self.truth_track.error_summary()
            out["truth_track"] = self.truth_track.rows
        if self.odometry is not None:  # what the tracking camera told the autopilot
            out["visual_odometry"] = {"sent": self.odometry_sent, "distance_m": round(self.odometry.distance_m, 2),
                                      "drift_m": round(float(np.linalg.norm(self.odometry.drift_enu_m)), 3),
                                      # when the global origin went out (samples sent), and on what
                                      "origin_after": self._origin_after,
                                      "estimator_status_heard": self.vehicle.estimator_flags is not None}
        return out

    def _write_report(self) -> dict:
        report = self.report()
        if self.config.report:
            write_report(self.config.report, report)
        return report
