"""`trilha sitl --follow`: a second SITL process stands in for PX4 (an autopilot that knows no
world, flying from its own local origin); the follower renders and referees its vehicle in
the world from the telemetry alone. All over real UDP MAVLink and the TCP sensor stream."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
from pymavlink import mavutil

from mapping import render_depth, resolve_world
from mapping.sensor_wire import HEADER, DepthFrame, decode_payload, parse_header
from tests.integration.sim_speed import sim_speed
from tests.integration.sitl_process import free_port, read_report

WORLD = "indoor-unstructured-3d"


def _start(args):
    return subprocess.Popen([sys.executable, "-m", "companion", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"))


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


@contextmanager
def leader(tmp_path, speed=2.0):
    """The stand-in for PX4: physics on an open field (`--world none`), MAVLink to the
    companion's port and its ground-station stream to the follower's."""
    ports = {"mav": free_port(), "gcs": free_port()}
    report = tmp_path / "leader.json"
    proc = _start(["sitl", "--world", "none", "--response", "ideal", "--mavlink", f"udpout:127.0.0.1:{ports['mav']}",
                   "--gcs", f"udpout:127.0.0.1:{ports['gcs']}", "--sensors", "none", "--speed", str(sim_speed(speed)),
                   "--report", str(report)])
    try:
        yield {**ports, "leader": proc, "leader_report": report}
    finally:
        _stop(proc)


@contextmanager
def leader_and_follower(tmp_path, speed=2.0):
    with leader(tmp_path, speed) as run:
        run["sensors"], run["follower_report"] = free_port(socket.SOCK_STREAM), tmp_path / "follower.json"
        follower = _start(["sitl", "--world", WORLD, "--follow", f"udpin:127.0.0.1:{run['gcs']}",
                           "--sensors", f"tcp:127.0.0.1:{run['sensors']}", "--report", str(run["follower_report"])])
        run["follower"] = follower
        try:
            yield run
        finally:
            _, err = _stop(follower)
            assert follower.returncode in (0, -signal.SIGTERM), err


class FrameReader:
    def __init__(self, port, timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def _exact(self, n):
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise AssertionError("sensor stream closed")
            buf += chunk
        return buf

    def next_depth(self, timeout_s=10.0) -> DepthFrame | None:
        """The next depth frame, or None if none comes within `timeout_s`."""
        self.sock.settimeout(timeout_s)
        try:
            while True:
                kind, length = parse_header(self._exact(HEADER.size))
                item = decode_payload(kind, self._exact(length))
                if isinstance(item, DepthFrame):
                    return item
        except socket.timeout:
            return None

    def close(self):
        self.sock.close()


def _take_off(mav_port, altitude_m=1.5):
    """Arm and take off the leader with plain pymavlink; returns the connection."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{mav_port}", source_system=245)
    assert conn.wait_heartbeat(timeout=20) is not None
    conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, float("nan"), float("nan"),
                               float("nan"), altitude_m)
    conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, float("nan"), float("nan"),
                               float("nan"), altitude_m)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
        if msg is not None and abs(-msg.z - altitude_m) < 0.05 and abs(msg.vz) < 0.02:
            return conn
    raise AssertionError("the leader did not take off")


def _leader_pose(conn):
    msg = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
    return np.array([msg.y, msg.x, -msg.z]), msg.time_boot_ms / 1000.0


def test_follower_renders_the_world_at_the_leaders_pose(tmp_path):
    world = resolve_world(WORLD)
    origin = np.array([world.start[0], world.start[1], 0.0])  # the default: the ground under the start
    with leader_and_follower(tmp_path) as run:
        reader = FrameReader(run["sensors"])
        conn = _take_off(run["mav"])
        local, leader_t = _leader_pose(conn)  # hovering there
        frame = reader.next_depth()
        while frame is not None and frame.time_s < leader_t:  # frames from the climb, still queued
            frame = reader.next_depth()
        reader.close()
        conn.close()
        os.kill(run["follower"].pid, signal.SIGUSR1)
        time.sleep(0.5)
        report = read_report(run["follower_report"])
    assert frame is not None
    # The frame is in the autopilot's frame and clock: the camera sits at the leader's local
    # position (plus its 10 cm mount ahead and 5 cm up), not at the world's coordinates.
    camera = frame.T_world_camera[:3, 3]
    assert np.linalg.norm(camera[:2] - local[:2]) < 0.15 and abs(camera[2] - local[2] - 0.05) < 0.05
    assert np.linalg.norm(local[:2]) < 0.1  # the leader took off from its own origin
    assert abs(frame.time_s - leader_t) < 1.0
    # ... and it shows the world as seen from there: the exact render at the world pose.
    T_world = frame.T_world_camera.copy()
    T_world[:3, 3] += origin
    truth = render_depth(world, frame.intrinsics, T_world, frame.depth_m.shape[1], frame.depth_m.shape[0],
                         max_range_m=frame.max_range_m)
    both = (truth > 0) & (frame.depth_m > 0)
    assert both.mean() > 0.3
    assert np.median(np.abs(frame.depth_m[both] - truth[both])) < 0.05
    assert ((truth > 0) != (frame.depth_m > 0)).mean() < 0.05
    assert report["collisions"] == [] and report["origin_enu"] == origin.tolist()
    assert report["depth_frames_sent"] > 10 and report["telemetry_stale"] == []


def test_stale_telemetry_stops_the_followers_frames(tmp_path):
    with leader_and_follower(tmp_path) as run:
        reader = FrameReader(run["sensors"])
        assert reader.next_depth() is not None  # frames flow from the parked leader's pose
        run["leader"].send_signal(signal.SIGSTOP)  # the autopilot stops talking
        time.sleep(1.0)
        while reader.next_depth(timeout_s=0.3) is not None:  # what was on its way before
            pass
        silent = reader.next_depth(timeout_s=2.0)
        os.kill(run["follower"].pid, signal.SIGUSR1)
        time.sleep(0.5)
        during = read_report(run["follower_report"])
        run["leader"].send_signal(signal.SIGCONT)
        back = reader.next_depth(timeout_s=10.0)
        time.sleep(0.3)
        os.kill(run["follower"].pid, signal.SIGUSR1)
        time.sleep(0.5)
        after = json.loads(run["follower_report"].read_text())
        reader.close()
    assert silent is None  # no frame from an old pose
    assert len(during["telemetry_stale"]) == 1
    assert back is not None  # rendering resumes with the telemetry
    assert after["telemetry_stale"][0]["resumed_after_s"] >= 1.0


def test_the_companion_flies_through_leader_and_follower(tmp_path):
    """`trilha demo --follow`: the follower on the world, the companion on the leader's link;
    the companion sees only the leader's local frame."""
    world = resolve_world(WORLD)
    origin = np.array([world.start[0], world.start[1], 0.0])
    report_path = tmp_path / "demo.json"
    with leader(tmp_path, speed=2.0) as run:
        demo = subprocess.run(
            [sys.executable, "-m", "companion", "demo", "--world", WORLD, "--follow", f"udpin:127.0.0.1:{run['gcs']}",
             "--connect", f"udpin://127.0.0.1:{run['mav']}", "--report", str(report_path),
             "--png", str(tmp_path / "flight.png")],
            capture_output=True, text=True, timeout=400, env=dict(os.environ, PYTHONWARNINGS="ignore"))
        os.kill(run["leader"].pid, signal.SIGUSR1)
        time.sleep(0.5)
        autopilot = read_report(run["leader_report"])
    assert demo.returncode == 0, demo.stdout[-2000:] + demo.stderr[-2000:]
    report = json.loads(report_path.read_text())
    referee = json.loads((tmp_path / "demo-referee.json").read_text())
    assert report["success"] and report["reached_goal"] and report["landed"]
    assert report["collisions"] == [] and referee["collisions"] == [] and not referee["crashed"]
    assert referee["followed"] and referee["origin_enu"] == origin.tolist()
    assert report["replans"] >= 1  # it found the room's obstacles on the way: the frames were used
    # The autopilot flew in its own frame: it landed at the goal minus the origin, or where the
    # companion moved the landing to (a column with room for its tracking error, within
    # `landing_search_m`; 0.9 and 2.75 m on a slow machine), less the map frame's offset.
    landed = np.array(autopilot["final_position"])
    spot = np.array(report["landing_spot_m"] or (world.goal - origin).tolist()) - np.array(report["frame_alignment"]["offset_m"])
    np.testing.assert_allclose(landed[:2], spot[:2], atol=0.5)
    moved = float(np.linalg.norm(spot[:2] - (world.goal - origin)[:2]))
    assert moved <= 3.0 + 0.1, (spot, world.goal - origin)
    assert moved < 0.5 or any("landing: down at" in e for e in report["events"]), report["events"][-10:]
