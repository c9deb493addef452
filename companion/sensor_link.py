"""The companion's end of the sensor stream (`trilha-sensors/1` over TCP), and the vehicle clock."""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Awaitable, Callable

from mapping.sensor_wire import HEADER, DepthFrame, Detections, WireError, decode_payload, parse_header


class VehicleClock:
    """The vehicle's time, estimated from the timestamps of its sensor frames.

    The SITL may run K times faster than the wall clock; the companion schedules on the
    vehicle's clock so that it flies the same at any K. Between frames the clock advances
    at the rate measured over the last frames.
    """

    def __init__(self, wall=time.monotonic):
        self._wall = wall
        self._samples: deque = deque(maxlen=30)
        self.rate = 1.0

    def observe(self, vehicle_time_s: float) -> None:
        now = self._wall()
        self._samples.append((now, vehicle_time_s))
        if len(self._samples) >= 3:
            (w0, t0), (w1, t1) = self._samples[0], self._samples[-1]
            if w1 - w0 > 1e-3 and t1 > t0:
                self.rate = (t1 - t0) / (w1 - w0)

    @property
    def started(self) -> bool:
        return bool(self._samples)

    def now(self) -> float:
        if not self._samples:
            return 0.0
        w, t = self._samples[-1]
        return t + (self._wall() - w) * self.rate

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
