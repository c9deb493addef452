"""`trilha serve` as a process: missions over HTTP, status, commands, the map; the SITL as referee."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

from tests.integration.sim_speed import sim_speed
from tests.integration.sitl_process import free_port, read_report, sitl


def _call(port, method, path, body=None):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, resp.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def _wait_status(port, cond, timeout_s):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        try:
            code, body = _call(port, "GET", "/status")
            last = json.loads(body)
            if code == 200 and cond(last):
                return last
        except (urllib.error.URLError, ConnectionError, socket.timeout):
            pass
        time.sleep(0.3)
    raise AssertionError(f"status never matched; last {last}")


def _serve(mav_port: int, sensor_port: int, api: int) -> subprocess.Popen:
    """`trilha serve` as a process, on the SITL's ports, mapping indoor-simple-3d's box."""
    return subprocess.Popen(
        [sys.executable, "-m", "companion", "serve", "--connect", f"udpin://127.0.0.1:{mav_port}",
         "--sensors", f"tcp:127.0.0.1:{sensor_port}", "--api", f"127.0.0.1:{api}", "--bounds", "0,0,0,20,10,5"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"))


def _fly_a_mission_to_the_far_corner(api: int) -> None:
    """Once `trilha serve` is idle, post a mission across indoor-simple-3d and wait until it flies a plan."""
    _wait_status(api, lambda s: s["state"] == "idle", 60)
    code, body = _call(api, "POST", "/mission", {"format": "trilha-mission/1", "waypoints": [[18.0, 8.0, 2.0]]})
    assert code == 200, body
    _wait_status(api, lambda s: s["state"] == "flying" and s.get("plans", 0) >= 1, 120)


def test_service_flies_a_posted_mission(tmp_path):
    api = free_port(socket.SOCK_STREAM)
    with sitl("indoor-simple-3d", tmp_path, speed=sim_speed(3.0), camera=True) as (mav_port, sensor_port, report_path):
        serve = _serve(mav_port, sensor_port, api)
        try:
            _wait_status(api, lambda s: s["state"] == "idle", 60)
            code, body = _call(api, "POST", "/mission", {"format": "trilha-mission/1", "waypoints": [[1, 2]],
                                                        "speed_m_s": -2})
            assert code == 400
            fields = {e["field"] for e in json.loads(body)["errors"]}
            assert {"waypoints[0]", "speed_m_s"} <= fields
            code, _ = _call(api, "POST", "/command", {"command": "land"})
            assert code == 409  # nothing is flying
            code, body = _call(api, "POST", "/mission", {"format": "trilha-mission/1",
                                                        "waypoints": [[18.0, 8.0, 2.0]], "end": "land"})
            assert code == 200, body
            code, _ = _call(api, "POST", "/mission", {"format": "trilha-mission/1", "waypoints": [[5.0, 5.0, 2.0]]})
            assert code == 409  # one mission at a time
            status = _wait_status(api, lambda s: s["state"] in ("done", "ended", "failed"), 240)
            assert status["state"] == "done" and status["reached_goal"] and status["landed"], status
            # `trilha fly` uploads the next mission and follows it to the end
            mission = tmp_path / "back.json"
            mission.write_text(json.dumps({"format": "trilha-mission/1", "waypoints": [[4.0, 4.0, 1.5]]}))
            fly = subprocess.run([sys.executable, "-m", "companion", "fly", str(mission), "--api",
                                  f"http://127.0.0.1:{api}"], capture_output=True, text=True, timeout=300)
            assert fly.returncode == 0, fly.stdout + fly.stderr
            assert "done: state done" in fly.stdout and "m to waypoint" in fly.stdout
            assert status["plans"] >= 1 and status["map_occupied_voxels"] > 100
            code, png = _call(api, "GET", "/map.png")
            assert code == 200 and png[:8] == b"\x89PNG\r\n\x1a\n"
        finally:
            serve.terminate()
            serve.wait(timeout=20)
    report = read_report(report_path)
    assert report["collisions"] == [] and not report["crashed"]


def test_autopilot_link_loss_stops_the_mission_and_it_does_not_resume(tmp_path):
    import signal

    api = free_port(socket.SOCK_STREAM)
    with sitl("indoor-simple-3d", tmp_path, speed=2.0, camera=True) as handle:
        mav_port, sensor_port, report_path = handle
        serve = _serve(mav_port, sensor_port, api)
        try:
            _fly_a_mission_to_the_far_corner(api)
            handle.process.send_signal(signal.SIGSTOP)  # the autopilot goes silent
            try:
                status = _wait_status(api, lambda s: s["state"] != "flying", 30)
            finally:
                handle.process.send_signal(signal.SIGCONT)
            assert status["state"] == "failed" and "link lost" in status["error"]
            assert any("autopilot link lost" in f for f in status["failsafes"])
            time.sleep(4.0)  # the autopilot is back and talking again
            status = _wait_status(api, lambda s: True, 10)
            assert status["state"] == "failed"  # no resume without a new mission or command
            assert not status["reached_goal"]
        finally:
            serve.terminate()
            serve.wait(timeout=20)
    report = read_report(report_path)
    modes = [m["mode"] for m in report["modes"]]
    assert "OFFBOARD" in modes and modes[-1] == "AUTO.LOITER"  # PX4's own offboard-loss hold took over
    assert report["collisions"] == [] and not report["crashed"]


def test_an_operator_switching_the_vehicle_out_of_offboard_ends_the_mission(tmp_path):
    """A ground station puts the autopilot in AUTO.LOITER mid-mission: the companion does
    not take OFFBOARD back; it ends the mission and says why, and the vehicle holds."""
    from pymavlink import mavutil

    api, gcs_port = free_port(socket.SOCK_STREAM), free_port()
    with sitl("indoor-simple-3d", tmp_path, speed=2.0, camera=True,
              extra=("--gcs", f"udpout:127.0.0.1:{gcs_port}")) as (mav_port, sensor_port, report_path):
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=250)
        serve = _serve(mav_port, sensor_port, api)
        try:
            _fly_a_mission_to_the_far_corner(api)
            assert gcs.wait_heartbeat(timeout=10) is not None
            gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3, 0, 0, 0, 0)  # AUTO.LOITER
            status = _wait_status(api, lambda s: s["state"] != "flying", 30)
            assert status["state"] == "ended", status
            assert any("left OFFBOARD (now HOLD)" in f for f in status["failsafes"]), status["failsafes"]
            assert "left OFFBOARD" in (status.get("ended") or "")
            assert not status["reached_goal"]
        finally:
            gcs.close()
            serve.terminate()
            serve.wait(timeout=20)
    report = read_report(report_path)
    modes = [m["mode"] for m in report["modes"]]
    assert "OFFBOARD" in modes and modes[-1] == "AUTO.LOITER"  # still holding where the operator put it
    assert report["collisions"] == [] and not report["crashed"]
