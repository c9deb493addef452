"""The companion's end of the sensor stream (`trilha-sensors/1` over TCP), and the vehicle clock."""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable

from mapping.sensor_wire import HEADER, DepthFrame, Detections, WireError, decode_payload, parse_header


class VehicleClock:
    """The vehicle's time, estimated from the autopilot's telemetry stamps, or from the
    stamps of the sensor frames until the autopilot has sent any.

    The SITL may run K times faster than the wall clock; the companion schedules on the
    vehicle's clock so that it flies the same at any K. Between stamps the clock advances
    at the rate measured over the last seconds of them.

    Stamps arrive late, never early. So both the rate and the current time come from the
    least-delayed stamps (the lower envelope of wall time against vehicle time), never from
    the last few arrivals alone. And the autopilot's stamps are preferred: sensor frames
    can queue for many seconds behind a starved sensor process. On a loaded CI machine,
    frames came in bursts after gaps of up to 20 s; a rate taken from the last 30 of them
    read a burst as a vehicle running hundreds of times faster than the wall clock, and
    the mission's 300 s time limit ran out 20 s into the flight.
    """

    WINDOW_S = 10.0  # wall seconds of stamps kept
    RATE_SPAN_S = 2.0  # wall seconds of stamps a rate estimate needs (a burst spans ~0)
    ANCHOR_S = 1.5  # the current time is extrapolated from the least-delayed stamp this recent
    RATE_LIMITS = (0.05, 50.0)  # vehicle seconds per wall second that are believed
    REBOOT_BACK_S = 5.0  # a stamp this far behind the last one: the vehicle's clock restarted
    AUTOPILOT_FRESH_S = 2.0  # frames are ignored while the autopilot's stamps are this recent (wall s)
    AUTOPILOT_EVERY_S = 0.04  # autopilot stamps kept at most this often (wall s): it sends 50-100 Hz

    def __init__(self, wall=time.monotonic):
        self._wall = wall
        self._samples: deque = deque(maxlen=2000)
        self.rate = 1.0
        self._last_now = -math.inf
        self._lock = threading.Lock()  # observed on the event loop, read by the setpoint stream's thread
        self._autopilot_wall = -math.inf  # when an autopilot stamp was last kept
        self.source = "frames"

    def observe(self, vehicle_time_s: float) -> None:
        """A sensor frame's stamp (vehicle seconds)."""
        if not math.isfinite(vehicle_time_s):
            return
        with self._lock:
            if self._wall() - self._autopilot_wall <= self.AUTOPILOT_FRESH_S:
                return
            self.source = "frames"
            self._observe(float(vehicle_time_s))

    def observe_autopilot(self, vehicle_time_s: float) -> None:
        """A stamp of the autopilot's telemetry (its time since boot, s; MAVLink's time_boot_ms)."""
        if not math.isfinite(vehicle_time_s) or vehicle_time_s <= 0.0:
            return
        with self._lock:
            wall = self._wall()
            if wall - self._autopilot_wall < self.AUTOPILOT_EVERY_S:
                return
            if self.source != "autopilot":  # frames' samples delay differently: start the envelope afresh
                self._samples.clear()
                self.source = "autopilot"
            self._autopilot_wall = wall
            self._observe(float(vehicle_time_s))

    def _observe(self, vehicle_time_s: float) -> None:
        now = self._wall()
        if self._samples and vehicle_time_s < self._samples[-1][1] - self.REBOOT_BACK_S:
            self._samples.clear()
            self._last_now = -math.inf
        self._samples.append((now, vehicle_time_s))
        while len(self._samples) > 2 and now - self._samples[0][0] > self.WINDOW_S:
            self._samples.popleft()
        self._estimate_rate(now)

    def _estimate_rate(self, now: float) -> None:
        """The slope between the least-delayed stamp of the window's older half and that of
        its newer half: a delay biases it by at most delay / span."""
        w0 = self._samples[0][0]
        if now - w0 < self.RATE_SPAN_S:
            return
        middle = w0 + (now - w0) / 2.0
        older = [s for s in self._samples if s[0] < middle]
        newer = [s for s in self._samples if s[0] >= middle]
        if not older or not newer:
            return
        # least delayed = smallest wall time for its stamp, at the current rate
        wa, ta = min(older, key=lambda s: s[0] - s[1] / self.rate)
        wb, tb = min(newer, key=lambda s: s[0] - s[1] / self.rate)
        if wb - wa < self.RATE_SPAN_S / 2.0 or tb <= ta:
            return
        lo, hi = self.RATE_LIMITS
        self.rate = min(max((tb - ta) / (wb - wa), lo), hi)

    @property
    def started(self) -> bool:
        return bool(self._samples)

    def now(self) -> float:
        """Vehicle seconds now: never earlier than a time it has returned before."""
        with self._lock:
            if not self._samples:
                return 0.0
            wall = self._wall()
            estimate = -math.inf
            for w, t in reversed(self._samples):
                if wall - w > self.ANCHOR_S and estimate > -math.inf:
                    break
                estimate = max(estimate, t + (wall - w) * self.rate)
            self._last_now = max(self._last_now, estimate)
            return self._last_now

    async def sleep(self, vehicle_seconds: float) -> None:
        await asyncio.sleep(max(vehicle_seconds / max(self.rate, 1e-3), 0.0))


class SensorLink:
    """Reads frames and hands them to callbacks; reconnects when the stream drops."""

    def __init__(self, url: str, on_depth: Callable[[DepthFrame], Awaitable[None]],
                 on_detections: Callable[[Detections], Awaitable[None]] | None = None, clock: VehicleClock | None = None):
        kind, host, port = url.split(":")
        if kind != "tcp":
            raise ValueError(f"expected tcp:HOST:PORT, got {url!r}")
        self.host, self.port = host, int(port)
        self.on_depth, self.on_detections = on_depth, on_detections
        self.clock = clock or VehicleClock()
        self.frames = 0
        self.errors: list[str] = []
        self.connected = False
        self.last_frame_wall = 0.0

    async def run(self) -> None:
        while True:
            try:
                reader, writer = await asyncio.open_connection(self.host, self.port)
            except OSError:
                await asyncio.sleep(0.2)
                continue
            self.connected = True
            try:
                while True:
                    kind, length = parse_header(await reader.readexactly(HEADER.size))
                    item = decode_payload(kind, await reader.readexactly(length))
                    self.last_frame_wall = time.monotonic()
                    if isinstance(item, DepthFrame):
                        self.frames += 1
                        self.clock.observe(item.time_s)
                        await self.on_depth(item)
                    elif self.on_detections is not None:
                        await self.on_detections(item)
            except (asyncio.IncompleteReadError, ConnectionError, OSError):
                pass
            except WireError as exc:
                self.errors.append(str(exc))  # a peer we do not understand: drop it, reconnect
            finally:
                self.connected = False
                writer.close()
            await asyncio.sleep(0.2)
