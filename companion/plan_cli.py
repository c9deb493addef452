"""`trilha plan`: plan one path on a world file, print it, optionally draw it."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from companion.cli import UserError, parse_numbers

EXIT_OK, EXIT_BAD_INPUT, EXIT_NO_PATH = 0, 2, 3


def register(sub) -> None:
    p = sub.add_parser("plan", help="plan a path on a world", description=__doc__)
    p.add_argument("--world", required=True, help="world file, or a built-in world name (see `trilha world list`)")
    p.add_argument("--planner", default="astar", help="planner name (see `trilha planners`); default astar")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resolution", type=float, default=None, metavar="M", help="grid cell size in metres (default: the world's)")
    p.add_argument("--risk-zone", type=float, default=0.0, metavar="M", help="risk-zone width beyond the robot radius, metres")
    p.add_argument("--no-smooth", action="store_true", help="return the planner's raw path")
    p.add_argument("--time-limit", type=float, default=10.0, metavar="S", help="planning budget in seconds")
    p.add_argument("--start", type=_point, default=None, metavar="X,Y[,Z]", help="override the world's start")
    p.add_argument("--goal", type=_point, default=None, metavar="X,Y[,Z]", help="override the world's goal")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="planner parameter (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--png", default=None, metavar="FILE", help="draw the world with the raw and smoothed paths")
    p.set_defaults(handler=run)


def _point(text: str) -> np.ndarray:
    try:
        return np.array(parse_numbers(text, "a point", (2, 3), "2 or 3 comma-separated finite numbers"))
    except UserError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("a point ")) from None


def _param(text: str) -> tuple[str, object]:
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise UserError(f"--param expects KEY=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.replace("-", "_"), value


def run(args) -> int:
    from mapping import WorldError, resolve_world
    from planners import PlanningError, PlanStatus, available, create
    from planners.trajectory import time_parametrise

    from companion.planning import problem_from_world

    try:
        world = resolve_world(args.world)
    except WorldError as exc:
        raise UserError(str(exc)) from None
    for label, value in (("resolution", args.resolution), ("time-limit", args.time_limit)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise UserError(f"--{label} must be a positive number, got {value}")
    if not (np.isfinite(args.risk_zone) and args.risk_zone >= 0):
        raise UserError(f"--risk-zone must be zero or positive, got {args.risk_zone}")
    for label, point in (("start", args.start), ("goal", args.goal)):
        if point is not None and len(point) != world.dims:
            raise UserError(f"--{label} needs {world.dims} coordinates for the {world.dims}D world {world.name}")
    cells = np.prod((world.bounds_max - world.bounds_min) / (args.resolution or world.resolution_m))
    if cells > 2e8:
        raise UserError(f"--resolution {args.resolution} m gives {cells:.3g} cells; choose a coarser grid")
    params = dict(_param(p) for p in args.param)
    if not args.no_smooth:
        params.setdefault("smooth", True)
    else:
        params["smooth"] = False
    try:
        planner = create(args.planner, **params)
    except ValueError as exc:
        raise UserError(str(exc)) from None

    problem = problem_from_world(world, args.resolution, args.risk_zone, args.seed, args.time_limit,
                                 args.start, args.goal)
    try:
        result = planner.plan(problem)
    except PlanningError as exc:
        if args.json:
            print(json.dumps({"planner": args.planner, "status": exc.status.value, "path": [],
                              "length_m": None, "raw_length_m": None, "plan_time_s": None, "error": str(exc)}))
        print(f"trilha plan: {exc}", file=sys.stderr)
        if exc.status in (PlanStatus.INVALID_START, PlanStatus.INVALID_GOAL):
            return EXIT_BAD_INPUT
        return EXIT_NO_PATH

    trajectory = time_parametrise(result.path)
    if args.json:
        out = result.to_json()
        out["world"] = world.name
        out["duration_s"] = round(trajectory.duration_s, 3)
        print(json.dumps(out))
    else:
        print(f"{world.name}: {result.planner} found a path of {result.length_m:.2f} m "
              f"(raw {result.raw_length_m:.2f} m, {len(result.raw_path)} points) in {result.plan_time_s * 1000:.1f} ms; "
              f"{trajectory.duration_s:.1f} s at up to 1 m/s")
    if args.png:
        from mapping.plot import plot_world

        try:
            plot_world(world, {"raw": result.raw_path, "smoothed": result.path} if result.smoothed
                       else {"raw": result.raw_path}, args.png,
                       title=f"{world.name} - {result.planner}: {result.length_m:.2f} m, {result.plan_time_s * 1000:.0f} ms")
        except OSError as exc:
            raise UserError(f"cannot write {args.png}: {exc.strerror}") from None
        if not args.json:
            print(f"picture: {args.png}")
    return EXIT_OK
