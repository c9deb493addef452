"""`trilha bench compare`: two flight benchmarks paired cell by cell."""

from __future__ import annotations

import csv

import pytest

from companion.bench_compare import compare, read_runs


def _write(path, rows):
    path.mkdir()
    with (path / "runs.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["world", "planner", "seed", "cruise_time_ratio", "tracking_error_p95_m"])
        w.writeheader()
        w.writerows(rows)


def test_cells_pair_on_world_and_planner_and_differences_are_relative(tmp_path):
    _write(tmp_path / "a", [dict(world="w", planner="astar", seed=0, cruise_time_ratio=1.0, tracking_error_p95_m=0.5),
                            dict(world="w", planner="astar", seed=1, cruise_time_ratio=1.2, tracking_error_p95_m=0.3),
                            dict(world="v", planner="astar", seed=0, cruise_time_ratio=1.0, tracking_error_p95_m=0.4)])
    _write(tmp_path / "b", [dict(world="w", planner="astar", seed=0, cruise_time_ratio=1.155, tracking_error_p95_m=""),
                            dict(world="w", planner="astar", seed=1, cruise_time_ratio=1.155, tracking_error_p95_m=0.2)])
    cells, table = compare(read_runs(tmp_path / "a"), read_runs(tmp_path / "b"), tolerance=0.1)
    assert len(cells) == 1  # only w x astar is in both
    a, b, diff = cells[0]["cruise_time_ratio"]
    assert (a, b) == pytest.approx((1.1, 1.155)) and diff == pytest.approx(0.05)
    a, b, diff = cells[0]["tracking_error_p95_m"]  # an empty value is left out of the mean
    assert (a, b) == pytest.approx((0.4, 0.2)) and diff == pytest.approx(-0.5)
    assert "0 of 1 cells agree within 10%" in table and "-50% **" in table


def test_a_directory_without_runs_is_named(tmp_path):
    with pytest.raises(ValueError, match="runs.csv: no such file"):
        read_runs(tmp_path)
    (tmp_path / "runs.csv").write_text("world,planner\nw,astar\n")
    with pytest.raises(ValueError, match="no column cruise_time_ratio"):
        read_runs(tmp_path)
