"""The estimate's horizontal accuracy reaches the companion's link as each autopilot reports
it (GPS_RAW_INT h_acc, through MAVSDK): the SITL reports what its estimate-error model
amounts to, PX4 SIH its own. The companion keeps the area's sides by it en route
(`companion.flight.Flight._en_route_room_m`)."""

from __future__ import annotations

import asyncio

import pytest

from companion import px4_sitl
from companion.vehicle_link import VehicleLink
from sitl.estimate_error import PX4_SIH_ESTIMATE
from tests.integration.px4_runner import require_runner
from tests.integration.sitl_process import sitl


async def _reported_accuracy(url: str, timeout_s: float = 20.0) -> float:
    link = VehicleLink()
    await link.connect(url, timeout_s=timeout_s)
    try:
        deadline = asyncio.get_running_loop().time() + timeout_s
        while link.horizontal_accuracy_m is None:
            if asyncio.get_running_loop().time() > deadline:
                raise AssertionError(f"no horizontal accuracy reported on {url} within {timeout_s} s")
            await asyncio.sleep(0.1)
        return link.horizontal_accuracy_m
    finally:
        await link.close()


@pytest.mark.parametrize("estimate_error, expected_m", [("px4", PX4_SIH_ESTIMATE.horizontal_accuracy_m), ("none", 0.01)])
def test_the_sitl_reports_its_estimates_accuracy(tmp_path, estimate_error, expected_m):
    with sitl("none", tmp_path, speed=2.0, extra=("--estimate-error", estimate_error)) as (port, _, _):
        reported = asyncio.run(_reported_accuracy(f"udpin://127.0.0.1:{port}"))
    assert reported == pytest.approx(expected_m, abs=0.002)


def test_px4_reports_an_accuracy_the_companion_reads(tmp_path):
    runner = require_runner("reading PX4's reported accuracy")
    px4 = px4_sitl.start(workdir=tmp_path / "px4", runner=runner)
    try:
        reported = asyncio.run(_reported_accuracy(px4_sitl.OFFBOARD_URL))
    finally:
        px4.stop()
    assert 0.05 < reported < 5.0, reported  # PX4 SIH's simulated receiver said 0.9 m when this was written
