"""The companion's vehicle link against the SITL's PX4 habits, over real UDP MAVLink with MAVSDK:
after a landing PX4 stays in LAND, disarms by itself and refuses to arm there with one terse
line; the link leaves LAND first, and when refused it reports the autopilot's own words."""

from __future__ import annotations

import asyncio

import pytest
from mavsdk.asyncio.plugins.telemetry import FlightMode

import companion.vehicle_link as vehicle_link
from companion.vehicle_link import VehicleLink, VehicleRefused
from tests.integration.sitl_process import sitl


async def _until(predicate, timeout_s=10.0):
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not await predicate():
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError("timed out")
        await asyncio.sleep(0.05)


def test_land_then_fly_again_the_px4_way(tmp_path, monkeypatch):
    async def run(port):
        link = VehicleLink()
        await link.connect(f"udpin://127.0.0.1:{port}")
        seen = {}
        try:
            await _until(lambda: _value(link.armable is True))
            await link.take_off(1.5, timeout_s=60)
            await link.land(timeout_s=60)  # returns once the autopilot has disarmed by itself
            seen["after_landing"] = await link.mode()
            await _until(lambda: _value(link.armable is False))  # PX4's checks fail in LAND
            with monkeypatch.context() as patch:  # without the habit: refused, and why
                patch.setattr(vehicle_link, "_NO_ARMING_MODES", ())
                with pytest.raises(VehicleRefused) as refused:
                    await link.arm(armable_timeout_s=0.2)
            seen["refusal"] = str(refused.value)
            await link.arm()  # leaves LAND for hold, waits for the checks, arms
            await _until(lambda: _value(link.armed))
            seen["mode_when_armed"] = await link.mode()
            await link.action.disarm()
        finally:
            await link.close()
        return seen

    with sitl("none", tmp_path, speed=4.0) as (port, _, _):
        seen = asyncio.run(run(port))
    assert seen["after_landing"] == FlightMode.LAND
    assert "Resolve system health failures first" in seen["refusal"]
    assert seen["mode_when_armed"] == FlightMode.HOLD


async def _value(v):
    return v
