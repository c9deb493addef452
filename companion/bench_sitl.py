"""`trilha bench sitl`: how fast the SITL runs, with and without its depth camera.

Starts `trilha sitl` as a separate process with a very high `--speed`, so it runs as fast
as it can, for a fixed simulated time; with the camera, a client drains the sensor
stream so that frames are actually rendered and sent. Reads the real-time factor from
the SITL's own report.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def _free_port(kind) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _drain(port: int, stop: threading.Event, counter: list) -> None:
    deadline = time.monotonic() + 30
    sock = None
    while sock is None and not stop.is_set() and time.monotonic() < deadline:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=1)
        except OSError:
            time.sleep(0.05)
    if sock is None:
        return
    sock.settimeout(1.0)
    while not stop.is_set():
        try:
            data = sock.recv(1 << 20)
        except socket.timeout:
            continue
        except OSError:
            break
        if not data:
            break
        counter[0] += len(data)
    sock.close()


def run_once(world: str, sim_seconds: float, camera: bool, renderer: str = "analytic") -> dict:
    sensor_port = _free_port(socket.SOCK_STREAM)
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        args = [sys.executable, "-m", "companion", "sitl", "--world", world, "--speed", "1000",
                "--duration", str(sim_seconds), "--gcs", "none",
                "--mavlink", f"udpout:127.0.0.1:{_free_port(socket.SOCK_DGRAM)}",
                "--sensors", f"tcp:127.0.0.1:{sensor_port}", "--report", str(report)]
        args += ["--wait-for-sensors", "--renderer", renderer] if camera else ["--no-camera"]
        stop, received = threading.Event(), [0]
        drain = threading.Thread(target=_drain, args=(sensor_port, stop, received), daemon=True)
        drain.start()
        proc = subprocess.run(args, capture_output=True, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"))
        stop.set()
        drain.join(timeout=5)
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr.strip().splitlines()[-1] if proc.stderr else "sitl failed")
        data = json.loads(report.read_text())
    return {"real_time_factor": data["real_time_factor"], "frames": data["depth_frames_sent"],
            "bytes": received[0]}


def register_into(bsub) -> None:
    s = bsub.add_parser("sitl", help="SITL real-time factor with and without the depth camera")
    s.add_argument("--world", default="indoor-unstructured-3d")
    s.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    s.set_defaults(handler=run_sitl_bench)


def run_sitl_bench(args) -> int:
    print(f"world {args.world}, {args.seconds:g} simulated s per run, physics at 250 Hz, camera 320x240 at 15 Hz")
    print("| camera | real-time factor | depth frames sent | MB received |")
    print("|---|---|---|---|")
    for camera, renderer in ((False, ""), (True, "analytic"), (True, "open3d")):
        r = run_once(args.world, args.seconds, camera, renderer or "analytic")
        label = f"on ({renderer})" if camera else "off"
        print(f"| {label} | {r['real_time_factor']:.1f}x | {r['frames']} | {r['bytes'] / 1e6:.1f} |")
        sys.stdout.flush()
    return 0
