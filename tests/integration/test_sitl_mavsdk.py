"""The same flight driven by MAVSDK 4.x (its asyncio API) as a real peer of the SITL."""

from __future__ import annotations

import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from tests.integration.sitl_process import read_report, sitl


async def _until(stream, cond, timeout_s):
    async def scan():
        async for item in stream:
            if cond(item):
                return item
    return await asyncio.wait_for(scan(), timeout_s)


async def _poll(getter, cond, timeout_s):
    """MAVSDK's subscriptions report changes only; poll the current value instead."""
    deadline = asyncio.get_running_loop().time() + timeout_s
    last = None
    while asyncio.get_running_loop().time() < deadline:
        last = await getter()
        if cond(last):
            return last
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out; last value {last}")


async def _fly(port: int) -> dict:
    seen = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        await action.set_takeoff_altitude(1.5)
        await action.arm()
        await _until(telemetry.subscribe_armed(), lambda armed: armed, 10)
        await action.takeoff()
        await _until(telemetry.subscribe_position_velocity_ned(),
                     lambda pv: abs(pv.position.down_m + 1.5) < 0.2, 30)
        await offboard.set_position_ned(PositionNedYaw(6.0, 5.0, -1.5, 30.0))
        await offboard.start()
        seen["offboard_mode"] = FlightMode(await _poll(telemetry.flight_mode, lambda m: FlightMode(m) == FlightMode.OFFBOARD, 10))
        pv = await _until(telemetry.subscribe_position_velocity_ned(),
                          lambda pv: abs(pv.position.north_m - 6.0) < 0.15 and abs(pv.position.east_m - 5.0) < 0.15,
                          40)
        seen["reached"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        attitude = await _until(telemetry.subscribe_attitude_euler(), lambda a: True, 5)
        seen["yaw_deg"] = attitude.yaw_deg
        await offboard.stop()
        seen["after_stop"] = FlightMode(await _poll(telemetry.flight_mode, lambda m: FlightMode(m) == FlightMode.HOLD, 10))
        battery = await _until(telemetry.subscribe_battery(), lambda b: True, 10)
        seen["battery"] = battery.remaining_percent
        await action.land()
        await _until(telemetry.subscribe_armed(), lambda armed: not armed, 40)
    return seen


def test_mavsdk_flies_the_sitl(tmp_path):
    with sitl("indoor-simple-3d", tmp_path, speed=3.0) as (port, _, report_path):
        seen = asyncio.run(_fly(port))
    assert seen["offboard_mode"] == FlightMode.OFFBOARD and seen["after_stop"] == FlightMode.HOLD
    assert abs(seen["reached"][2] + 1.5) < 0.3
    assert abs(seen["yaw_deg"] - 30.0) < 5.0  # NED yaw, degrees from north
    assert 0.9 < seen["battery"] <= 1.0 or 90 < seen["battery"] <= 100
    report = read_report(report_path)
    assert not report["crashed"] and report["collisions"] == []
