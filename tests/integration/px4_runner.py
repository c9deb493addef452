"""The PX4 SITL runner for integration tests, or a loud skip (a failure under TRILHA_REQUIRE_PX4=1).

PX4 is found through `companion.px4_sitl.find_runner` (`TRILHA_PX4_RUNNER`, or
`../shared/px4/run-px4` beside this repository). Where there is none, a test that needs it
is reported as skipped with the reason and how to enable it; `.ci/run` sets
`TRILHA_REQUIRE_PX4=1`, which turns that into a failure, so CI never passes without PX4.
"""

from __future__ import annotations

import os

import pytest

from companion import px4_sitl


def require_runner(what: str):
    """The runner's path, or skip / fail saying that `what` did not run and how to enable it."""
    runner = px4_sitl.find_runner()
    if runner is None:
        if os.environ.get("TRILHA_REQUIRE_PX4") == "1":
            pytest.fail(f"TRILHA_REQUIRE_PX4=1 but {px4_sitl.how_to_enable()}")
        pytest.skip(f"{what} did not run: {px4_sitl.how_to_enable()}")
    return runner
