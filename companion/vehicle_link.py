"""The companion's link to the autopilot through MAVSDK 4.x (asyncio API).

The only place where the companion meets NED: everything in and out of this class is
ENU (x east, y north, z up; yaw from east, counter-clockwise, degrees).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync, PositionNedYaw, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from mapping.frames import enu_to_ned, ned_to_enu  # noqa: F401  (re-exported: tests and callers use them here)


def horizontal_accuracy_or_none(value_m) -> float | None:
    """A reported horizontal accuracy (m), None where it says nothing: GPS_RAW_INT's h_acc is 0
    when unknown, and a value that is not a finite positive number is no report either."""
    try:
        value = float(value_m)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) and value > 0 else None


def yaw_enu_to_ned_deg(yaw_deg: float) -> float:
    return (90.0 - yaw_deg + 180.0) % 360.0 - 180.0


async def _retry(call, attempts: int = 5, what: str = "command"):
    """MAVSDK gives up on a command after ~1 s without an answer; a busy link deserves more tries."""
    for attempt in range(attempts):
        try:
            return await call()
        except Exception as exc:  # MAVSDK's ActionError / OffboardError; only TIMEOUT is retried
            if "TIMEOUT" not in str(exc).upper() or attempt == attempts - 1:
                raise
            await asyncio.sleep(0.2)


OFFBOARD_SHOWN_WITHIN_S = 2.0  # an acknowledged switch to OFFBOARD must show in the mode within this
OFFBOARD_TRIES = 3
OFFBOARD_DENIED_WAIT_S = 1.0  # wall seconds of streaming before a denied switch is asked for again


class VehicleRefused(RuntimeError):
    """The autopilot refused a command; the message carries what it said about it."""


TAKEOFF_REACHED_M = 0.15  # a take-off is done within this of its altitude ...
TAKEOFF_ENDED_NEAR_M = 0.5  # ... or within this once the autopilot has ended its take-off ...
TAKEOFF_SETTLE_S = 5.0  # ... or this long after it did

# PX4's LAND and RTL forbid arming ("Arming denied: Resolve system health failures first"
# after a landing): switch to hold before arming again.
_NO_ARMING_MODES = (FlightMode.LAND, FlightMode.RETURN_TO_LAUNCH)


class VehicleLink:
    """Telemetry, actions and offboard setpoints, in ENU.

    It flies PX4 the way PX4 wants (these habits were seen on PX4's SITL): leave LAND before
    arming again, arm only when the autopilot says it is armable (MAVSDK's health_all_ok can
    be true when it is not) and report the autopilot's own words when it refuses; a
    landing ends with the autopilot disarming by itself, which is the end of the flight.
    MAVSDK addresses every command to the autopilot's component (1).
    """

    def __init__(self):
        self.mavsdk: Mavsdk | None = None
        self.position_m = np.full(3, np.nan)
        self.velocity_m_s = np.zeros(3)
        self.armed = False
        self.on_ground = False  # the autopilot's land detector says it is on the ground (EXTENDED_SYS_STATE)
        self.flight_mode = FlightMode.UNKNOWN
        self.flight_mode_since_wall = time.monotonic()  # when the mode last changed (time.monotonic)
        # The companion holds the vehicle in OFFBOARD: from a switch that the mode showed
        # until the companion itself leaves it (land, hold, return).
        self.offboard_held = False
        self.battery_remaining: float | None = None  # 0..1
        # The position estimate's horizontal accuracy as the autopilot reports it (GPS_RAW_INT
        # h_acc, m); None until it has, or while it reports it unknown (0).
        self.horizontal_accuracy_m: float | None = None
        self.last_telemetry_wall = time.monotonic()  # when the autopilot was last heard
        self.armable: bool | None = None  # None until the autopilot has said
        self.status_texts: deque[tuple[float, str]] = deque(maxlen=20)  # (wall time, text)
        # Called with each attitude message's stamp (the autopilot's time since boot, s):
        # the flight's vehicle clock (`companion.sensor_link.VehicleClock.observe_autopilot`).
        self.on_autopilot_time: Callable[[float], None] | None = None
        self._tasks: list[asyncio.Task] = []

    async def connect(self, url: str, timeout_s: float = 30.0) -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self.mavsdk = Mavsdk(config)
        await self.mavsdk.add_any_connection(url)
        system = await self.mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise ConnectionError(f"no autopilot answered on {url} within {timeout_s} s")
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.telemetry = TelemetryAsync(system)
        self._tasks = [asyncio.create_task(self._watch_position()), asyncio.create_task(self._watch_armed()),
                       asyncio.create_task(self._watch_battery()), asyncio.create_task(self._watch_health()),
                       asyncio.create_task(self._watch_status_text()), asyncio.create_task(self._watch_flight_mode()),
                       asyncio.create_task(self._watch_autopilot_time()),
                       asyncio.create_task(self._watch_landed_state()),
                       asyncio.create_task(self._watch_raw_gps())]
        deadline = asyncio.get_running_loop().time() + timeout_s
        while np.isnan(self.position_m).any():
            if asyncio.get_running_loop().time() > deadline:
                raise ConnectionError("the autopilot sends no local position")
            await asyncio.sleep(0.05)

    async def _watch_position(self) -> None:
        async for pv in self.telemetry.subscribe_position_velocity_ned():
            self.last_telemetry_wall = time.monotonic()
            self.position_m = ned_to_enu([pv.position.north_m, pv.position.east_m, pv.position.down_m])
            self.velocity_m_s = ned_to_enu([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s])

    async def _watch_autopilot_time(self) -> None:
        async for attitude in self.telemetry.subscribe_attitude_euler():
            if self.on_autopilot_time is not None and attitude.timestamp_us:
                self.on_autopilot_time(attitude.timestamp_us * 1e-6)

    async def _watch_battery(self) -> None:
        async for battery in self.telemetry.subscribe_battery():
            value = float(battery.remaining_percent)
            if math.isfinite(value):
                self.battery_remaining = value / 100.0  # MAVSDK reports percent, 0-100

    async def _watch_raw_gps(self) -> None:
        async for gps in self.telemetry.subscribe_raw_gps():
            self.horizontal_accuracy_m = horizontal_accuracy_or_none(gps.horizontal_uncertainty_m)

    async def _watch_armed(self) -> None:
        async for armed in self.telemetry.subscribe_armed():
            self.armed = bool(armed)

    async def _watch_landed_state(self) -> None:
        async for state in self.telemetry.subscribe_landed_state():
            self.on_ground = LandedState(state) == LandedState.ON_GROUND

    async def _watch_health(self) -> None:
        async for health in self.telemetry.subscribe_health():
            self.armable = bool(health.is_armable)

    async def _watch_flight_mode(self) -> None:
        async for mode in self.telemetry.subscribe_flight_mode():
            mode = FlightMode(mode)
            if mode != self.flight_mode:
                self.flight_mode, self.flight_mode_since_wall = mode, time.monotonic()

    async def _watch_status_text(self) -> None:
        async for status in self.telemetry.subscribe_status_text():
            self.status_texts.append((time.monotonic(), str(status.text)))

    def said_since(self, wall_s: float) -> list[str]:
        """What the autopilot has said (STATUSTEXT) since `wall_s` (time.monotonic)."""
        return [text for t, text in list(self.status_texts) if t >= wall_s]

    async def mode(self) -> FlightMode:
        return FlightMode(await self.telemetry.flight_mode())

    async def _refused(self, what: str, exc: Exception, since_wall: float) -> VehicleRefused:
        await asyncio.sleep(0.3)  # the reason may arrive just after the COMMAND_ACK
        return VehicleRefused(f"{what} refused ({exc}); the autopilot says: {self._reason_since(since_wall)}")

    def _reason_since(self, since_wall: float) -> str:
        """The autopilot's last words (up to three STATUSTEXTs) since just before `since_wall`."""
        said = self.said_since(since_wall - 0.5)
        return "; ".join(said[-3:]) if said else "no reason given"

    async def arm(self, armable_timeout_s: float = 30.0) -> None:
        """Arm as PX4 wants: out of LAND/RTL first, then once its pre-arm checks pass."""
        if not self.armed and await self.mode() in _NO_ARMING_MODES:
            await _retry(self.action.hold)
            deadline = time.monotonic() + 5.0
            while await self.mode() in _NO_ARMING_MODES and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
        deadline = time.monotonic() + armable_timeout_s
        while self.armable is False and time.monotonic() < deadline:  # None: never said; try anyway
            await asyncio.sleep(0.1)
        asked = time.monotonic()
        try:
            await _retry(self.action.arm)
        except Exception as exc:  # MAVSDK's ActionError: the autopilot's reason is in its STATUSTEXT
            raise await self._refused("arming", exc, asked) from None

    async def take_off(self, altitude_m: float, timeout_s: float = 60.0, clock=None) -> None:
        await _retry(lambda: self.action.set_takeoff_altitude(float(altitude_m)))
        await self.arm()
        asked = time.monotonic()
        try:
            await _retry(self.action.takeoff)
        except Exception as exc:
            raise await self._refused("take-off", exc, asked) from None
        # Done when the vehicle is at the altitude, or once the autopilot has ended its own
        # take-off (PX4: TAKEOFF, then HOLD) near enough to it: PX4 SIH's height estimate
        # wanders +-0.5 m, and waiting for it to come within 0.15 m once took 83 s of
        # hovering in HOLD, where its wander met the floor. The companion's own setpoints
        # (and their outer loop) hold the altitude better than that.
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        seen_takeoff, ended_at = False, None
        while abs(self.position_m[2] - altitude_m) > TAKEOFF_REACHED_M:
            now = loop.time()
            if now > deadline:
                raise TimeoutError(f"take-off to {altitude_m} m did not finish in {timeout_s} s")
            if ended_at is None:
                mode = await self.mode()
                seen_takeoff |= mode == FlightMode.TAKEOFF
                if seen_takeoff and mode != FlightMode.TAKEOFF:
                    ended_at = now
            if ended_at is not None and (abs(self.position_m[2] - altitude_m) <= TAKEOFF_ENDED_NEAR_M
                                         or now - ended_at > TAKEOFF_SETTLE_S):
                return
            await asyncio.sleep(0.05)

    async def start_offboard(self) -> None:
        """Switch to OFFBOARD (DO_SET_MODE 1, 6), and return once the autopilot's mode shows
        it. Setpoints must already be streaming: PX4 accepts the switch only while they arrive.

        Why the mode is checked: once, on PX4 SIH, the switch was acknowledged and the mode
        stayed AUTO.LOITER for the whole mission; the companion streamed setpoints that
        nothing followed for 300 s. An acknowledged switch that does not show is asked for
        again, `OFFBOARD_TRIES` times in all, and then refused.

        A denied switch is asked for again too, after `OFFBOARD_DENIED_WAIT_S`: an autopilot
        denies it when the stream has had a gap ("no setpoints streaming"), which a busy
        machine makes now and then."""
        asked = time.monotonic()
        for attempt in range(OFFBOARD_TRIES):
            try:
                await _retry(self.offboard.start)
            except Exception as exc:
                if "DENIED" in str(exc).upper() and attempt < OFFBOARD_TRIES - 1:
                    await asyncio.sleep(OFFBOARD_DENIED_WAIT_S)
                    continue
                raise await self._refused("offboard", exc, asked) from None
            deadline = time.monotonic() + OFFBOARD_SHOWN_WITHIN_S
            while time.monotonic() < deadline:
                if self.flight_mode == FlightMode.OFFBOARD:
                    self.offboard_held = True
                    return
                await asyncio.sleep(0.05)
        raise VehicleRefused(f"the autopilot acknowledged OFFBOARD {OFFBOARD_TRIES} times, but its mode stayed "
                             f"{self.flight_mode.name}; the autopilot says: {self._reason_since(asked)}")

    def send_setpoint_blocking(self, position_m, velocity_m_s, yaw_deg: float, acceleration_m_s2=None) -> None:
        """Position, velocity and (if given) acceleration feed-forward, ENU, and yaw; from any
        thread (the setpoint stream's). It goes through the one offboard plugin MAVSDK has
        for this system: a second plugin would resend its own last setpoint at 20 Hz
        alongside. Raises MAVSDK's OffboardError when refused."""
        n, e, d = enu_to_ned(position_m)
        vn, ve, vd = enu_to_ned(velocity_m_s)
        yaw = yaw_enu_to_ned_deg(yaw_deg)
        # `_plugin` is the blocking (ctypes) plugin under MAVSDK's asyncio wrapper, which
        # would otherwise hop through the shared default executor for every setpoint.
        plugin = self.offboard._plugin
        if acceleration_m_s2 is None:
            plugin.set_position_velocity_ned(PositionNedYaw(n, e, d, yaw), VelocityNedYaw(vn, ve, vd, yaw))
        else:
            an, ae, ad = enu_to_ned(acceleration_m_s2)
            plugin.set_position_velocity_acceleration_ned(PositionNedYaw(n, e, d, yaw), VelocityNedYaw(vn, ve, vd, yaw),
                                                          AccelerationNed(an, ae, ad))

    async def land(self, timeout_s: float = 60.0) -> None:
        await self._leave_offboard()
        await _retry(self.action.land)
        await self._until_disarmed(timeout_s, "land")

    async def _until_disarmed(self, timeout_s: float, what: str) -> None:
        deadline = asyncio.get_running_loop().time() + timeout_s
        while self.armed:
            if asyncio.get_running_loop().time() > deadline:
                raise TimeoutError(f"the vehicle did not {what} and disarm within {timeout_s} s")
            await asyncio.sleep(0.1)

    async def _leave_offboard(self) -> None:
        self.offboard_held = False
        try:
            await _retry(self.offboard.stop)
        except Exception:  # not in offboard: fine
            pass

    async def hold(self) -> None:
        await self._leave_offboard()
        await _retry(self.action.hold)

    async def return_home(self, timeout_s: float = 180.0) -> None:
        await self._leave_offboard()
        await _retry(self.action.return_to_launch)
        await self._until_disarmed(timeout_s, "return and land")

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass
        if self.mavsdk is not None:
            self.mavsdk.destroy()
            self.mavsdk = None


def yaw_towards_deg(delta) -> float:
    return math.degrees(math.atan2(delta[1], delta[0]))
