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
from companion.evaluation.report import _ratio

DEFAULT_WORLDS = "indoor-simple-3d,indoor-unstructured-3d,indoor-dynamic-3d"


def _add_common(s, speed: float) -> None:
    s.add_argument("--speed", type=float, default=speed, metavar="K", help="SITL speed factor")
    s.add_argument("--timeout", type=float, default=600.0, metavar="S", help="wall seconds per run")


def register_into(bsub) -> None:
    r = bsub.add_parser("risk", help="Stage 3: risk zones 0, 1, 2 m on indoor-unstructured-3d with wind and sensor "
                                     "noise: planned vs flown length and per-axis deviation")
    r.add_argument("--world", default="indoor-unstructured-3d")
    r.add_argument("--zones", default="0,1,2", metavar="M,M,...")
    r.add_argument("--runs", type=int, default=1)
    r.add_argument("--wind", default="0.5,0.3,0", metavar="E,N,U")
    r.add_argument("--gusts", type=float, default=0.3, metavar="M_S")
    r.add_argument("--position-noise", type=float, default=0.02, metavar="M")
    r.add_argument("--out", default="out/bench-risk", metavar="DIR")
    _add_common(r, 2.0)
    r.set_defaults(handler=run_risk)
    d = bsub.add_parser("dynamic", help="the four dynamic crossings (2D worlds extruded to 3D) and indoor-dynamic-3d: "
                                        "success, minimum distance to the moving obstacle, detour length")
    d.add_argument("--scenarios", default="dynamic-*-2d,indoor-dynamic-3d")
    d.add_argument("--runs", type=int, default=1)
    d.add_argument("--out", default="out/bench-dynamic", metavar="DIR")
    _add_common(d, 3.0)
    d.set_defaults(handler=run_dynamic)
    s = bsub.add_parser("flights", help="full missions through the SITL and the companion, per world x planner")
    s.add_argument("--scenarios", default=DEFAULT_WORLDS, help="comma-separated 3D built-in worlds or globs")
    s.add_argument("--planners", default="astar,rrtconnect", help="used for the first plan and for replanning")
    s.add_argument("--runs", type=int, default=5, help="seeds per world x planner")
    add_autopilot_options(s, speed=1.0)
    s.add_argument("--estimate-error", choices=("none", "px4"), default="none",
                   help="Trilha's SITL: 'px4' flies on an estimate that wanders from the truth as PX4 SIH's does "
                        "(the referee judges the truth)")
    s.add_argument("--config", default=None, metavar="FILE", help="companion settings for every flight, TOML or JSON")
    s.add_argument("--timeout", type=float, default=600.0, metavar="S", help="wall seconds per run")
    s.add_argument("--out", default="out/bench-flights", metavar="DIR", help="runs.csv, summary.md, reports")
    s.set_defaults(handler=run_flights)


def add_autopilot_options(s, speed: float) -> None:
    """What a flight benchmark flies: `--speed`, `--autopilot`, `--response`, `--judge`."""
    s.add_argument("--speed", type=float, default=speed, metavar="K",
                   help="SITL speed factor (with --autopilot px4: PX4_SIM_SPEED_FACTOR)")
    s.add_argument("--autopilot", choices=("sitl", "px4"), default="sitl",
                   help="fly Trilha's SITL, or PX4's own SITL (SIH) through the follower, a fresh one per flight "
                        "(the runner from TRILHA_PX4_RUNNER or ../shared/px4/run-px4; PX4 instance 0's ports)")
    s.add_argument("--response", choices=("px4", "ideal"), default="px4",
                   help="Trilha's SITL: the vehicle's control response (calibrated on PX4 SIH, or ideal)")
    s.add_argument("--judge", choices=("truth", "estimate"), default="truth",
                   help="with --autopilot px4: see and referee the vehicle at SIH's ground truth (the default; the "
                        "companion flies on PX4's estimate, as a real vehicle does) or at the estimate")
    s.add_argument("--position-source", choices=("vision", "gps"), default="vision",
                   help="with --autopilot px4 (judged at the truth): what PX4's EKF2 flies on; 'vision' (the default, "
                        "as vehicles fly indoors): drifting visual odometry from the follower, GPS not fused; 'gps': "
                        "SIH's simulated GPS, 0.9 m p95 off the truth")


def require_px4_runner() -> None:
    """A clear refusal, before any flight, where no PX4 SITL runner is found."""
    from companion import px4_sitl

    if px4_sitl.find_runner() is None:
        raise UserError(px4_sitl.how_to_enable())


def fly_once(world: str, planner: str, seed: int, speed: float, report: Path, timeout_s: float,
             extra: tuple = (), autopilot: str = "sitl", judge: str = "truth", position_source: str = "vision") -> dict:
    """One `trilha demo` run; its report, or a failure record when it crashed or hung.
    `autopilot="px4"` boots a fresh PX4 SITL (at speed factor `speed`) for the run and flies
    it through the follower."""
    cmd = [sys.executable, "-m", "companion", "demo", "--world", world, "--planner", planner, "--replanner", planner,
           "--seed", str(seed), "--report", str(report), "--png", "", *extra]
    if autopilot != "px4":
        return _run_demo([*cmd, "--speed", str(speed)], report, timeout_s)
    return fly_on_px4(cmd, speed, report, timeout_s, judge, position_source)


def fly_on_px4(cmd: list[str], speed: float, report: Path, timeout_s: float, judge: str = "truth",
               position_source: str = "vision") -> dict:
    """`cmd` (a `trilha demo` given no autopilot) flown against a fresh PX4 SITL, booted at
    speed factor `speed` for this run, through the follower; judged at SIH's ground truth or
    at the estimate (`judge`). Judged at the truth, PX4 flies on the follower's visual
    odometry or on SIH's GPS (`position_source`)."""
    from companion import px4_sitl

    vision = judge == "truth" and position_source == "vision"
    truth = ("--truth", px4_sitl.TRUTH_URL) if judge == "truth" else ()
    cmd = [*cmd, "--follow", px4_sitl.GCS_URL, "--connect", px4_sitl.OFFBOARD_URL, *truth,
           *(("--vision-odometry",) if vision else ())]
    # On vision PX4 is ready for take-off only once the odometry flows, and the follower that
    # sends it listens before PX4 boots: the demo first, then PX4. On GPS, PX4 first.
    demo = _start_demo(cmd) if vision else None
    try:
        px4 = px4_sitl.start(speed_factor=speed, vision=vision)
    except (FileNotFoundError, RuntimeError, subprocess.TimeoutExpired) as exc:
        if demo is not None:
            demo.kill()
            demo.communicate()
        return {"success": False, "error": f"PX4 did not start: {exc}", "collisions": []}
    try:
        return _demo_result(demo or _start_demo(cmd), report, timeout_s)
    finally:
        px4.stop()


def _start_demo(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONWARNINGS="ignore"))


def _run_demo(cmd: list[str], report: Path, timeout_s: float) -> dict:
    return _demo_result(_start_demo(cmd), report, timeout_s)


def _demo_result(demo: subprocess.Popen, report: Path, timeout_s: float) -> dict:
    """The report of a demo run that was started, or a failure record when it crashed or hung."""
    try:
        _, stderr = demo.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        demo.kill()
        demo.communicate()
        return {"success": False, "error": f"timed out after {timeout_s:.0f} s", "collisions": []}
    if not report.exists():
        tail = stderr.strip().splitlines()[-1:] or [f"exit code {demo.returncode}"]
        return {"success": False, "error": f"crashed: {tail[0]}", "collisions": []}
    return json.loads(report.read_text())


def _row(world: str, planner: str, seed: int, r: dict) -> dict:
    return dict(world=world, planner=planner, seed=seed, success=bool(r.get("success")),
                collisions=len(r.get("collisions") or []), reached_goal=bool(r.get("reached_goal")),
                replans=r.get("replans", 0), replan_latency_p95_s=r.get("replan_latency_p95_s"),
                setpoint_jitter_p99_ms=r.get("setpoint_jitter_p99_ms"), cruise_time_ratio=r.get("cruise_time_ratio"),
                flight_time_ratio=r.get("flight_time_ratio"),
                cruise_time_ratio_without_waits=r.get("cruise_time_ratio_without_waits"),
                cruise_time_ratio_without_waits_or_slowing=r.get("cruise_time_ratio_without_waits_or_slowing"),
                slowed_for_unseen_s=r.get("slowed_for_unseen_s"),
                flight_time_s=r.get("flight_time_s"), flown_length_m=r.get("flown_length_m"),
                min_clearance_m=r.get("min_clearance_m"), waited_s=r.get("waited_s", 0.0),
                median_plan_time_s=r.get("median_plan_time_s"), cpu_percent_mean=r.get("cpu_percent_mean"),
                max_rss_mb=r.get("max_rss_mb"), error=r.get("error") or "",
                plan_time_mean_s=r.get("plan_time_mean_s"), plan_time_std_s=r.get("plan_time_std_s"),
                battery_used_pct=r.get("battery_used_pct"),
                tracking_error_p95_m=(r.get("tracking") or {}).get("error_p95_m"),
                tracking_error_max_m=(r.get("tracking") or {}).get("error_max_m"),
                stalled_s=r.get("stalled_s"), guard_trips=r.get("guard_trips", 0),
                judged_at=r.get("judged_at") or "",
                estimate_error_p95_m=(r.get("estimate_error_m") or {}).get("p95"),
                latencies=r.get("replan_latencies_s") or [])


def _fmt(value, spec: str = ".1f", scale: float = 1.0) -> str:
    return "-" if value is None or (isinstance(value, float) and np.isnan(value)) else format(value * scale, spec)


def summarise(rows: list[dict], speed: float, autopilot: str = "Trilha's SITL") -> str:
    lines = [f"{autopilot}, speed factor {speed:g}; every cell pools its runs (latency: every replan of every run); "
             "min clearance is beyond the robot radius; tracking error is the vehicle's distance from its setpoint", "",
             "| world | planner | success | collisions | replans (mean) | replan latency p95 ms | "
             "setpoint jitter p99 ms (worst run) | flight time / (length/speed + take-off + landing) mean (max) | "
             "cruise time / (length/speed) mean (max) | without waits | without waits or unseen slowing | "
             "min clearance m | tracking error p95 m mean (max) | tracking error max m | stalled s mean (max) | "
             "guard trips |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    cells = sorted({(r["world"], r["planner"]) for r in rows}, key=lambda c: (c[0], c[1]))
    for world, planner in cells:
        cell = [r for r in rows if r["world"] == world and r["planner"] == planner]
        lat = [v for r in cell for v in r["latencies"]]
        jit = [r["setpoint_jitter_p99_ms"] for r in cell if r["setpoint_jitter_p99_ms"] is not None]
        ratio = [r["cruise_time_ratio"] for r in cell if r["cruise_time_ratio"] is not None]
        whole = [r["flight_time_ratio"] for r in cell if r.get("flight_time_ratio") is not None]
        nowait = [r["cruise_time_ratio_without_waits"] for r in cell if r["cruise_time_ratio_without_waits"] is not None]
        noslow = [r["cruise_time_ratio_without_waits_or_slowing"] for r in cell
                  if r.get("cruise_time_ratio_without_waits_or_slowing") is not None]
        clear = [r["min_clearance_m"] for r in cell if r["min_clearance_m"] is not None]
        track95 = [r["tracking_error_p95_m"] for r in cell if r.get("tracking_error_p95_m") is not None]
        trackmax = [r["tracking_error_max_m"] for r in cell if r.get("tracking_error_max_m") is not None]
        stalled = [r["stalled_s"] for r in cell if r.get("stalled_s") is not None]
        lines.append(
            f"| {world} | {planner} | {sum(r['success'] for r in cell)}/{len(cell)} | "
            f"{sum(r['collisions'] for r in cell)} | {np.mean([r['replans'] for r in cell]):.1f} | "
            f"{_fmt(np.percentile(lat, 95) if lat else None, '.0f', 1000)} | {_fmt(max(jit) if jit else None)} | "
            f"{_fmt(np.mean(whole) if whole else None, '.2f')} ({_fmt(max(whole) if whole else None, '.2f')}) | "
            f"{_fmt(np.mean(ratio) if ratio else None, '.2f')} ({_fmt(max(ratio) if ratio else None, '.2f')}) | "
            f"{_fmt(np.mean(nowait) if nowait else None, '.2f')} | "
            f"{_fmt(np.mean(noslow) if noslow else None, '.2f')} ({_fmt(max(noslow) if noslow else None, '.2f')}) | "
            f"{_fmt(min(clear) if clear else None, '.3f')} | "
            f"{_fmt(np.mean(track95) if track95 else None, '.2f')} ({_fmt(max(track95) if track95 else None, '.2f')}) | "
            f"{_fmt(max(trackmax) if trackmax else None, '.2f')} | "
            f"{_fmt(np.mean(stalled) if stalled else None, '.1f')} ({_fmt(max(stalled) if stalled else None, '.1f')}) | "
            f"{sum(r.get('guard_trips') or 0 for r in cell)} |")
    lines += _truth_and_estimate(rows, cells)
    lines += _dissertation_flights(rows)
    failures = [r for r in rows if not r["success"]]
    if failures:
        lines += ["", "Failed runs:"]
        lines += [f"- {r['world']} {r['planner']} seed {r['seed']}: collisions {r['collisions']}, "
                  f"reached goal {r['reached_goal']}, {r['error'] or 'no error text'}" for r in failures]
    return "\n".join(lines)


def _truth_and_estimate(rows: list[dict], cells) -> list[str]:
    """PX4 judged at SIH's ground truth: how far the estimate the companion flew on was from it."""
    if not any(r.get("judged_at") for r in rows):
        return []
    out = ["", "Judged at SIH's ground truth: the camera sees from the truth, the companion places what it sees "
               "and flies by PX4's estimate, the referee judges the truth; estimate error is the estimate's "
               "distance from the truth while airborne", "",
           "| world | planner | judged at the truth | estimate error p95 m mean (max) |", "|---|---|---|---|"]
    for world, planner in cells:
        cell = [r for r in rows if r["world"] == world and r["planner"] == planner]
        err = [r["estimate_error_p95_m"] for r in cell if r.get("estimate_error_p95_m") is not None]
        out.append(f"| {world} | {planner} | {sum(r.get('judged_at') == 'truth' for r in cell)}/{len(cell)} | "
                   f"{_fmt(np.mean(err) if err else None, '.2f')} ({_fmt(max(err) if err else None, '.2f')}) |")
    return out


def _dissertation_flights(rows: list[dict]) -> list[str]:
    """Tables 6.8 and 6.11 (one Gazebo flight per planner) beside the mean of our runs."""
    from companion.evaluation.report import DISSERTATION

    diss = json.loads(DISSERTATION.read_text())["tables"]
    out = []
    for table, world in (("6.8", "indoor-simple-3d"), ("6.11", "indoor-unstructured-3d")):
        cells = {r["planner"] for r in rows if r["world"] == world}
        if not cells or table not in diss:
            continue
        out += ["", f"Table {table} ({world}; dissertation: {diss[table]['stage']}; Trilha: mean of its runs "
                    "in the SITL; flight time from the first setpoint to the goal, flown length from the referee, "
                    "take-off and landing included)", "",
                "| planner | flight time s: Trilha | diss. | ratio | planning time mean s: Trilha | diss. | ratio | "
                "flown m: Trilha | diss. | ratio | CPU: Trilha % | diss. MHz | memory: Trilha peak RSS MB | diss. MB | "
                "battery %: Trilha | diss. |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for planner in sorted(cells | set(diss[table]["rows"])):
            mine = [r for r in rows if r["world"] == world and r["planner"] == planner]
            t = diss[table]["rows"].get(planner, {})

            def mean(key):
                vals = [r[key] for r in mine if r.get(key) is not None]
                return float(np.mean(vals)) if vals else None

            out.append(f"| {planner} | {_fmt(mean('flight_time_s'))} | {_fmt(t.get('flight_time_s'))} | "
                       f"{_ratio(mean('flight_time_s'), t.get('flight_time_s'))} | "
                       f"{_fmt(mean('plan_time_mean_s'), '.3f')} | {_fmt(t.get('planning_time_mean_s'), '.2f')} | "
                       f"{_ratio(mean('plan_time_mean_s'), t.get('planning_time_mean_s'))} | "
                       f"{_fmt(mean('flown_length_m'))} | {_fmt(t.get('length_m'))} | "
                       f"{_ratio(mean('flown_length_m'), t.get('length_m'))} | "
                       f"{_fmt(mean('cpu_percent_mean'), '.0f')} | {_fmt(t.get('cpu_mhz'))} | "
                       f"{_fmt(mean('max_rss_mb'), '.0f')} | {_fmt(t.get('memory_mb'))} | "
                       f"{_fmt(mean('battery_used_pct'))} | {_fmt(t.get('battery_pct'), '.0f')} |")
    return out


def run_flights(args) -> int:
    from mapping import resolve_world, scenarios
    from planners import available

    if args.runs < 1 or not args.speed > 0:
        raise UserError("--runs must be at least 1 and --speed positive")
    worlds = [w for w in _select(args.scenarios, scenarios.names(), "built-in world") if resolve_world(w).dims == 3]
    if not worlds:
        raise UserError("no 3D world selected: flights need 3D worlds")
    planners = _select(args.planners, available(), "planner")
    if args.config and not Path(args.config).is_file():
        raise UserError(f"--config {args.config}: no such file")
    if args.autopilot == "px4":
        require_px4_runner()
    out = Path(args.out)
    jobs = [(w, p, s) for w in worlds for p in planners for s in range(args.runs)]
    t0 = time.monotonic()
    flown = _fly_all(out, jobs, lambda j: (f"{j[0]} {j[1]} seed {j[2]}", "-".join(map(str, j))),
                     lambda j, report: fly_once(*j, args.speed, report, args.timeout, autopilot=args.autopilot,
                                                judge=args.judge, position_source=args.position_source,
                                                extra=(() if args.autopilot == "px4" else
                                                       ("--response", args.response,
                                                        "--estimate-error", args.estimate_error))
                                                + (("--config", args.config) if args.config else ())))
    rows = [dict(_row(*job, r), report=report) for job, report, r in flown]
    summary = summarise(rows, args.speed, _px4_flown(args) if args.autopilot == "px4"
                        else f"Trilha's SITL ({args.response} response"
                        + (", PX4's estimate error)" if args.estimate_error == "px4" else ")"))
    figs = write_tracks(out, *_first_tracks(rows, lambda r: f"{r['world']} {r['planner']}", lambda r: r["world"]))
    summary += "\n\n" + "\n".join(f"![{f.stem}]({f.name})" for f in figs)
    _write(out, rows, summary, fields=[k for k in rows[0] if k != "latencies"])
    print(f"{len(jobs)} flights in {time.monotonic() - t0:.0f} s")
    return 0 if all(r["success"] for r in rows) else 1


def _px4_flown(args) -> str:
    if args.judge != "truth":
        return "PX4 SITL (SIH), judged at its estimate"
    return ("PX4 SITL (SIH) on visual odometry (the follower's, drifting; GPS not fused)"
            if args.position_source == "vision" else "PX4 SITL (SIH) on its simulated GPS")


def _fly_all(out: Path, jobs: list, describe, fly) -> list[tuple]:
    """Fly each job in turn under a progress bar: [(job, its report's path or "", the report)].

    `describe(job)` gives the progress label and the report's file stem; `fly(job, path)`
    flies it and returns the report (a dict, also when the flight failed)."""
    (out / "reports").mkdir(parents=True, exist_ok=True)
    flown = []
    for i, job in enumerate(jobs):
        label, stem = describe(job)
        _progress(i, len(jobs), label)
        report = out / "reports" / f"{stem}.json"
        report.unlink(missing_ok=True)
        result = fly(job, report)
        flown.append((job, str(report) if report.exists() else "", result))
    _progress(len(jobs), len(jobs), "done")
    return flown



def _deviation(track: np.ndarray, planned: np.ndarray) -> np.ndarray:
    """Per-axis |flown - nearest planned point| for every flown point (the dissertation's robustness)."""
    from scipy.spatial import cKDTree

    seg = np.diff(planned, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / 0.02), 1).astype(int)
    dense = np.vstack([planned[i] + seg[i] * (np.arange(n[i])[:, None] / n[i]) for i in range(len(seg))]
                      + [planned[-1:]])
    _, idx = cKDTree(dense).query(track)
    return np.abs(track - dense[idx])


def risk_summary(rows: list[dict], zones: list[float], world_name: str, wind: str, gusts: float, noise: float,
                 speed: float) -> list[str]:
    """The risk-zone table beside Tables 6.12-6.13 (also remade from runs.csv)."""
    from companion.evaluation.report import DISSERTATION

    diss = json.loads(DISSERTATION.read_text())["tables"]
    lines = [f"{world_name}, known map (prior), A*, wind {wind} m/s, gusts {gusts} m/s, position noise "
             f"{noise} m, SITL x{speed:g}; dissertation: Tables 6.12-6.13 (planner / Gazebo / "
             "real Bebop 2 flight lengths)", "",
             "| risk zone m | success | collisions | planned m | flown m | flight time s | mean deviation x / y / z m | "
             "max deviation x / y / z m | diss. planner m | ratio | diss. simulator m | ratio (flown) | diss. real m | "
             "diss. real time s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for zone in zones:
        cell = [r for r in rows if r["zone_m"] == zone]
        t13 = diss.get("6.13", {}).get("rows", {}).get(f"{zone:g}m", {})
        t12 = diss.get("6.12", {}).get("rows", {}).get(f"{zone:g}m", {})

        def mean(key):
            vals = [r[key] for r in cell if r.get(key) is not None]
            return float(np.mean(vals)) if vals else None

        lines.append(f"| {zone:g} | {sum(r['success'] for r in cell)}/{len(cell)} | {sum(r['collisions'] for r in cell)} | "
                     f"{_fmt(mean('planned_m'), '.2f')} | {_fmt(mean('flown_m'), '.2f')} | {_fmt(mean('flight_time_s'))} | "
                     + " / ".join(_fmt(mean(f"deviation_{a}_mean_m"), ".3f") for a in "xyz") + " | "
                     + " / ".join(_fmt(mean(f"deviation_{a}_max_m"), ".3f") for a in "xyz") + " | "
                     f"{_fmt(t13.get('length_planner_m'), '.2f')} | {_ratio(mean('planned_m'), t13.get('length_planner_m'))} | "
                     f"{_fmt(t13.get('length_simulator_m'), '.2f')} | {_ratio(mean('flown_m'), t13.get('length_simulator_m'))} | "
                     f"{_fmt(t13.get('length_real_m'), '.2f')} | {_fmt(t12.get('flight_time_s'))} |")
    return lines


def run_risk(args) -> int:
    """Stage 3: known-map A* flights at each risk zone, with wind, gusts and position noise."""
    from mapping import resolve_world

    try:
        zones = [float(z) for z in args.zones.split(",")]
        if not zones or any(z < 0 for z in zones):
            raise ValueError
    except ValueError:
        raise UserError(f"--zones expects metres like 0,1,2, got {args.zones!r}") from None
    world = resolve_world(args.world)
    out = Path(args.out)
    rows = []

    def fly(job, report):
        zone, seed = job
        extra = ("--risk-zone", str(zone), "--prior-map", world.path or args.world, "--wind", args.wind,
                 "--gusts", str(args.gusts), "--position-noise", str(args.position_noise))
        return fly_once(args.world, "astar", seed, args.speed, report, args.timeout, extra)

    jobs = [(z, seed) for z in zones for seed in range(args.runs)]
    for (zone, seed), report, r in _fly_all(out, jobs, lambda j: (f"risk zone {j[0]:g} m seed {j[1]}",
                                                                  f"risk-{j[0]:g}-{j[1]}"), fly):
        row = dict(zone_m=zone, seed=seed, world=world.name, report=report,
                   success=bool(r.get("success")), collisions=len(r.get("collisions") or []),
                   planned_m=r.get("planned_length_m"), flown_m=r.get("flown_length_m"),
                   flight_time_s=r.get("flight_time_s"), replans=r.get("replans"), error=r.get("error") or "")
        track = np.array([p[1:] for p in r.get("track") or []])
        planned = np.array(r.get("first_plan_path") or [])
        if len(track) > 2 and len(planned) > 1:
            dev = _deviation(track, planned)
            row.update({f"deviation_{a}_mean_m": float(dev[:, k].mean()) for k, a in enumerate("xyz")})
            row.update({f"deviation_{a}_max_m": float(dev[:, k].max()) for k, a in enumerate("xyz")})
        rows.append(row)
    lines = risk_summary(rows, zones, world.name, args.wind, args.gusts, args.position_noise, args.speed)
    figs = write_tracks(out, *_first_tracks(rows, lambda r: f"risk zone {r['zone_m']:g} m", lambda r: r["world"]))
    lines += [""] + [f"![{f.stem}]({f.name})" for f in figs]
    _write(out, rows, "\n".join(lines))
    return 0 if all(r["success"] for r in rows) else 1


def extrude(world, height_m: float = 4.0, flight_z_m: float = 1.5) -> dict:
    """A 2D world as a 3D one: discs become pillars, boxes walls, movers pillars moving in the plane."""
    def xy(p):
        return [float(v) for v in p[:2]]

    obstacles = []
    for o in world.obstacles:
        if o.type == "box":
            obstacles.append({"type": "box", "min": [*xy(o.min), 0.0], "max": [*xy(o.max), height_m]})
        elif o.type == "cylinder":
            obstacles.append({"type": "cylinder", "center": xy(o.center), "radius": float(o.radius), "z": [0.0, height_m]})
    movers = [{"id": d.id, "type": "cylinder", "radius": float(d.shape.radius), "position": [*xy(d.position_m), flight_z_m],
               "velocity": [*xy(d.velocity_m_s), 0.0], "start_time": float(d.start_time_s), "motion": d.motion,
               "z": [0.0, height_m]} for d in world.dynamic_obstacles]
    return {"format": "trilha-world/1", "name": world.name + "-extruded", "dims": 3,
            "bounds": {"min": [*xy(world.bounds_min), 0.0], "max": [*xy(world.bounds_max), height_m]},
            "resolution": 0.2, "robot_radius": float(world.robot_radius_m),
            "start": [*xy(world.start), flight_z_m], "goal": [*xy(world.goal), flight_z_m],
            "obstacles": obstacles, "dynamic_obstacles": movers}


def _min_distance_to_movers(world, track: np.ndarray) -> float | None:
    """Smallest gap between the vehicle's centre and a moving obstacle's surface along the track."""
    if not world.dynamic_obstacles or len(track) == 0:
        return None
    best = np.inf
    for t, *p in track:
        for d in world.dynamic_obstacles:
            c = d.position_at(t, world.bounds_min, world.bounds_max)
            gap = (np.linalg.norm(np.asarray(p)[:2] - c[:2]) if len(c) == 2 or d.shape.type == "cylinder"
                   else np.linalg.norm(np.asarray(p) - c)) - d.shape.radius
            best = min(best, gap)
    return float(best)


def run_dynamic(args) -> int:
    """The dissertation's four crossings (Figs. 6.44-6.47) and the indoor pacing sphere, flown in the SITL."""
    from mapping import parse_world, resolve_world, scenarios

    names = _select(args.scenarios, scenarios.names(), "built-in world")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    flyable = {}  # name -> (world as flown, its path, extra demo arguments)
    for name in names:
        world = resolve_world(name)
        path, extra = world.path or name, ()
        if world.dims == 2:
            data = extrude(world)
            path = str(out / f"{data['name']}.json")
            Path(path).write_text(json.dumps(data, indent=1))
            world = parse_world(data, path)
            config = out / "open-field.toml"  # a 50 x 50 m field: 0.25 m voxels keep the map at 640k cells
            config.write_text("resolution_m = 0.25\n")
            extra = ("--config", str(config))
        flyable[name] = (world, path, extra)

    def fly(job, report):
        _, path, extra = flyable[job[0]]
        return fly_once(path, "astar", job[1], args.speed, report, args.timeout, extra)

    rows = []
    jobs = [(n, s) for n in names for s in range(args.runs)]
    for (name, seed), report, r in _fly_all(out, jobs, lambda j: (f"{j[0]} seed {j[1]}", f"{j[0]}-{j[1]}"), fly):
        world, path, _ = flyable[name]
        track = np.array(r.get("track") or [])
        planned = r.get("planned_length_m")
        cruise = r.get("cruise_length_m")
        rows.append(dict(world=name, seed=seed, world_path=path, report=report,
                         success=bool(r.get("success")),
                         collisions=len(r.get("collisions") or []), reached_goal=bool(r.get("reached_goal")),
                         min_distance_to_mover_m=_min_distance_to_movers(world, track),
                         detour_m=(cruise - planned) if cruise is not None and planned is not None else None,
                         waits=r.get("waits_for_moving_obstacles", 0), detours=r.get("detours_around_moving_obstacles", 0),
                         flown_m=r.get("flown_length_m"), error=r.get("error") or ""))
    lines = ["2D crossings are flown as 3D worlds (discs extruded to 4 m pillars, the vehicle at 1.5 m); minimum "
             "distance is from the vehicle's centre to the mover's surface along the flown track (vehicle clock); "
             "detour = cruise length - first planned length", "",
             "| world | success | collisions | min distance to mover m | detour m | waits | side-steps/replans around |",
             "|---|---|---|---|---|---|---|"]
    for name in names:
        cell = [r for r in rows if r["world"] == name]
        dists = [r["min_distance_to_mover_m"] for r in cell if r["min_distance_to_mover_m"] is not None]
        det = [r["detour_m"] for r in cell if r["detour_m"] is not None]
        lines.append(f"| {name} | {sum(r['success'] for r in cell)}/{len(cell)} | {sum(r['collisions'] for r in cell)} | "
                     f"{_fmt(min(dists) if dists else None, '.2f')} | {_fmt(np.mean(det) if det else None, '.2f')} | "
                     f"{sum(r['waits'] for r in cell)} | {sum(r['detours'] for r in cell)} |")
    figs = write_tracks(out, *_first_tracks(rows, lambda r: r["world"], lambda r: r["world"]))
    lines += [""] + [f"![{f.stem}]({f.name})" for f in figs]
    _write(out, rows, "\n".join(lines))
    return 0 if all(r["success"] for r in rows) else 1


def _write(out: Path, rows: list[dict], summary: str, fields: list[str] | None = None) -> None:
    """`runs.csv` (the given columns, or every key sorted) and `summary.md`, and print the summary."""
    with open(out / "runs.csv", "w", newline="") as fh:
        fields = fields or sorted({k for r in rows for k in r})
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    (out / "summary.md").write_text(summary + "\n")
    print(summary)
    print(f"\nwritten: {out / 'runs.csv'}, {out / 'summary.md'}")


def write_tracks(out: Path, cells: dict, worlds: dict) -> list[Path]:
    """`tracks.jsonl` (the first flown track of each cell) and one picture per world with
    every cell's track on the map (top and side views): what the dissertation's flight
    figures show. `cells` maps a label to (world name, track (N, 4): t, x, y, z)."""
    from mapping.plot import plot_world

    with open(out / "tracks.jsonl", "w") as fh:
        for label, (world_name, track) in cells.items():
            fh.write(json.dumps({"label": label, "world": world_name, "track": np.round(track, 3).tolist()}) + "\n")
    written = []
    for world_name, world in worlds.items():
        paths = {label: np.asarray(track)[:, 1:] for label, (w, track) in cells.items() if w == world_name and len(track)}
        if paths:
            target = out / f"{world_name}-tracks.png"
            plot_world(world, paths, target, title=f"{world_name}: flown tracks (first run of each)")
            written.append(target)
    return written


def _first_tracks(rows: list[dict], label_of, world_of) -> tuple[dict, dict]:
    """The first successful run's track per label, read back from the saved demo reports."""
    from mapping import resolve_world

    cells, worlds = {}, {}
    for row in rows:
        label = label_of(row)
        if label in cells or not row.get("success") or not row.get("report"):
            continue
        report = json.loads(Path(row["report"]).read_text())
        cells[label] = (world_of(row), np.array(report.get("track") or []))
        if world_of(row) not in worlds:
            worlds[world_of(row)] = resolve_world(row.get("world_path") or world_of(row))
    return cells, worlds
