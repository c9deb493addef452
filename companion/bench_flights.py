"""`trilha bench flights`: whole missions through the SITL and the companion, seed after seed.

Each run is `trilha demo` in its own process (its own SITL child), so a crash or a hang
in one run is recorded as a failed run and the sweep goes on. Runs go one after another:
flights measure timing, and two of them sharing this machine's two cores would measure
the contention instead.

Per world x planner it reports what the companion issue asks for: collisions (from the
SITL's referee), success, replan latency (frame that revealed the blockage -> first
setpoint of the new trajectory, wall clock), setpoint period jitter (wall clock, against
the nominal period at the run's speed factor), and the cruise time over length / speed.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from companion.bench_cli import _progress, _select
from companion.cli import UserError

DEFAULT_WORLDS = "indoor-simple-3d,indoor-unstructured-3d,indoor-dynamic-3d"


def register_into(bsub) -> None:
    s = bsub.add_parser("flights", help="full missions through the SITL and the companion, per world x planner")
    s.add_argument("--scenarios", default=DEFAULT_WORLDS, help="comma-separated 3D built-in worlds or globs")
    s.add_argument("--planners", default="astar,rrtconnect", help="used for the first plan and for replanning")
    s.add_argument("--runs", type=int, default=5, help="seeds per world x planner")
    s.add_argument("--speed", type=float, default=1.0, metavar="K", help="SITL speed factor")
    s.add_argument("--timeout", type=float, default=600.0, metavar="S", help="wall seconds per run")
    s.add_argument("--out", default="out/bench-flights", metavar="DIR", help="runs.csv, summary.md, reports")
    s.set_defaults(handler=run_flights)


def fly_once(world: str, planner: str, seed: int, speed: float, report: Path, timeout_s: float) -> dict:
    """One `trilha demo` run; its report, or a failure record when it crashed or hung."""
    cmd = [sys.executable, "-m", "companion", "demo", "--world", world, "--planner", planner, "--replanner", planner,
           "--seed", str(seed), "--speed", str(speed), "--report", str(report), "--png", ""]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                              env=dict(os.environ, PYTHONWARNINGS="ignore"))
    except subprocess.TimeoutExpired:
        return {"success": False, "error": f"timed out after {timeout_s:.0f} s", "collisions": []}
    if not report.exists():
        tail = proc.stderr.strip().splitlines()[-1:] or [f"exit code {proc.returncode}"]
        return {"success": False, "error": f"crashed: {tail[0]}", "collisions": []}
    return json.loads(report.read_text())


def _row(world: str, planner: str, seed: int, r: dict) -> dict:
    return dict(world=world, planner=planner, seed=seed, success=bool(r.get("success")),
                collisions=len(r.get("collisions") or []), reached_goal=bool(r.get("reached_goal")),
                replans=r.get("replans", 0), replan_latency_p95_s=r.get("replan_latency_p95_s"),
                setpoint_jitter_p99_ms=r.get("setpoint_jitter_p99_ms"), cruise_time_ratio=r.get("cruise_time_ratio"),
                cruise_time_ratio_without_waits=r.get("cruise_time_ratio_without_waits"),
                flight_time_s=r.get("flight_time_s"), flown_length_m=r.get("flown_length_m"),
                min_clearance_m=r.get("min_clearance_m"), waited_s=r.get("waited_s", 0.0),
                median_plan_time_s=r.get("median_plan_time_s"), cpu_percent_mean=r.get("cpu_percent_mean"),
                max_rss_mb=r.get("max_rss_mb"), error=r.get("error") or "",
                latencies=r.get("replan_latencies_s") or [])


def _fmt(value, spec: str = ".1f", scale: float = 1.0) -> str:
    return "-" if value is None or (isinstance(value, float) and np.isnan(value)) else format(value * scale, spec)


def summarise(rows: list[dict], speed: float) -> str:
    lines = [f"speed factor {speed:g}; every cell pools its runs (latency: every replan of every run)", "",
             "| world | planner | success | collisions | replans (mean) | replan latency p95 ms | "
             "setpoint jitter p99 ms (worst run) | cruise time / (length/speed) mean (max) | without waits | "
             "min clearance m |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    cells = sorted({(r["world"], r["planner"]) for r in rows}, key=lambda c: (c[0], c[1]))
    for world, planner in cells:
        cell = [r for r in rows if r["world"] == world and r["planner"] == planner]
        lat = [v for r in cell for v in r["latencies"]]
        jit = [r["setpoint_jitter_p99_ms"] for r in cell if r["setpoint_jitter_p99_ms"] is not None]
        ratio = [r["cruise_time_ratio"] for r in cell if r["cruise_time_ratio"] is not None]
        nowait = [r["cruise_time_ratio_without_waits"] for r in cell if r["cruise_time_ratio_without_waits"] is not None]
        clear = [r["min_clearance_m"] for r in cell if r["min_clearance_m"] is not None]
        lines.append(
            f"| {world} | {planner} | {sum(r['success'] for r in cell)}/{len(cell)} | "
            f"{sum(r['collisions'] for r in cell)} | {np.mean([r['replans'] for r in cell]):.1f} | "
            f"{_fmt(np.percentile(lat, 95) if lat else None, '.0f', 1000)} | {_fmt(max(jit) if jit else None)} | "
            f"{_fmt(np.mean(ratio) if ratio else None, '.2f')} ({_fmt(max(ratio) if ratio else None, '.2f')}) | "
            f"{_fmt(np.mean(nowait) if nowait else None, '.2f')} | {_fmt(min(clear) if clear else None, '.3f')} |")
    failures = [r for r in rows if not r["success"]]
    if failures:
        lines += ["", "Failed runs:"]
        lines += [f"- {r['world']} {r['planner']} seed {r['seed']}: collisions {r['collisions']}, "
                  f"reached goal {r['reached_goal']}, {r['error'] or 'no error text'}" for r in failures]
    return "\n".join(lines)


def run_flights(args) -> int:
    from mapping import resolve_world, scenarios
    from planners import available

    if args.runs < 1 or not args.speed > 0:
        raise UserError("--runs must be at least 1 and --speed positive")
    worlds = [w for w in _select(args.scenarios, scenarios.names(), "built-in world") if resolve_world(w).dims == 3]
    if not worlds:
        raise UserError("no 3D world selected: flights need 3D worlds")
    planners = _select(args.planners, available(), "planner")
    out = Path(args.out)
    (out / "reports").mkdir(parents=True, exist_ok=True)
    jobs = [(w, p, s) for w in worlds for p in planners for s in range(args.runs)]
    rows = []
    t0 = time.monotonic()
    for i, (world, planner, seed) in enumerate(jobs):
        _progress(i, len(jobs), f"{world} {planner} seed {seed}")
        report = out / "reports" / f"{world}-{planner}-{seed}.json"
        report.unlink(missing_ok=True)
        rows.append(_row(world, planner, seed, fly_once(world, planner, seed, args.speed, report, args.timeout)))
    _progress(len(jobs), len(jobs), "done")
    with open(out / "runs.csv", "w", newline="") as fh:
        fields = [k for k in rows[0] if k != "latencies"]
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    summary = summarise(rows, args.speed)
    (out / "summary.md").write_text(summary + "\n")
    print(summary)
    print(f"\n{len(jobs)} flights in {time.monotonic() - t0:.0f} s; written: {out / 'runs.csv'}, {out / 'summary.md'}")
    return 0 if all(r["success"] for r in rows) else 1

