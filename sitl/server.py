"""The SITL process: simulated clock, UDP MAVLink links, sensor stream, referee (asyncio edge).

The physics, autopilot, camera and referee are synchronous and take time as an argument;
this module owns the clock and the sockets. The simulated clock runs `speed` times the
wall clock (as fast as the machine allows when that is too fast).
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapping.world import World
from sitl.autopilot import Autopilot
from sitl.estimate_error import ESTIMATE_ERRORS, EstimateError
from sitl.mavlink_endpoint import MavlinkEndpoint
from sitl.referee import Referee
from sitl.truth import TruthTrack, capture_at_estimate
from sitl.udp_link import UdpLink, parse_udp  # noqa: F401  (parse_udp: for the CLI)

PHYSICS_DT_S = 0.004


@dataclass
class SitlConfig:
    mavlink: str = "udpout:127.0.0.1:14540"
    gcs: str | None = "udpout:127.0.0.1:14550"
    sensors: str | None = "tcp:127.0.0.1:5600"
    speed: float = 1.0
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)  # PX4's default home (Zurich)
    seed: int = 0
    report: str | None = None
    log: str | None = None
    camera: bool = True
    camera_rate_hz: float = 15.0
    camera_size: tuple[int, int] = (320, 240)
    renderer: str = "analytic"  # or "open3d" (Embree, the reference)
    duration_s: float | None = None  # simulated seconds, then exit (tests, benchmarks)
    wait_for_sensors: bool = False  # start the clock when the first sensor client connects
    wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # mean wind, ENU
    gust_m_s: float = 0.0  # standard deviation of the gusts around it
    position_noise_m: float = 0.0  # std dev of the position the vehicle reports (seeded)
    response: str = "px4"  # the vehicle's control response: "px4" (calibrated on PX4 SIH) or "ideal"
    estimate_error: str = "none"  # "px4": it flies on an estimate that wanders from its truth as PX4 SIH's does


def handle_signals(stop: asyncio.Event, on_report=None) -> None:
    """SIGINT/SIGTERM set `stop`; SIGUSR1 calls `on_report` (a report on request, without stopping)."""
    loop = asyncio.get_running_loop()
    wanted = [(sig, stop.set) for sig in (signal.SIGINT, signal.SIGTERM)]
    if on_report is not None and hasattr(signal, "SIGUSR1"):
        wanted.append((signal.SIGUSR1, on_report))
    for sig, handler in wanted:
        try:
            loop.add_signal_handler(sig, handler)
        except (NotImplementedError, RuntimeError):
            pass  # not on this platform or not in the main thread: Ctrl-C still ends the process


def write_report(path: str, report: dict) -> None:
    tmp = Path(path + ".tmp")
    tmp.write_text(json.dumps(report, indent=1))
    tmp.replace(path)  # readers never see half a file


class Wind:
    """Mean wind plus gusts: an Ornstein-Uhlenbeck process (2 s correlation), seeded."""

    def __init__(self, mean_m_s: np.ndarray, gust_m_s: float, rng: np.random.Generator, tau_s: float = 2.0):
        self.mean, self.sigma, self.rng, self.tau = mean_m_s, gust_m_s, rng, tau_s
        self.gust = np.zeros(3)

    def sample(self, dt: float) -> np.ndarray | None:
        if self.sigma <= 0 and not self.mean.any():
            return None
        if self.sigma > 0:
            a = np.exp(-dt / self.tau)
            self.gust = a * self.gust + self.sigma * np.sqrt(1 - a * a) * self.rng.standard_normal(3)
        return self.mean + self.gust


class Sitl:
    def __init__(self, world: World, config: SitlConfig):
        if world.dims != 3:
            raise ValueError(f"{world.name} is a 2D world; the SITL flies in 3D worlds")
        self.world = world
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        from sitl.vehicle import RESPONSES

        self.autopilot = Autopilot(world.start, RESPONSES[config.response], rng=np.random.default_rng(config.seed + 7919))
        error = ESTIMATE_ERRORS[config.estimate_error]
        self.estimate_error = None if error.is_zero else EstimateError(error, np.random.default_rng(config.seed + 104729))
        self.endpoint = MavlinkEndpoint(self.autopilot, config.home, on_log=self._log_line,
                                        position_noise_m=config.position_noise_m, rng=self.rng,
                                        estimate_error=self.estimate_error)
        self.referee = Referee(world, self.autopilot)
        self.truth_track = TruthTrack()
        self.links: list[UdpLink] = []
        self.wind = Wind(np.array(config.wind_m_s, dtype=float), config.gust_m_s, self.rng)
        self.camera = None
        self.sensor_server = None
        self._stop: asyncio.Event | None = None  # made in run(), inside the event loop
        self.wall_started = 0.0
        self.frames_rendered = 0

    def _log_line(self, text: str) -> None:
        print(f"sitl: {text}", file=sys.stderr)

    def _open_links(self) -> None:
        for url in (self.config.mavlink, self.config.gcs):
            if url:
                self.links.append(self._open_link(url))

    def _open_link(self, url: str) -> UdpLink:
        link = UdpLink(url, lambda data, addr: self._receive(link, data, addr))
        link.start()
        return link

    def _receive(self, link: UdpLink, data: bytes, addr) -> None:
        for reply in self.endpoint.receive(data, addr):
            link.send(reply, addr)

    def _broadcast(self, packets: list[bytes]) -> None:
        for data in packets:
            for link in self.links:
                link.send(data)

    async def run(self) -> dict:
        self._stop = asyncio.Event()
        handle_signals(self._stop, self._write_report if self.config.report else None)
        self._open_links()
        if self.config.camera or self.config.sensors:
            from sitl.camera import DepthCamera

            self.camera = DepthCamera(self.world, size=self.config.camera_size, rng=self.rng,
                                      renderer=self.config.renderer) \
                if self.config.camera else None
        if self.config.sensors:
            from sitl.sensor_server import SensorServer

            self.sensor_server = SensorServer(self.config.sensors)
            await self.sensor_server.start()
        self._log_line(f"flying {self.world.name}; MAVLink {self.config.mavlink}"
                       f"{', GCS ' + self.config.gcs if self.config.gcs else ''}"
                       f"{', sensors ' + self.config.sensors if self.config.sensors else ''}, speed x{self.config.speed:g}")
        if self.config.wait_for_sensors and self.sensor_server:
            while not self.sensor_server.has_clients() and not self._stop.is_set():
                await asyncio.sleep(0.01)
        log_file = open(self.config.log, "w") if self.config.log else None
        try:
            await self._loop(log_file)
        finally:
            if log_file:
                log_file.close()
            if self.sensor_server:
                await self.sensor_server.stop()
            for link in self.links:
                link.close()
        return self._write_report()

    def _write_report(self) -> dict:
        report = self.report()
        if self.config.report:
            write_report(self.config.report, report)
        return report

    async def _loop(self, log_file) -> None:
        ap = self.autopilot
        speed = self.config.speed
        self.wall_started = time.monotonic()
        sim_at_start = ap.time_s
        next_frame = 0.0
        next_log = 0.0
        camera_period = 1.0 / self.config.camera_rate_hz if self.config.camera_rate_hz > 0 else float("inf")
        while not self._stop.is_set():
            wall = time.monotonic() - self.wall_started
            target = sim_at_start + wall * speed
            budget_end = time.monotonic() + 0.02  # keep the sockets served
            while ap.time_s < target and time.monotonic() < budget_end:
                ap.update(PHYSICS_DT_S, self.wind.sample(PHYSICS_DT_S))
                if self.estimate_error is not None:
                    self.estimate_error.step(PHYSICS_DT_S)
                self.referee.check(ap.time_s)
                self._broadcast(self.endpoint.pending(ap.time_s))
                if ap.time_s >= next_log:
                    next_log = ap.time_s + 0.1
                    if log_file:
                        log_file.write(json.dumps(self.referee.log_record()) + "\n")
                    if self.estimate_error is not None:
                        self.truth_track.add(ap.time_s, ap.state, self._estimated_state())
                if ap.time_s >= next_frame:
                    next_frame = ap.time_s + camera_period
                    await self._sensor_frame()
                if self.config.duration_s is not None and ap.time_s >= self.config.duration_s:
                    self._stop.set()
                    break
            await asyncio.sleep(0.001 if ap.time_s >= target else 0)

    async def _sensor_frame(self) -> None:
        if self.camera is None or self.sensor_server is None or not self.sensor_server.has_clients():
            return
        truth = self.autopilot.state
        if self.estimate_error is None:
            frame = self.camera.capture(truth, self.autopilot.time_s)
        else:
            frame = capture_at_estimate(self.camera, truth, self._estimated_state(), self.autopilot.time_s)
        self.frames_rendered += 1
        await self.sensor_server.publish(frame)

    def _estimated_state(self):
        """The vehicle as its estimator has it: the truth moved by the estimate's error."""
        estimate = self.autopilot.state.copy()
        estimate.position_m = estimate.position_m + self.estimate_error.offset_m
        return estimate

    def report(self) -> dict:
        wall = max(time.monotonic() - self.wall_started, 1e-9)
        out = self.referee.report()
        out["real_time_factor"] = round(self.autopilot.time_s / wall, 2)
        out["depth_frames_sent"] = self.frames_rendered
        c = self.endpoint.counters
        out["mavlink"] = {"received": c.received, "bad_data": c.bad_data, "unknown": c.unknown, "ignored": c.ignored}
        if self.estimate_error is not None:  # the referee judges the truth; the vehicle flew on the estimate
            out["judged_at"] = "truth"
            out["estimate_error_m"] = self.truth_track.error_summary()
            out["truth_track"] = self.truth_track.rows
        return out
