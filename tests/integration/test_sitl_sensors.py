"""The SITL's sensor stream over TCP: depth frames that match the world, and detections."""

from __future__ import annotations

import socket
import time

import numpy as np

from mapping.sensor_wire import HEADER, DepthFrame, Detections, decode_payload, parse_header
from tests.integration.sitl_process import sitl


def _read_exact(sock, n):
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise AssertionError("stream closed")
        buf += chunk
    return buf


def _connect(port, timeout=15.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return socket.create_connection(("127.0.0.1", port), timeout=5)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def test_depth_frames_and_detections_over_tcp(tmp_path):
    with sitl("indoor-dynamic-3d", tmp_path, speed=1.0, camera=True) as (_, sensor_port, _):
        sock = _connect(sensor_port)
        frames, detections = [], []
        deadline = time.monotonic() + 20
        while (len(frames) < 3 or len(detections) < 3) and time.monotonic() < deadline:
            kind, length = parse_header(_read_exact(sock, HEADER.size))
            item = decode_payload(kind, _read_exact(sock, length))
            (frames if isinstance(item, DepthFrame) else detections).append(item)
        sock.close()
    assert len(frames) >= 3 and len(detections) >= 3
    f = frames[-1]
    assert f.depth_m.shape == (240, 320)
    assert f.time_s > frames[0].time_s  # simulated time advances
    np.testing.assert_allclose(f.T_world_camera[:3, 3], [2.1, 4.0, 0.05], atol=1e-6)  # landed at start; mount
    np.testing.assert_allclose(f.T_world_camera[:3, 2], [1.0, 0.0, 0.0], atol=1e-6)  # looking east
    valid = f.depth_m > 0
    assert valid.mean() > 0.2  # the walls ahead; the ground right below is inside the 0.3 m minimum
    assert 0.3 - 1e-3 <= f.depth_m[valid].min() and f.depth_m[valid].max() <= 8.0 + 1e-3
    assert all(isinstance(d, Detections) for d in detections)
