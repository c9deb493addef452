"""`trilha bench planners` (and `bench mapping`, `bench sitl`, `bench flights` in their modules).

Planners: median planning time and path length per world and planner.

Every run is seeded (seed = run index) on the world as a known map. Timings are wall
clock for the whole `plan()` call (search plus post-processing), after one warm-up run
per planner so numba's cached machine code is loaded before anything is timed.
"""

from __future__ import annotations

import csv
import fnmatch
import statistics
import sys
import time
from pathlib import Path

from companion.cli import UserError


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (see `trilha bench planners -h`)")
    bsub = p.add_subparsers(dest="bench_command", metavar="SUITE", required=True)
    pl = bsub.add_parser("planners", help="planning time and path length per world x planner")
    pl.add_argument("--scenarios", default="indoor-unstructured-3d,large-unstructured-2d-2",
                    help="comma-separated built-in world names or globs (default: the two in the foundation issue)")
    pl.add_argument("--planners", default="all", help="comma-separated planner names, or all")
    pl.add_argument("--runs", type=int, default=5)
    pl.add_argument("--time-limit", type=float, default=10.0, metavar="S")
    pl.add_argument("--risk-zone", type=float, default=0.0, metavar="M")
    pl.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="planner parameter for every planner that takes it, e.g. init=random (the "
                         "dissertation's swarms); repeatable")
    pl.add_argument("--out", default="out/bench", metavar="DIR", help="where runs.csv and summary.md go")
    pl.set_defaults(handler=run_planners)
    from companion import bench_flights, bench_mapping, bench_sitl

    bench_mapping.register_into(bsub)
    bench_sitl.register_into(bsub)
    bench_flights.register_into(bsub)


def _select(spec: str, names: list[str], what: str) -> list[str]:
    chosen: list[str] = []
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        matches = [n for n in names if fnmatch.fnmatch(n, part)]
        if not matches:
            raise UserError(f"no {what} matches {part!r}; known: {', '.join(names)}")
        chosen += [m for m in matches if m not in chosen]
    return chosen


def _parse_params(items: list[str]) -> dict:
    """`KEY=VALUE` strings as a dict; numbers become numbers, the rest stay strings."""
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UserError(f"--param expects KEY=VALUE, got {item!r}")
        for convert in (int, float):
            try:
                out[key] = convert(value)
                break
            except ValueError:
                continue
        else:
            out[key] = {"true": True, "false": False}.get(value.lower(), value)
    return out


def _takes(name: str, key: str) -> bool:
    from planners.registry import parameters

    return key in parameters(name)


def _astar_length(world_name: str, args) -> float | None:
    """A*'s length on the world (the reference for the "vs A*" column)."""
    from mapping import resolve_world
    from planners import PlanningError, create

    from companion.planning import problem_from_world

    try:
        problem = problem_from_world(resolve_world(world_name), seed=0, time_limit_s=args.time_limit,
                                     risk_zone_m=args.risk_zone)
        return create("astar").plan(problem).length_m
    except PlanningError:
        return None


def _progress(done: int, total: int, label: str) -> None:
    if not sys.stderr.isatty():
        return
    width = 30
    filled = int(width * done / max(total, 1))
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} {label:40.40s}")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def run_planners(args) -> int:
    from mapping import resolve_world, scenarios
    from planners import PlanningError, available, create

    from companion.planning import problem_from_world

    if args.runs < 1:
        raise UserError("--runs must be at least 1")
    worlds = _select(args.scenarios, scenarios.names(), "built-in world")
    names = available() if args.planners == "all" else _select(args.planners, available(), "planner")
    params = _parse_params(args.param)

    def make(name):
        from planners import create

        accepted = {k: v for k, v in params.items() if _takes(name, k)}
        return create(name, **accepted)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    total = len(worlds) * len(names) * args.runs
    done = 0
    for world_name in worlds:
        world = resolve_world(world_name)
        for name in names:
            warm = problem_from_world(world, seed=10_000, time_limit_s=args.time_limit, risk_zone_m=args.risk_zone)
            try:
                make(name).plan(warm)
            except PlanningError:
                pass
            for run in range(args.runs):
                problem = problem_from_world(world, seed=run, time_limit_s=args.time_limit, risk_zone_m=args.risk_zone)
                t0 = time.perf_counter()
                try:
                    result = make(name).plan(problem)
                    status, length, raw = "ok", result.length_m, result.raw_length_m
                    raw_collided = bool(result.info.get("raw_optimum_collided", False))
                except PlanningError as exc:
                    status, length, raw = exc.status.value, float("nan"), float("nan")
                    raw_collided = exc.raw_collided
                elapsed = time.perf_counter() - t0
                rows.append(dict(world=world_name, planner=name, run=run, status=status,
                                 plan_time_s=elapsed, length_m=length, raw_length_m=raw,
                                 raw_collided=raw_collided))
                done += 1
                _progress(done, total, f"{world_name} {name}")

    with open(out / "runs.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        f"runs per cell: {args.runs}, time limit {args.time_limit} s, risk zone {args.risk_zone} m"
        + (f", parameters {params}" if params else ""),
        "",
        "found = runs that returned a path (completeness); raw collided = runs whose planner's own answer "
        "crossed an obstacle (rejected, or replaced by a verified candidate); vs A* = median length over A*'s",
        "",
        "| world | planner | found | raw collided | median time ms | min ms | max ms | median length m | vs A* | "
        "median raw length m |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for world_name in worlds:
        astar_len = _astar_length(world_name, args)
        for name in names:
            cell = [r for r in rows if r["world"] == world_name and r["planner"] == name]
            ok = [r for r in cell if r["status"] == "ok"]
            times = [r["plan_time_s"] * 1000 for r in cell]
            med = statistics.median(r["length_m"] for r in ok) if ok else None
            med_len = f"{med:.2f}" if ok else "-"
            ratio = f"{med / astar_len:.3f}" if ok and astar_len else "-"
            med_raw = f"{statistics.median(r['raw_length_m'] for r in ok):.2f}" if ok else "-"
            lines.append(f"| {world_name} | {name} | {len(ok)}/{len(cell)} | {sum(r['raw_collided'] for r in cell)} | "
                         f"{statistics.median(times):.1f} | {min(times):.1f} | {max(times):.1f} | {med_len} | "
                         f"{ratio} | {med_raw} |")
    summary = "\n".join(lines)
    (out / "summary.md").write_text(summary + "\n")
    print(summary)
    print(f"\nwritten: {out / 'runs.csv'}, {out / 'summary.md'}")
    return 0
