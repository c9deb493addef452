"""The SITL speed factor a flight test flies at: the one it asks for, scaled down on a slow
machine, never below real time.

Why: a flight test asks for 2-4x real time to finish sooner, chosen on a machine where the
companion, the SITL and its renderer kept up at that factor on two cores. The companion's
work per vehicle-second is fixed, so on a machine k times slower the same factor asks k
times more of the CPU than the vehicle ever would in real time. On a machine measured 3-4x
slower (2026-12-24: `trilha plan --world forest-3d --planner astar` 157-232 ms against the
38-46 ms of docs/results/planners-known), three SITL flight tests at 2-3x failed a fresh-clone
CI run with the map lagging 1-2 s behind (two of them collided with the floor at touch-down),
at the landed commit as well as after it; at 1x the same two passed there. Scaled, each test
asks the CPU for what it was written for.

`TRILHA_TEST_SLOWNESS` sets the machine's slowness instead of measuring it (1: as fast as the
reference machine; the factors are then used as written).
"""

from __future__ import annotations

import os
import sys
import time
from functools import lru_cache

# This loop's time on the machine the factors were chosen on, inferred: on the slow machine
# above it took 0.24-0.27 s beside a plan of 230 ms; scaled by 42 / 230 ms.
REFERENCE_LOOP_S = 0.046


def _loop_s() -> float:
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        total = 0
        for i in range(2_000_000):
            total += i
        best = min(best, time.perf_counter() - t)
    return best


@lru_cache(maxsize=None)
def slowness() -> float:
    """How many times slower this machine runs Python than the reference one (at least 1)."""
    forced = os.environ.get("TRILHA_TEST_SLOWNESS")
    if forced:
        return max(float(forced), 1.0)
    value = max(_loop_s() / REFERENCE_LOOP_S, 1.0)
    if value > 1.5:
        print(f"\n[sim_speed] this machine runs Python {value:.1f}x slower than the reference: SITL flight tests "
              f"fly at their factor / {value:.1f} (at least real time)", file=sys.stderr)
    return value


def sim_speed(requested: float) -> float:
    """`requested` scaled down by `slowness`, at least 1 (real time) unless asked for less."""
    requested = float(requested)
    if requested <= 1.0:
        return requested
    return round(max(requested / slowness(), 1.0), 2)
