"""`trilha bench cycle` replays a flight's planning cycle: it plans, from where the camera
is, to the goal, and says what each phase cost."""

from __future__ import annotations

import numpy as np

from companion.bench_cycle import cycle_times, format_table, wander_m
from companion.bench_mapping import camera_path
from mapping import resolve_world


def test_cycles_plan_along_the_route_and_the_table_reads_them():
    world = resolve_world("indoor-simple-3d")
    rows = cycle_times(world, camera_path(world, 0.2), "astar", plan_every=10, cycles=3)
    assert len(rows) == 3
    for row in rows:
        assert row["status"] == "ok"
        assert 0 < row["route_check_s"] < row["cycle_s"] and row["search_s"] > 0
    table = format_table(rows, world.name, "astar")
    assert "| route check |" in table and "2 planning cycles after the first" in table


def test_the_wander_moves_as_px4s_estimate_does():
    offsets = wander_m(15 * 60, 1 / 15, np.random.default_rng(1))
    change_5s = np.abs(offsets[75:] - offsets[:-75])
    assert 0.05 < np.percentile(change_5s[:, 0], 95) < 1.0
    assert np.percentile(change_5s[:, 2], 95) > np.percentile(change_5s[:, 0], 95)  # mostly in height
