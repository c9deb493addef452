"""`trilha bench stress`: every generated world family, seed after seed, flown through the
SITL and the companion, one process per flight.

Worlds nobody wrote down (`mapping.generate`): forests, switchbacks, mazes, windows,
rooms with doors, overhangs, ledges over a climb, clutter with movers, and sealed goals. Per family it
reports what issue 18 asks: success, collisions (the SITL's referee, which counts the
bounds too), minimum clearance, reachable goals given up, sealed goals ended as
unreachable, the busiest minute's replans and the flight-time ratio; and a picture of
every failed flight.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from companion.bench_cli import _progress, _select
from companion.bench_flights import _fmt, _px4_flown, _run_demo, _write, add_autopilot_options, fly_on_px4, \
    require_px4_runner
from companion.cli import UserError

MAX_REPLANS_PER_MINUTE = 20  # issue 18's bound, checked per flight


def register_into(bsub) -> None:
    from mapping.generate import FAMILIES

    s = bsub.add_parser("stress", help="generated worlds of every family (trilha world generate) flown seed after "
                                       "seed: collisions, reachable goals given up, sealed goals, replan storms")
    s.add_argument("--families", default="all", help=f"comma-separated, or all ({', '.join(FAMILIES)})")
    s.add_argument("--seeds", type=int, default=10, metavar="N", help="N seeds per family, from --first-seed")
    s.add_argument("--first-seed", type=int, default=0, metavar="K",
                   help="the first seed (more seeds of a family without flying the first ones again)")
    add_autopilot_options(s, speed=2.0)
    s.add_argument("--flight-speed", type=float, default=1.0, metavar="M_S", help="cruise speed")
    s.add_argument("--planner", default="astar", help="for the first plan and for replanning")
    s.add_argument("--config", default=None, metavar="FILE",
                   help="companion settings for every flight, TOML or JSON (as `trilha demo --config`)")
    s.add_argument("--timeout", type=float, default=600.0, metavar="S", help="wall seconds per flight")
    s.add_argument("--out", default="out/bench-stress", metavar="DIR",
                   help="runs.csv, summary.md, worlds/, reports/, a picture per failure")
    s.set_defaults(handler=run_stress)


def _row(family: str, seed: int, reachable: bool, r: dict, report: str) -> dict:
    collisions = len(r.get("collisions") or [])
    unreachable = bool(r.get("unreachable"))
    ended_safely = bool(r.get("landed")) and not collisions and not r.get("error")
    row = dict(
        family=family, seed=seed, reachable=reachable,
        success=bool(r.get("success")) if reachable else (unreachable and ended_safely),
        collisions=collisions, min_clearance_m=r.get("min_clearance_m"), reached_goal=bool(r.get("reached_goal")),
        unreachable=unreachable, unreachable_reason=r.get("unreachable_reason") or "",
        given_up_reachable=reachable and unreachable, sealed_reported=(not reachable) and unreachable,
        landed=bool(r.get("landed")), replans=r.get("replans", 0),
        replans_per_minute_max=r.get("replans_per_minute_max", 0), guard_trips=r.get("guard_trips", 0),
        flight_time_s=r.get("flight_time_s"), flight_time_ratio=r.get("flight_time_ratio"),
        cruise_time_ratio=r.get("cruise_time_ratio"),
        tracking_error_p95_m=(r.get("tracking") or {}).get("error_p95_m"),
        outcome=r.get("outcome") or r.get("error") or "", error=r.get("error") or "", report=report)
    return row


def summarise(rows: list[dict], args) -> str:
    extra = (f" --first-seed {args.first_seed}" if args.first_seed else "") + \
        (f" --config {Path(args.config).name}" if args.config else "")
    if args.autopilot == "px4":
        how = f"--autopilot px4 --judge {args.judge} --position-source {args.position_source}"
        flown = f"{_px4_flown(args)} at speed factor {args.speed:g}"
    else:
        how = f"--response {args.response}"
        flown = f"Trilha's SITL ({args.response} response) at x{args.speed:g}"
    lines = [f"`trilha bench stress --seeds {args.seeds}{extra} --speed {args.speed:g} --flight-speed {args.flight_speed:g} "
             f"--planner {args.planner} {how}`: generated worlds (`trilha world generate FAMILY --seed N`, default "
             f"sizes), one flight per seed, {flown}; min clearance is beyond the robot radius, from obstacles and the "
             "bounds; a sealed flight succeeds when it ends as unreachable, lands and collides with nothing", "",
             "| family | flights | success | collisions | min clearance m | reachable reached | reachable given up "
             "| sealed ended unreachable | replans / busiest minute mean (max) | over 20 / min | "
             "flight-time ratio mean (max) | guard trips |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for family in dict.fromkeys(r["family"] for r in rows):
        cell = [r for r in rows if r["family"] == family]
        reach = [r for r in cell if r["reachable"]]
        sealed = [r for r in cell if not r["reachable"]]
        clear = [r["min_clearance_m"] for r in cell if r["min_clearance_m"] is not None]
        storms = [r["replans_per_minute_max"] for r in cell]
        ratio = [r["flight_time_ratio"] for r in reach if r["flight_time_ratio"] is not None and r["reached_goal"]]
        reached = f"{sum(r['reached_goal'] for r in reach)}/{len(reach)}" if reach else "-"
        given_up = str(sum(r["given_up_reachable"] for r in reach)) if reach else "-"
        reported = f"{sum(r['sealed_reported'] for r in sealed)}/{len(sealed)}" if sealed else "-"
        lines.append(
            f"| {family} | {len(cell)} | {sum(r['success'] for r in cell)}/{len(cell)} | "
            f"{sum(r['collisions'] for r in cell)} | {_fmt(min(clear) if clear else None, '.3f')} | "
            f"{reached} | {given_up} | {reported} | "
            f"{np.mean(storms):.1f} ({max(storms)}) | {sum(s > MAX_REPLANS_PER_MINUTE for s in storms)} | "
            f"{_fmt(np.mean(ratio) if ratio else None, '.2f')} ({_fmt(max(ratio) if ratio else None, '.2f')}) | "
            f"{sum(r['guard_trips'] or 0 for r in cell)} |")
    reach = [r for r in rows if r["reachable"]]
    lines += ["", f"All: {sum(r['success'] for r in rows)}/{len(rows)} flights succeeded, "
              f"{sum(r['collisions'] for r in rows)} collisions, "
              f"{sum(r['reached_goal'] for r in reach)}/{len(reach)} reachable goals reached, "
              f"{sum(r['given_up_reachable'] for r in reach)} given up."]
    failures = [r for r in rows if not r["success"]]
    if failures:
        lines += ["", "Failed flights (pictures beside this file):"]
        lines += [f"- {r['family']} seed {r['seed']}: {r['outcome'] or 'no outcome recorded'}" for r in failures]
    return "\n".join(lines)


def demo_command(args, world_path: Path, seed: int, report: Path, picture: Path) -> list[str]:
    """The `trilha demo` process that flies one generated world (one process per flight);
    for PX4 without the SITL's own options (`fly_on_px4` adds the links)."""
    sitl = [] if args.autopilot == "px4" else ["--speed", str(args.speed), "--response", args.response]
    return [sys.executable, "-m", "companion", "demo", "--world", str(world_path), "--planner", args.planner,
            "--replanner", args.planner, "--seed", str(seed), *sitl, "--flight-speed", str(args.flight_speed),
            "--report", str(report), "--png", str(picture)] + \
        (["--config", str(Path(args.config).resolve())] if args.config else [])


def run_stress(args) -> int:
    from mapping.generate import FAMILIES, GenerateError, generate
    from planners import available

    if args.seeds < 1 or args.first_seed < 0 or not args.speed > 0 or not args.flight_speed > 0:
        raise UserError("--seeds must be at least 1, --first-seed at least 0, --speed and --flight-speed positive")
    if args.config is not None:
        from companion.service import load_settings

        load_settings(args.config, None, None)  # refused once, as `trilha demo` would, not in every flight
    families = list(FAMILIES) if args.families == "all" else _select(args.families, list(FAMILIES), "family")
    if args.autopilot == "px4":
        require_px4_runner()
    if args.planner not in available():
        raise UserError(f"unknown planner {args.planner!r}; available: {', '.join(available())}")
    out = Path(args.out)
    for sub in ("worlds", "reports"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    jobs = [(f, s) for f in families for s in range(args.first_seed, args.first_seed + args.seeds)]
    rows, t0 = [], time.monotonic()
    for i, (family, seed) in enumerate(jobs):
        _progress(i, len(jobs), f"{family} seed {seed}")
        stem = f"{family}-{seed}"
        world_path, report, picture = out / "worlds" / f"{stem}.json", out / "reports" / f"{stem}.json", \
            out / f"{stem}-failed.png"
        try:
            world_path.write_text(json.dumps(generate(family, seed), indent=1) + "\n")
        except GenerateError as exc:
            rows.append(_row(family, seed, FAMILIES[family].reachable, {"error": f"not generated: {exc}"}, ""))
            continue
        report.unlink(missing_ok=True)
        command = demo_command(args, world_path, seed, report, picture)
        result = fly_on_px4(command, args.speed, report, args.timeout, args.judge, args.position_source) if args.autopilot == "px4" \
            else _run_demo(command, report, args.timeout)
        row = _row(family, seed, FAMILIES[family].reachable, result, str(report) if report.exists() else "")
        rows.append(row)
        if row["success"]:
            picture.unlink(missing_ok=True)
    _progress(len(jobs), len(jobs), "done")
    _write(out, rows, summarise(rows, args), fields=list(rows[0]))
    print(f"{len(jobs)} flights in {time.monotonic() - t0:.0f} s")
    return 0 if all(r["success"] for r in rows) else 1
