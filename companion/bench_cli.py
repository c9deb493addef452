"""`trilha bench planners` and `trilha bench report` (and `bench mapping`, `bench sitl`,
`bench flights` in their modules).

Planners: every world x planner, N seeded runs (seed = run index), each cell in its own
worker process (`companion.evaluation`). Times are the whole `plan()` call (search plus
post-processing) after one warm-up plan per cell, so numba's cached machine code is
loaded before anything is timed; with `--unknown`, the sum of a run's plans.
"""

from __future__ import annotations

import fnmatch
import sys
import time
from pathlib import Path

from companion.cli import UserError


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (see `trilha bench planners -h`)")
    bsub = p.add_subparsers(dest="bench_command", metavar="SUITE", required=True)
    pl = bsub.add_parser("planners", help="every planner x scenario, N seeded runs: time, length, CPU, memory, "
                                          "collision prevention, completeness, beside the dissertation's tables")
    pl.add_argument("--scenarios", default="static",
                    help="comma-separated built-in world names or globs; 'static' = every world without moving "
                         "obstacles (default)")
    pl.add_argument("--planners", default="all", help="comma-separated planner names, or all")
    pl.add_argument("--runs", type=int, default=5)
    mode = pl.add_mutually_exclusive_group()
    mode.add_argument("--known", dest="mode", action="store_const", const="known",
                      help="plan once on the whole map (default; the dissertation's Stage 2)")
    mode.add_argument("--unknown", dest="mode", action="store_const", const="unknown",
                      help="reveal the map by line of sight while advancing 1 m a step, replanning (Stage 1)")
    pl.set_defaults(mode="known")
    pl.add_argument("--workers", type=int, default=2, metavar="K", help="cells run in K processes at once")
    pl.add_argument("--executor", choices=("local", "ray"), default="local")
    pl.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    pl.add_argument("--time-limit", type=float, default=10.0, metavar="S")
    pl.add_argument("--risk-zone", type=float, default=0.0, metavar="M")
    pl.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="planner parameter for every planner that takes it, e.g. init=random (the "
                         "dissertation's swarms); repeatable")
    pl.add_argument("--no-figures", action="store_true", help="tables only")
    pl.add_argument("--out", default="out/bench", metavar="DIR", help="runs.csv, paths.jsonl, summary.md, figures")
    pl.set_defaults(handler=run_planners)
    rp = bsub.add_parser("report", help="remake summary.md and the figures of a sweep from its runs.csv")
    rp.add_argument("dir", metavar="DIR")
    rp.add_argument("--no-figures", action="store_true")
    rp.set_defaults(handler=run_report)
    from companion import bench_compare, bench_cycle, bench_flights, bench_inflation, bench_mapping, bench_sitl, bench_stress

    bench_mapping.register_into(bsub)
    bench_cycle.register_into(bsub)
    bench_inflation.register_into(bsub)
    bench_sitl.register_into(bsub)
    bench_flights.register_into(bsub)
    bench_stress.register_into(bsub)
    bench_compare.register_into(bsub)
    from companion import response

    response.register_into(bsub)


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
    from companion.evaluation.report import make_report, write_runs
    from companion.evaluation.sweep import sweep
    from mapping import resolve_world, scenarios
    from planners import available

    if args.runs < 1 or args.workers < 1:
        raise UserError("--runs and --workers must be at least 1")
    if not (args.time_limit > 0 and args.risk_zone >= 0):
        raise UserError("--time-limit must be positive and --risk-zone not negative")
    names = scenarios.names()
    if args.scenarios == "static":
        worlds = [n for n in names if not resolve_world(n).dynamic_obstacles]
    else:
        worlds = _select(args.scenarios, names, "built-in world")
    planners = available() if args.planners == "all" else _select(args.planners, available(), "planner")
    params = _parse_params(args.param)
    specs = [dict(world=w, planner=p, runs=args.runs, mode=args.mode, time_limit_s=args.time_limit,
                  risk_zone_m=args.risk_zone, params={k: v for k, v in params.items() if _takes(p, k)})
             for w in worlds for p in planners]
    t0 = time.monotonic()
    try:
        rows = sweep(specs, workers=args.workers, progress=_progress, executor=args.executor, address=args.address)
    except RuntimeError as exc:
        raise UserError(str(exc)) from None
    out = Path(args.out)
    write_runs(rows, out)
    header = (f"# trilha bench planners\n\n{len(worlds)} worlds x {len(planners)} planners x {args.runs} runs, "
              f"{args.mode} map, time limit {args.time_limit:g} s, risk zone {args.risk_zone:g} m"
              + (f", parameters {params}" if params else "") + f", {args.workers} worker processes, "
              f"{time.monotonic() - t0:.0f} s, commit {_commit()}")
    summary = make_report(out, header, with_figures=not args.no_figures)
    print(summary.read_text().split("\n## Figures")[0])
    print(f"written: {out / 'runs.csv'}, {out / 'paths.jsonl'}, {summary}")
    return 0


def run_report(args) -> int:
    from companion.evaluation.report import make_report

    out = Path(args.dir)
    if not (out / "runs.csv").is_file():
        raise UserError(f"{out}: no runs.csv (run `trilha bench planners --out {out}` first)")
    text = (out / "summary.md").read_text() if (out / "summary.md").exists() else ""
    header = text.split("\n## Every cell")[0].strip() if text.startswith("# ") else "# trilha bench"
    print(make_report(out, header, with_figures=not args.no_figures))
    return 0


def _commit() -> str:
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=5, cwd=Path(__file__).resolve().parent).stdout.strip()
        return (out.stdout.strip() or "unknown") + ("+changes" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
