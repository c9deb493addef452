"""Open3D's statistical outlier removal in a helper process, off the companion's GIL.

Why a process: Open3D holds the GIL for the whole filter. Measured in `trilha demo` flights
(2-core machine, `--speed 2`), the filter on a frame's hit voxels takes a median 3-4 ms
and up to 20 ms (forest-3d, 6,000 voxels), and while it runs the setpoint thread cannot
send; a thread cannot help, so the filter runs in a helper process that does nothing
else, and the map's worker thread waits on a socket (which releases the GIL). Same Open3D
call (`mapping.statistical_inliers`), same result.

If the helper dies, hangs past `timeout_s` or answers nonsense, the filter runs in this
process from then on (`failure` says why): the map loses no frame, only the stream's
smoothness.
"""

from __future__ import annotations

import resource
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection

import numpy as np

from mapping import statistical_inliers


def _serve(conn) -> None:
    """The helper's loop: (points, neighbors, std_ratio) in, kept indices (or an error) out.
    None asks it to stop; it answers with its own CPU seconds and peak RSS (KiB) first."""
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            usage = resource.getrusage(resource.RUSAGE_SELF)
            conn.send(("usage", usage.ru_utime + usage.ru_stime, usage.ru_maxrss))
            return
        points, neighbors, std_ratio = request
        try:
            conn.send(("ok", statistical_inliers(points, neighbors, std_ratio)))
        except Exception as exc:  # answered, not raised: the caller decides what it means
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class OutlierFilterProcess:
    """A `VoxelMap` outlier filter (`filter(points, neighbors, std_ratio)`) served by a helper process."""

    def __init__(self, timeout_s: float = 2.0, start_timeout_s: float = 60.0):
        # A fresh interpreter on one end of a socket pair: fork would copy MAVSDK's threads'
        # locks, and multiprocessing's spawn re-runs the caller's main script in the child.
        self._timeout_s = timeout_s
        self._start_timeout_s = start_timeout_s  # the first answer waits for Open3D's import
        self._answered = False
        self._lock = threading.Lock()  # one request on the pipe at a time
        self.failure: str | None = None
        self.calls = 0
        # what the helper used, as it reported when closed (None if it could not say)
        self.cpu_s: float | None = None
        self.max_rss_mb: float | None = None
        self._process = self._conn = None
        ours, theirs = socket.socketpair()
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-m", "companion.outlier_process", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL)  # a failing helper is reported as `failure`, not as a traceback
        except OSError as exc:  # no process to be had (limits, a read-only interpreter): filter here
            ours.close()
            self.failure = f"outlier filter process: could not start ({exc}); filtering in-process"
            return
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())

    def __call__(self, points: np.ndarray, neighbors: int, std_ratio: float) -> np.ndarray:
        with self._lock:
            if self.failure is None:
                keep = self._ask(np.ascontiguousarray(points, dtype=float), int(neighbors), float(std_ratio))
                if keep is not None:
                    self.calls += 1
                    return keep
            return statistical_inliers(points, neighbors, std_ratio)

    def _ask(self, points: np.ndarray, neighbors: int, std_ratio: float) -> np.ndarray | None:
        try:
            self._conn.send((points, neighbors, std_ratio))
            if not self._conn.poll(self._timeout_s if self._answered else self._start_timeout_s):
                return self._fail(f"no answer within {self._timeout_s} s")
            status, value = self._conn.recv()
        except (EOFError, OSError) as exc:
            return self._fail(f"helper process gone ({type(exc).__name__})")
        self._answered = True
        if status != "ok":
            return self._fail(value)
        keep = np.asarray(value, dtype=np.int64)
        if keep.ndim != 1 or (len(keep) and (keep.min() < 0 or keep.max() >= len(points))):
            return self._fail("answer does not index the points sent")
        return keep

    def _fail(self, why: str) -> None:
        self.failure = f"outlier filter process: {why}; filtering in-process from now on"
        self._stop_process()
        return None

    def _stop_process(self, ask_usage: bool = False) -> None:
        try:
            self._conn.send(None)
            if ask_usage and self._conn.poll(1.0):
                status, cpu_s, max_rss_kib = self._conn.recv()
                if status == "usage":
                    self.cpu_s, self.max_rss_mb = float(cpu_s), float(max_rss_kib) / 1024  # Linux: KiB
        except (EOFError, OSError, ValueError, TypeError):
            pass
        try:
            self._process.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait(timeout=1.0)
        self._conn.close()

    def close(self) -> None:
        with self._lock:
            if self.failure is None:
                self.failure = "closed"
                self._stop_process(ask_usage=True)

    @property
    def alive(self) -> bool:
        return self.failure is None and self._process is not None and self._process.poll() is None


if __name__ == "__main__":  # the helper: python -m companion.outlier_process FD
    _serve(Connection(int(sys.argv[1])))
