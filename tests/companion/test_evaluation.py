"""The benchmark suite on a tiny configuration: sweeps, the unknown-map stage, reports."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.evaluation.report import cell_stats, make_report, markdown, read_runs, write_runs
from companion.evaluation.sweep import run_cell_process, sweep
from companion.evaluation.unknown import fly_unknown, ray_directions, reveal, walk
from tests.companion.test_plan_cli import trilha
from tests.conftest import world


def test_unknown_stage_reveals_the_map_and_replans_around_what_it_sees():
    w = world("small-unstructured-2d")
    run = fly_unknown(w, "astar", seed=0)
    assert run.status == "ok" and run.plans > 1  # it had to replan: the map was unknown
    np.testing.assert_allclose(run.flown_m[0], w.start)
    np.testing.assert_allclose(run.flown_m[-1], w.goal)
    dense = np.vstack([run.flown_m[i] + (run.flown_m[i + 1] - run.flown_m[i]) * t
                       for i in range(len(run.flown_m) - 1) for t in np.linspace(0, 1, 20)[:, None]])
    assert (w.clearance(dense) > w.robot_radius_m).all()  # flown without touching the real obstacles


def test_line_of_sight_reveal_stops_at_the_first_obstacle():
    from mapping import OccupancyGrid

    occ = np.zeros((20, 20), dtype=bool)
    occ[10, :] = True  # a wall at x = 10
    occ[15, :] = True  # and one behind it
    truth = OccupancyGrid(occ, np.zeros(2), 1.0)
    known = np.zeros_like(occ)
    reveal(truth, known, np.array([5.5, 10.5]), ray_directions(2, 360), 30.0)
    assert known[10].sum() > 5 and not known[15].any()
    piece, rest = walk(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]), 4.0)
    np.testing.assert_allclose(piece[-1], [3.0, 1.0])
    np.testing.assert_allclose(rest[0], [3.0, 1.0])


def test_a_crashing_cell_is_recorded_and_the_sweep_goes_on():
    good = dict(world="small-simple-2d", planner="astar", runs=2, mode="known", time_limit_s=5.0)
    bad = dict(good, world="no-such-world")
    rows = sweep([bad, good], workers=2)
    assert [r["status"] for r in rows[:2]] == ["crashed", "crashed"] and "no-such-world" in rows[0]["world"]
    assert [r["status"] for r in rows[2:]] == ["ok", "ok"]
    assert all(r["collision_free"] for r in rows[2:]) and rows[2]["peak_rss_mb"] > 0


def test_report_from_csv_alone_with_the_dissertations_columns(tmp_path):
    rows = run_cell_process(dict(world="small-simple-2d", planner="astar", runs=3, mode="unknown"))
    rows += run_cell_process(dict(world="small-simple-2d", planner="pso", runs=2, mode="unknown",
                                  params={"init": "random", "iterations": 30}))
    write_runs(rows, tmp_path)
    back = read_runs(tmp_path)
    assert len(back) == 5 and {r["planner"] for r in back} == {"astar", "pso"}
    stats = cell_stats(back)
    astar = stats[("small-simple-2d", "astar", "unknown")]
    assert astar["found"] == 3 and astar["completeness_pct"] == 100 and astar["time_best_s"] <= astar["time_worst_s"]
    text = markdown(stats)
    assert "Table 6.1" in text and "| astar |" in text
    assert "1.18" in text  # the dissertation's A* mean time on this map sits beside ours
    summary = make_report(tmp_path, "# tiny")
    assert (tmp_path / "small-simple-2d-unknown-paths.png").stat().st_size > 10_000
    assert "![small-simple-2d-unknown-distributions]" in summary.read_text()


def test_bench_cli_refuses_bad_options_in_one_line(tmp_path):
    out = trilha("bench", "planners", "--runs", "0")
    assert out.returncode == 2 and "--runs" in out.stderr and "Traceback" not in out.stderr
    out = trilha("bench", "report", str(tmp_path))
    assert out.returncode == 2 and "runs.csv" in out.stderr
    out = trilha("bench", "response", "--autopilots", "px5")
    assert out.returncode == 2 and "--autopilots" in out.stderr and "Traceback" not in out.stderr


def test_px4_benchmarks_without_a_px4_say_how_to_get_one(monkeypatch):
    monkeypatch.setenv("TRILHA_PX4_RUNNER", "/nonexistent/run-px4")
    for args in (("bench", "flights", "--autopilot", "px4", "--runs", "1"), ("bench", "response")):
        out = trilha(*args)
        assert out.returncode == 2 and "TRILHA_PX4_RUNNER" in out.stderr and "Traceback" not in out.stderr


def test_the_same_sweep_runs_on_a_local_ray_instance():
    spec = dict(world="small-simple-2d", planner="astar", runs=2, mode="known", time_limit_s=5.0)
    rows = sweep([spec, dict(spec, planner="rrtconnect")], executor="ray")
    assert [(r["planner"], r["status"]) for r in rows] == [("astar", "ok")] * 2 + [("rrtconnect", "ok")] * 2
    assert all(r["collision_free"] for r in rows)


def test_flight_suites_draw_the_first_track_of_each_cell(tmp_path):
    from companion.bench_flights import _first_tracks, write_tracks

    report = tmp_path / "r.json"
    report.write_text(json.dumps({"track": [[0.0, 2.0, 4.0, 1.0], [5.0, 6.0, 5.0, 1.5], [9.0, 19.0, 9.0, 3.0]]}))
    rows = [dict(world="indoor-simple-3d", planner="astar", success=True, report=str(report)),
            dict(world="indoor-simple-3d", planner="astar", success=True, report="/nonexistent"),  # not read: 2nd run
            dict(world="indoor-simple-3d", planner="pso", success=False, report="")]
    cells, worlds = _first_tracks(rows, lambda r: f"{r['world']} {r['planner']}", lambda r: r["world"])
    assert list(cells) == ["indoor-simple-3d astar"] and list(worlds) == ["indoor-simple-3d"]
    figs = write_tracks(tmp_path, cells, worlds)
    assert figs[0].stat().st_size > 10_000
    assert json.loads((tmp_path / "tracks.jsonl").read_text().splitlines()[0])["label"] == "indoor-simple-3d astar"


def test_stress_bench_flies_the_seeds_asked_with_the_settings_given(tmp_path):
    import argparse

    from companion.bench_stress import demo_command

    config = tmp_path / "variant.toml"
    config.write_text("look_along_lanes = true\n")
    args = argparse.Namespace(planner="astar", speed=2.0, flight_speed=1.0, response="px4", config=str(config),
                              autopilot="sitl")
    cmd = demo_command(args, tmp_path / "w.json", 12, tmp_path / "r.json", tmp_path / "p.png")
    assert cmd[cmd.index("--seed") + 1] == "12" and cmd[cmd.index("--config") + 1] == str(config.resolve())
    assert cmd[cmd.index("--speed") + 1] == "2.0" and cmd[cmd.index("--response") + 1] == "px4"
    # on PX4 the SITL's own options are left out (the speed factor is PX4's; the follower has no response)
    on_px4 = demo_command(argparse.Namespace(**dict(vars(args), autopilot="px4")), tmp_path / "w.json", 12,
                          tmp_path / "r.json", tmp_path / "p.png")
    assert "--speed" not in on_px4 and "--response" not in on_px4 and on_px4[on_px4.index("--seed") + 1] == "12"
    assert "--config" not in demo_command(argparse.Namespace(**dict(vars(args), config=None)), tmp_path / "w.json",
                                          0, tmp_path / "r.json", tmp_path / "p.png")
    import os
    import subprocess

    from tests.companion.test_plan_cli import TRILHA

    out = subprocess.run([*TRILHA, "bench", "stress", "--autopilot", "px4", "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, PYTHONWARNINGS="ignore", TRILHA_PX4_RUNNER=str(tmp_path / "no-runner")))
    assert out.returncode == 2 and "TRILHA_PX4_RUNNER" in out.stderr and "Traceback" not in out.stderr
    out = trilha("bench", "stress", "--first-seed", "-1", "--out", str(tmp_path / "o"))
    assert out.returncode == 2 and "--first-seed" in out.stderr and "Traceback" not in out.stderr
    out = trilha("bench", "stress", "--config", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o"))
    assert out.returncode == 2 and "none.toml" in out.stderr and "Traceback" not in out.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("speed_m_s = 'fast'\n")
    out = trilha("bench", "stress", "--config", str(bad), "--out", str(tmp_path / "o"))
    assert out.returncode == 2 and "speed_m_s" in out.stderr and "Traceback" not in out.stderr
