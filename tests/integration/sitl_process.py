"""Start `trilha sitl` as a real process on free loopback ports, for integration tests."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SitlHandle(tuple):
    """(mavlink_port, sensor_port, report_path), with the process as `.process`."""

    process: subprocess.Popen


@contextmanager
def sitl(world: str, tmp_path: Path, speed: float = 4.0, camera: bool = False, extra=(), response: str = "ideal"):
    """Yields (mavlink_port, sensor_port, report_path); stops the process (SIGTERM) at exit.

    `response` is the ideal one by default: these tests check the protocol and the modes at
    exact positions; flights through `trilha demo` use the SITL's PX4-calibrated default."""
    mav_port = free_port()
    sensor_port = free_port(socket.SOCK_STREAM)
    report = tmp_path / "report.json"
    args = [sys.executable, "-m", "companion", "sitl", "--world", world,
            "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--gcs", "none",
            "--sensors", f"tcp:127.0.0.1:{sensor_port}", "--speed", str(speed), "--report", str(report), "--response", response, *extra]
    if not camera:
        args.append("--no-camera")
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONWARNINGS="ignore"))
    handle = SitlHandle((mav_port, sensor_port, report))
    handle.process = proc
    try:
        yield handle
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        if proc.returncode not in (0, -signal.SIGTERM):
            raise AssertionError(f"sitl exited {proc.returncode}: {err}")


def read_report(path: Path, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.stat().st_size:
            return json.loads(path.read_text())
        time.sleep(0.05)
    raise AssertionError("no referee report written")
