"""The SITL's MAVLink side: PX4's identity, messages and command answers (pymavlink).

This module turns MAVLink bytes into autopilot calls and autopilot state into MAVLink
bytes. It does no socket I/O itself: `server.py` feeds it datagrams and sends what it
returns. The ENU <-> NED conversion of the simulator lives here, at its MAVLink edge.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mapping.frames import enu_to_geodetic, enu_to_ned, geodetic_to_enu, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from sitl.autopilot import (ACCEPTED, DENIED, HOLD, LAND, MAIN_AUTO, MAIN_OFFBOARD, MAIN_POSCTL, OFFBOARD, POSCTL, RTL,
                            SUB_LAND, SUB_LOITER, SUB_RTL, SUB_TAKEOFF, TAKEOFF, UNSUPPORTED, Autopilot, Mode,
                            Sticks)
from sitl.estimate_error import EstimateError
from sitl.vehicle import Setpoint

SYSTEM_ID, COMPONENT_ID = 1, 1
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0, official release

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED
_IGNORE_POS = 0b111
_IGNORE_VEL = 0b111 << 3
_IGNORE_ACC = 0b111 << 6
_IGNORE_YAW = 1 << 10
_IGNORE_YAW_RATE = 1 << 11

DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 2.0,
    "BATTERY_STATUS": 1.0,
    "ATTITUDE": 20.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 10.0,
    "GPS_RAW_INT": 2.0,
    "HOME_POSITION": 0.5,
    "EXTENDED_SYS_STATE": 2.0,
}
_MESSAGE_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
_MESSAGE_IDS["AUTOPILOT_VERSION"] = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
_NAME_OF_ID = {v: k for k, v in _MESSAGE_IDS.items()}

PARAMS_DEFAULT = {
    "MIS_TAKEOFF_ALT": 2.5,
    "MPC_XY_VEL_MAX": 3.0,
    "COM_OF_LOSS_T": 0.5,
    "NAV_RCL_ACT": 0.0,
    "COM_RC_IN_MODE": 4.0,  # no RC needed
    "SYS_AUTOSTART": 4001.0,
}




@dataclass
class LinkCounters:
    received: int = 0
    bad_data: int = 0
    unknown: int = 0
    ignored: int = 0


@dataclass
class Schedule:
    period_s: dict = field(default_factory=lambda: {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()})
    next_s: dict = field(default_factory=dict)

    def due(self, now_s: float) -> list[str]:
        out = []
        for name, period in self.period_s.items():
            if period <= 0:
                continue
            if self.next_s.get(name, 0.0) <= now_s:
                out.append(name)
                self.next_s[name] = now_s + period
        return out


class MavlinkEndpoint:
    """Answers one or more MAVLink peers on behalf of an `Autopilot`."""

    def __init__(self, autopilot: Autopilot, home_lat_lon_alt: tuple[float, float, float],
                 on_log: Callable[[str], None] | None = None, position_noise_m: float = 0.0,
                 rng: np.random.Generator | None = None, estimate_error: EstimateError | None = None):
        self.ap = autopilot
        # The estimator between the controller and the world: reported = truth + error, and
        # absolute position targets are flown at target - error (None: the truth is reported).
        self.estimate_error = estimate_error
        self.position_noise_m = position_noise_m  # std dev of the reported position (seeded)
        self.rng = rng or np.random.default_rng(0)
        self.home = home_lat_lon_alt
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.parsers: dict = {}
        self.counters = LinkCounters()
        self.schedule = Schedule()
        self.params = dict(PARAMS_DEFAULT)
        self._sent_events = 0
        self._statustext_id = 0  # of the last text sent in chunks
        self.on_log = on_log or (lambda text: None)
        self.peers_seen: set = set()

    # --- incoming --------------------------------------------------------------------

    def receive(self, data: bytes, peer) -> list[bytes]:
        """Parse a datagram from `peer`; return the replies for it. Never raises on input."""
        parser = self.parsers.get(peer)
        if parser is None:
            parser = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
            parser.robust_parsing = True
            self.parsers[peer] = parser
        replies: list[bytes] = []
        try:
            messages = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            self.counters.bad_data += 1
            return replies
        for msg in messages:
            self.counters.received += 1
            try:
                replies += self._dispatch(msg)
            except Exception as exc:  # a message we could decode but not use: count it, go on
                self.counters.ignored += 1
                self.on_log(f"ignored {msg.get_type()}: {exc}")
        self.peers_seen.add(peer)
        return replies

    def _dispatch(self, msg) -> list[bytes]:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters.bad_data += 1
            return []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self._command(msg)
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(msg)
            return []
        if kind == "HEARTBEAT":
            return []
        if kind == "PING":
            return [self._pack(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))]
        if kind == "TIMESYNC":
            if msg.tc1 == 0:
                return [self._pack(self.mav.timesync_encode(int(self.ap.time_s * 1e9), msg.ts1))]
            return []
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value(name) for name in self.params]
        if kind == "PARAM_REQUEST_READ":
            name = msg.param_id if msg.param_index < 0 else list(self.params)[msg.param_index] \
                if msg.param_index < len(self.params) else None
            return [self._param_value(name)] if name in self.params else []
        if kind == "PARAM_SET":
            if msg.param_id in self.params and math.isfinite(msg.param_value):
                self.params[msg.param_id] = float(msg.param_value)
                self._apply_param(msg.param_id)
                return [self._param_value(msg.param_id)]
            return []
        if kind == "MISSION_REQUEST_LIST":
            return [self._pack(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                             getattr(msg, "mission_type", 0)))]
        if kind == "MANUAL_CONTROL":
            self._manual_control(msg)
            return []
        if kind in ("SYSTEM_TIME", "REQUEST_DATA_STREAM", "RC_CHANNELS_OVERRIDE"):
            return []
        self.counters.unknown += 1
        return []

    def _apply_param(self, name: str) -> None:
        if name == "MIS_TAKEOFF_ALT":
            self.ap.default_takeoff_m = max(self.params[name], 0.5)

    def _param_value(self, name: str) -> bytes:
        names = list(self.params)
        return self._pack(self.mav.param_value_encode(name.encode(), float(self.params[name]),
                                                      mavlink.MAV_PARAM_TYPE_REAL32, len(names), names.index(name)))

    def _ack(self, msg, result: int) -> bytes:
        return self._pack(self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                      msg.get_srcComponent()))

    def _command(self, msg) -> list[bytes]:
        if msg.target_system not in (0, SYSTEM_ID):
            return []
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        extra: list[bytes] = []
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self.ap.arm(p[0] >= 0.5, force=abs(p[1] - 21196) < 0.5)
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt = msg.param7 if msg.get_type() == "COMMAND_LONG" else msg.z
            rel = None
            if alt is not None and math.isfinite(alt):
                rel = alt - self.home[2]  # PX4: param7 is AMSL
                if rel <= 0 < alt <= 120:
                    rel = alt  # ArduPilot-minded clients (MAVProxy's "takeoff 2") send it relative
            result = self.ap.takeoff(rel)
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            result = self.ap.land()
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self.ap.return_to_launch()
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            result = self._set_mode(p[0], p[1], p[2])
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            name = _NAME_OF_ID.get(int(p[0]))
            result = ACCEPTED if name else UNSUPPORTED
            if name:
                extra.append(self.message(name))
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = ACCEPTED
            extra.append(self.message("AUTOPILOT_VERSION"))
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = _NAME_OF_ID.get(int(p[0]))
            if name is None or name == "AUTOPILOT_VERSION":
                result = UNSUPPORTED
            else:
                interval_us = p[1]
                if interval_us < 0:
                    self.schedule.period_s[name] = 0.0
                elif interval_us == 0:
                    self.schedule.period_s[name] = 1.0 / DEFAULT_RATES_HZ[name]
                else:
                    self.schedule.period_s[name] = max(interval_us / 1e6, 0.001)
                result = ACCEPTED
        elif cmd == mavlink.MAV_CMD_DO_REPOSITION:
            result = self._reposition(msg)
        elif cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0 and math.isfinite(p[1]):
                self.ap.params = _replace_speed(self.ap.params, float(p[1]))
                result = ACCEPTED
            else:
                result = DENIED
        else:
            result = UNSUPPORTED
        return [self._ack(msg, result), *extra]

    def _set_mode(self, base: float, main: float, sub: float) -> int:
        if not int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        main_i, sub_i = int(main), int(sub)
        if main_i == MAIN_OFFBOARD:
            return self.ap.set_mode(OFFBOARD)
        if main_i == MAIN_POSCTL:
            return self.ap.set_mode(POSCTL)
        if main_i == MAIN_AUTO:
            mode = {SUB_LOITER: HOLD, SUB_TAKEOFF: TAKEOFF, SUB_LAND: LAND, SUB_RTL: RTL}.get(sub_i)
            return self.ap.set_mode(mode) if mode else UNSUPPORTED
        return self.ap.set_mode(Mode(main_i, sub_i))

    def _manual_control(self, msg) -> None:
        """MANUAL_CONTROL as QGroundControl sends it: x pitch, y roll, r yaw in +-1000, z throttle 0..1000."""
        if msg.target not in (0, SYSTEM_ID):
            return
        values = (msg.x, msg.y, msg.z, msg.r)
        if not all(-1000 <= v <= 1000 for v in values):
            self.counters.ignored += 1
            return
        self.ap.manual_control(Sticks(forward=msg.x / 1000, right=msg.y / 1000,
                                      throttle=min(max(msg.z / 1000, 0.0), 1.0), yaw=msg.r / 1000))

    def _reposition(self, msg) -> int:
        """DO_REPOSITION: latitude/longitude (NaN or 0 keeps the current one), altitude AMSL
        (or relative to home in a *_RELATIVE_ALT frame), yaw in degrees (NaN keeps it)."""
        if msg.get_type() == "COMMAND_INT":
            lat = msg.x / 1e7 if msg.x else math.nan
            lon = msg.y / 1e7 if msg.y else math.nan
            relative = msg.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        else:
            lat, lon, relative = msg.param5, msg.param6, False
        alt = msg.z if msg.get_type() == "COMMAND_INT" else msg.param7
        alt0 = self.home[2]
        east = north = up = math.nan
        if math.isfinite(lat) and math.isfinite(lon) and (lat or lon):
            east, north, _ = geodetic_to_enu(lat, lon, alt0, self.home)
        if math.isfinite(alt):
            up = alt if relative else alt - alt0
        yaw_deg = msg.param4
        yaw = yaw_ned_to_enu(math.radians(yaw_deg)) if math.isfinite(yaw_deg) else None
        return self.ap.reposition(np.array([east, north, up]) - self._estimate_offset(), yaw)  # NaN stays NaN

    def _setpoint(self, msg) -> None:
        if msg.target_system not in (0, SYSTEM_ID):
            return
        if msg.coordinate_frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            self.counters.ignored += 1
            return
        mask = msg.type_mask
        body = msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED
        values = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate]
        if not all(math.isfinite(v) for v in values if v is not None) and not (mask & (_IGNORE_POS | _IGNORE_VEL)):
            self.counters.ignored += 1
            return

        def vec(bits, a, b, c):
            if mask & bits == bits:
                return None
            v = ned_to_enu(np.array([a, b, c], dtype=float))
            if body:  # BODY_NED: axes turned by the vehicle's yaw (x forward, y right, z down)
                yaw = self.ap.state.yaw_rad
                fwd, right, down = a, b, c
                v = np.array([fwd * math.cos(yaw) + right * math.sin(yaw),
                              fwd * math.sin(yaw) - right * math.cos(yaw), -down])
            return v

        pos = vec(_IGNORE_POS, msg.x, msg.y, msg.z)
        if body and pos is not None:
            pos = pos + self.ap.state.position_m
        elif pos is not None:
            pos = pos - self._estimate_offset()
        sp = Setpoint(
            position_m=pos,
            velocity_m_s=vec(_IGNORE_VEL, msg.vx, msg.vy, msg.vz),
            acceleration_m_s2=vec(_IGNORE_ACC, msg.afx, msg.afy, msg.afz),
            yaw_rad=None if mask & _IGNORE_YAW else yaw_ned_to_enu(msg.yaw),
            yaw_rate_rad_s=None if mask & _IGNORE_YAW_RATE else -msg.yaw_rate,
        )
        self.ap.offboard_setpoint(sp)

    # --- outgoing --------------------------------------------------------------------

    def _pack(self, message) -> bytes:
        return message.pack(self.mav)

    def pending(self, now_s: float) -> list[bytes]:
        """Telemetry due at `now_s`, and STATUSTEXT for new autopilot events."""
        out = [self.message(name) for name in self.schedule.due(now_s)]
        while self._sent_events < len(self.ap.events):
            event = self.ap.events[self._sent_events]
            self._sent_events += 1
            out += self._statustext(event.severity, event.text)
        return out

    def _statustext(self, severity: int, text: str) -> list[bytes]:
        """STATUSTEXT, in 50-byte chunks sharing an id when longer (MAVLink 2; MAVSDK joins them)."""
        data = text.encode()[:50 * 20]
        if len(data) <= 50:
            return [self._pack(self.mav.statustext_encode(severity, data))]
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # the text ends where a chunk shorter than 50 ends
        return [self._pack(self.mav.statustext_encode(severity, chunk, self._statustext_id, seq))
                for seq, chunk in enumerate(chunks)]

    def _estimate_offset(self) -> np.ndarray:
        return self.estimate_error.offset_m if self.estimate_error is not None else np.zeros(3)

    def _reported_position(self) -> np.ndarray:
        p = self.ap.state.position_m + self._estimate_offset()
        if self.position_noise_m > 0:
            p = p + self.rng.standard_normal(3) * self.position_noise_m
        return p

    @property
    def horizontal_accuracy_m(self) -> float:
        """The reported position's horizontal accuracy (GPS_RAW_INT h_acc), at least 0.01 m."""
        model = self.estimate_error.params.horizontal_accuracy_m if self.estimate_error is not None else 0.0
        return max(model, 3.0 * self.position_noise_m, 0.01)

    def _global(self, reported_enu: np.ndarray) -> tuple[int, int, int]:
        lat, lon, alt = enu_to_geodetic(reported_enu, self.home)
        return int(lat * 1e7), int(lon * 1e7), int(alt * 1000)

    def message(self, name: str) -> bytes:
        ap, s = self.ap, self.ap.state
        t_ms = int(ap.time_s * 1000) & 0xFFFFFFFF
        m = self.mav
        if name == "HEARTBEAT":
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            if ap.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if ap.mode.main == MAIN_POSCTL:
                base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if ap.mode.main in (MAIN_AUTO, MAIN_OFFBOARD):
                base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
            status = mavlink.MAV_STATE_EMERGENCY if ap.crashed else (
                mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY)
            return self._pack(m.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                                 ap.mode.custom_mode, status))
        if name == "ATTITUDE":
            return self._pack(m.attitude_encode(t_ms, s.roll_rad, -s.pitch_rad, yaw_enu_to_ned(s.yaw_rad), 0, 0, 0))
        if name == "LOCAL_POSITION_NED":
            pn, vn = enu_to_ned(self._reported_position()), enu_to_ned(ap.reported_velocity_m_s)
            return self._pack(m.local_position_ned_encode(t_ms, *pn, *vn))
        if name == "GLOBAL_POSITION_INT":
            reported = self._reported_position()
            lat, lon, alt = self._global(reported)
            vn = enu_to_ned(ap.reported_velocity_m_s) * 100
            hdg = int(math.degrees(yaw_enu_to_ned(s.yaw_rad)) % 360 * 100)
            return self._pack(m.global_position_int_encode(t_ms, lat, lon, alt, int(reported[2] * 1000),
                                                           int(vn[0]), int(vn[1]), int(vn[2]), hdg))
        if name == "GPS_RAW_INT":
            # A 3D fix at the reported position, its h_acc what the estimate's error amounts to
            # (`EstimateErrorParams.horizontal_accuracy_m`, or three times the reported noise):
            # the companion keeps the area's sides by it. Dilutions and counts as PX4 SIH's.
            reported = self._reported_position()
            lat, lon, alt = self._global(reported)
            speed_cm_s = int(np.linalg.norm(ap.reported_velocity_m_s[:2]) * 100)
            return self._pack(m.gps_raw_int_encode(int(ap.time_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, lat, lon, alt,
                                                   70, 110, min(speed_cm_s, 65534), 65535, 10, alt,
                                                   int(round(self.horizontal_accuracy_m * 1000)), 0, 0, 0, 0))
        if name == "HOME_POSITION":
            lat0, lon0, alt0 = self.home
            h = enu_to_ned(ap.home)
            return self._pack(m.home_position_encode(int(lat0 * 1e7), int(lon0 * 1e7), int(alt0 * 1000),
                                                     *h, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0))
        if name == "EXTENDED_SYS_STATE":
            if s.on_ground:
                landed = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif ap.mode == TAKEOFF:
                landed = mavlink.MAV_LANDED_STATE_TAKEOFF
            elif ap.mode == LAND:
                landed = mavlink.MAV_LANDED_STATE_LANDING
            else:
                landed = mavlink.MAV_LANDED_STATE_IN_AIR
            return self._pack(m.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed))
        if name == "SYS_STATUS":
            sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                       | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
            health = sensors if ap.armable or ap.armed else sensors & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
            b = ap.battery
            return self._pack(m.sys_status_encode(sensors, sensors, health, 200, int(b.voltage_v * 1000),
                                                  int(b.current_a * 100), int(round(b.remaining * 100)),
                                                  0, 0, 0, 0, 0, 0))
        if name == "BATTERY_STATUS":
            b = ap.battery
            voltages = [int(b.voltage_v * 1000)] + [65535] * 9
            return self._pack(m.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                                      mavlink.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
                                                      int(b.current_a * 100), int(b.used_mah),
                                                      int(b.used_mah * b.params.nominal_v * 36 / 100),
                                                      int(round(b.remaining * 100))))
        if name == "AUTOPILOT_VERSION":
            caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
            return self._pack(m.autopilot_version_encode(caps, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                         0, 0, 0x7452494C4841))  # uid: "tRILHA"
        raise KeyError(name)


def _replace_speed(params, speed_m_s: float):
    from dataclasses import replace

    return replace(params, max_speed_m_s=speed_m_s)
