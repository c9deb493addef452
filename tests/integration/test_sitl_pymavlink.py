"""Fly the SITL with a plain pymavlink client over UDP on loopback, as a companion would."""

from __future__ import annotations

import math
import threading
import time

import pytest
from pymavlink import mavutil

from tests.integration.sitl_process import read_report, sitl

MAIN_AUTO, SUB_LOITER, MAIN_OFFBOARD = 4, 3, 6
POS_ONLY = 0b0000_1111_1111_1000  # use x, y, z (and yaw); ignore velocity, acceleration, yaw rate
POS_YAW = POS_ONLY & ~(1 << 10)


def main_sub(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def wait(conn, kind, cond=lambda m: True, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.5)
        if msg is not None and cond(msg):
            return msg
    raise AssertionError(f"no {kind} matching within {timeout} s")


def latest(conn, kind):
    """The newest `kind` message: drain what queued up while the test slept."""
    last = None
    while (msg := conn.recv_match(blocking=False)) is not None:
        if msg.get_type() == kind:
            last = msg
    return last or wait(conn, kind)


def command(conn, cmd, *params, expect=mavutil.mavlink.MAV_RESULT_ACCEPTED):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = wait(conn, "COMMAND_ACK", lambda m: m.command == cmd, timeout=10)
    assert ack.result == expect, f"command {cmd}: result {ack.result}"
    return ack


def test_fly_arm_takeoff_offboard_timeout_land(tmp_path):
    with sitl("indoor-simple-3d", tmp_path, speed=4.0) as (port, _, report_path):
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)
        hb = wait(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        conn.target_system, conn.target_component = 1, 1
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS heartbeat, so the SITL knows our port

        # AUTOPILOT_VERSION on request, and garbage is survived
        command(conn, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 148)
        wait(conn, "AUTOPILOT_VERSION")
        conn.write(b"\xfd\x09\x00\x00garbage that is not mavlink at all" * 3)
        # offboard refused without a setpoint stream; disarming on the ground is fine
        command(conn, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD, 0,
                expect=mavutil.mavlink.MAV_RESULT_DENIED)

        command(conn, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        wait(conn, "HEARTBEAT", lambda m: m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        command(conn, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 1.5)
        wait(conn, "LOCAL_POSITION_NED", lambda m: abs(-m.z - 1.5) < 0.15, timeout=30)

        # stream a setpoint in NED: north 6, east 5, 1.5 m up (ENU x = 5, y = 6)
        stop = threading.Event()

        def stream():
            while not stop.is_set():
                conn.mav.set_position_target_local_ned_send(0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, POS_YAW,
                                                            6.0, 5.0, -1.5, 0, 0, 0, 0, 0, 0, 0.0, 0)
                time.sleep(0.02)

        streamer = threading.Thread(target=stream, daemon=True)
        streamer.start()
        time.sleep(0.3)
        command(conn, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD, 0)
        wait(conn, "LOCAL_POSITION_NED", lambda m: math.hypot(m.x - 6.0, m.y - 5.0) < 0.2 and abs(m.z + 1.5) < 0.2,
             timeout=40)
        hb = wait(conn, "HEARTBEAT")
        assert main_sub(hb.custom_mode)[0] == MAIN_OFFBOARD
        stop.set()
        streamer.join()
        # setpoints stopped: PX4 falls back to hold
        wait(conn, "STATUSTEXT", lambda m: "Offboard" in m.text, timeout=10)
        wait(conn, "HEARTBEAT", lambda m: main_sub(m.custom_mode) == (MAIN_AUTO, SUB_LOITER), timeout=10)

        command(conn, mavutil.mavlink.MAV_CMD_NAV_LAND)
        wait(conn, "HEARTBEAT", lambda m: not m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, timeout=40)
        pos = wait(conn, "LOCAL_POSITION_NED")
        assert abs(pos.z) < 0.05 and math.hypot(pos.x - 6.0, pos.y - 5.0) < 0.5
        conn.close()
    report = read_report(report_path)
    assert report["collisions"] == [] and not report["crashed"]
    assert 6.3 < report["path_length_m"] < 8.0  # (2, 4) -> (5, 6) at 1.5 m: 3.6 + 1.5 up + 1.5 down
    assert report["mavlink"]["bad_data"] > 0  # the garbage was seen, counted and survived
    modes = [m["mode"] for m in report["modes"]]
    assert "OFFBOARD" in modes and "AUTO.LAND" in modes


def _global_of(east_m: float, north_m: float, home=(47.397742, 8.545594)) -> tuple[int, int]:
    lat = home[0] + math.degrees(north_m / 6_378_137.0)
    lon = home[1] + math.degrees(east_m / (6_378_137.0 * math.cos(math.radians(home[0]))))
    return int(lat * 1e7), int(lon * 1e7)


def test_flown_by_hand_like_a_ground_station(tmp_path):
    """What QGroundControl does by hand: go-to (DO_REPOSITION), the virtual joystick in POSCTL, RTL."""
    with sitl("indoor-simple-3d", tmp_path, speed=4.0) as (port, _, report_path):
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        wait(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        conn.target_system, conn.target_component = 1, 1
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        command(conn, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        command(conn, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 1.5)
        wait(conn, "LOCAL_POSITION_NED", lambda m: abs(-m.z - 1.5) < 0.15, timeout=30)

        # go to east 4, north 2 at 1.5 m above home (QGC's "go to location")
        lat, lon = _global_of(4.0, 2.0)
        conn.mav.command_int_send(1, 1, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                  mavutil.mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.nan, lat, lon, 1.5)
        ack = wait(conn, "COMMAND_ACK", lambda m: m.command == mavutil.mavlink.MAV_CMD_DO_REPOSITION)
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        wait(conn, "LOCAL_POSITION_NED", lambda m: math.hypot(m.y - 4.0, m.x - 2.0) < 0.15, timeout=40)

        # POSCTL is refused until sticks arrive, then the sticks fly it
        command(conn, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, 3, 0, expect=mavutil.mavlink.MAV_RESULT_DENIED)
        sticks = {"x": 0, "z": 500}
        stop = threading.Event()

        def joystick():
            while not stop.is_set():
                conn.mav.manual_control_send(1, sticks["x"], 0, sticks["z"], 0, 0)
                time.sleep(0.02)

        stick_thread = threading.Thread(target=joystick, daemon=True)
        stick_thread.start()
        time.sleep(0.3)
        command(conn, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, 3, 0)
        before = latest(conn, "LOCAL_POSITION_NED")
        heading = math.radians(latest(conn, "GLOBAL_POSITION_INT").hdg / 100)  # NED heading
        sticks["x"] = 600  # forward
        time.sleep(1.0)  # 4 simulated seconds
        sticks["x"] = 0
        time.sleep(0.5)
        stopped = latest(conn, "LOCAL_POSITION_NED")
        moved_n, moved_e = stopped.x - before.x, stopped.y - before.y
        assert math.hypot(moved_n, moved_e) > 2.0
        along = moved_n * math.cos(heading) + moved_e * math.sin(heading)
        assert along > 0.9 * math.hypot(moved_n, moved_e)  # it went where the nose points
        time.sleep(0.5)
        held = latest(conn, "LOCAL_POSITION_NED")
        assert math.hypot(held.x - stopped.x, held.y - stopped.y) < 0.3  # centred sticks hold
        assert abs(held.z + 1.5) < 0.3

        stop.set()
        stick_thread.join()
        wait(conn, "STATUSTEXT", lambda m: "Manual control lost" in m.text, timeout=10)
        wait(conn, "HEARTBEAT", lambda m: main_sub(m.custom_mode) == (MAIN_AUTO, SUB_LOITER), timeout=10)
        command(conn, mavutil.mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        wait(conn, "HEARTBEAT", lambda m: not m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, timeout=60)
        home = latest(conn, "LOCAL_POSITION_NED")
        assert math.hypot(home.x - 4.0, home.y - 2.0) < 0.4 and abs(home.z) < 0.05
        conn.close()
    report = read_report(report_path)
    assert report["collisions"] == [] and not report["crashed"]
    assert "POSCTL" in [m["mode"] for m in report["modes"]]
