"""`trilha bench cycle`: what one planning cycle of a flight costs, phase by phase.

A flight's replan is a snapshot of the map, the route check (`Flight._margins_with_a_route`:
which rungs of the margin ladder leave a route) and the search (`Flight._plan_sync`). On
PX4 the cycle took 3-5 s where the search alone took 0.1 s, and the vehicle stood still
meanwhile. This bench replays that cycle without a vehicle: depth frames are rendered
from the world along its known route (the camera looking where it flies) and integrated
into a real `Flight`'s map as a flight would, with the estimate's wander seen (as on PX4,
so plans grow what was seen long ago), and every `--plan-every` frames the cycle is run
from the camera's position with PX4's ladder of margins. Each phase is timed, and the
clearance caches say how often they recomputed all of the grid.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from companion.cli import UserError

FRAME_PERIOD_S = 1.0 / 15  # the SITL camera's rate, size and field (`sitl.camera.Camera`)
CAMERA_SIZE = (320, 240)
CAMERA_FOV_DEG = (87.0, 58.0)
PX4_MARGINS_M = (0.5, 0.25)  # the measured and the least margin for a tracking error p95 ~0.5 m (PX4 SIH)


def wander_m(count: int, period_s: float, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) ENU offsets of a position estimate from the truth, one per frame: a
    first-order Gauss-Markov wander through a low-pass, with PX4 SIH's spread and time
    constants (`sitl.estimate_error.PX4_SIH_ESTIMATE`, written out here: the companion does
    not import the SITL)."""
    std, tau, smooth = np.array([0.20, 0.20, 0.45]), np.array([4.0, 4.0, 5.5]), np.array([1.0, 1.0, 2.0])
    decay = np.exp(-period_s / tau)
    process, out = rng.standard_normal(3) * std, np.empty((count, 3))
    smoothed = process.copy()
    for i in range(count):
        process = process * decay + rng.standard_normal(3) * std * np.sqrt(1 - decay ** 2)
        smoothed += (process - smoothed) * (period_s / smooth)
        out[i] = smoothed
    return out


class _ParkedLink:
    """The vehicle's side of a `Flight` that never flies: where it is, and nothing else."""

    def __init__(self, position_m):
        self.position_m = np.asarray(position_m, dtype=float)


def register_into(bsub) -> None:
    p = bsub.add_parser("cycle", help="the phases of a flight's planning cycle (snapshot, route check, search) "
                                      "along a world's route, with PX4's margin ladder")
    p.add_argument("--world", default="forest-3d", help="3D world file or built-in name")
    p.add_argument("--planner", default="rrtconnect")
    p.add_argument("--spacing", type=float, default=0.1, metavar="M", help="metres flown between frames")
    p.add_argument("--plan-every", type=int, default=15, metavar="N", help="frames between planning cycles")
    p.add_argument("--cycles", type=int, default=20, metavar="N", help="stop after this many cycles")
    p.add_argument("--estimate-error", choices=("px4", "none"), default="px4",
                   help="frames stamped with a PX4-like wandering estimate (default) or the truth")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler=run)


def run(args) -> int:
    from companion.bench_mapping import camera_path
    from mapping.resolve import resolve_world

    try:
        world = resolve_world(args.world)
    except (OSError, ValueError) as exc:
        raise UserError(str(exc)) from None
    if args.spacing <= 0 or args.plan_every < 1 or args.cycles < 1:
        raise UserError("--spacing must be > 0 m, --plan-every and --cycles at least 1")
    poses = camera_path(world, args.spacing)
    rows = cycle_times(world, poses, args.planner, args.plan_every, args.cycles, args.estimate_error == "px4",
                      args.seed, progress=sys.stderr)
    print(format_table(rows, world.name, args.planner))
    return 0


def cycle_times(world, poses, planner: str, plan_every: int, cycles: int, estimate_wander: bool = True,
                seed: int = 0, progress=None) -> list[dict]:
    """Per planning cycle along `poses` (camera poses, world frame): the seconds each phase
    took and whether each clearance cache recomputed the whole grid. With `estimate_wander`,
    frames are stamped with a PX4-like estimate (`wander_m`) and the map moves as in flight."""
    from companion.flight import Flight, FlightConfig, margin_ladder
    from mapping.depth import render_depth
    from mapping.sensor_wire import DepthFrame
    from mapping.voxel_map import warm_up
    from planners.base import PlanningError
    from mapping import Intrinsics

    width, height = CAMERA_SIZE
    K = Intrinsics((width / 2) / np.tan(np.radians(CAMERA_FOV_DEG[0]) / 2),
                   (height / 2) / np.tan(np.radians(CAMERA_FOV_DEG[1]) / 2), (width - 1) / 2, (height - 1) / 2)
    config = FlightConfig(tuple(world.bounds_min), tuple(world.bounds_max), planner=planner, replanner=planner,
                          robot_radius_m=world.robot_radius_m)
    parked = _ParkedLink(world.start)
    flight = Flight(parked, "tcp:127.0.0.1:1", world.goal, config)
    flight.drift.wander_seen_s = 0.0  # as on PX4: the estimate is seen to wander from the first seconds
    wander = wander_m(len(poses), FRAME_PERIOD_S, np.random.default_rng(seed)) if estimate_wander else \
        np.zeros((len(poses), 3))
    warm_up()
    rows: list[dict] = []
    caches = (flight._clearance_cache, flight._bare_clearance_cache)
    for i, T in enumerate(poses):
        parked.position_m = T[:3, 3] + wander[i]  # the autopilot's estimate
        # Seen from the truth, stamped with the estimate, placed as the flight places it.
        stamped = T.copy()
        stamped[:3, 3] += wander[i]
        frame = DepthFrame(i * FRAME_PERIOD_S, render_depth(world, K, T, width, height, 8.0).astype(np.float32),
                           (K.fx, K.fy, K.cx, K.cy), stamped, 0.3, 8.0)
        flight._integrate_and_check(frame, check=False)
        if (i + 1) % plan_every:
            continue
        start = flight.link.position_m.copy()
        fulls = [c.stats.full for c in caches]
        t0 = time.perf_counter()
        view = flight.map.snapshot()
        t1 = time.perf_counter()
        tries = flight._margins_with_a_route(start, margin_ladder(*PX4_MARGINS_M, True), view=view)
        t2 = time.perf_counter()
        status = "ok"
        for margin_m, shadowed, en_route in tries:
            try:
                flight._plan_sync(start, planner, view=view, margin_m=margin_m, shadowed=shadowed, en_route=en_route)
                break
            except PlanningError as exc:
                status = exc.status.value
        else:
            status = f"failed ({status})"
        t3 = time.perf_counter()
        rows.append({"frame": i + 1, "snapshot_s": t1 - t0, "route_check_s": t2 - t1, "search_s": t3 - t2,
                     "cycle_s": t3 - t0, "rung": tries[0],
                     "status": status,
                     "full_recomputes": [c.stats.full - f for c, f in zip(caches, fulls)]})
        if progress is not None:
            progress.write(f"\rcycle {len(rows)}/{cycles}: {rows[-1]['cycle_s'] * 1000:.0f} ms")
            progress.flush()
        if len(rows) >= cycles:
            break
    if progress is not None:
        progress.write("\n")
    return rows


def format_table(rows: list[dict], world_name: str, planner: str) -> str:
    """Median and p95 of each phase over the cycles (the first cycle, which fills the caches,
    left out), and how many cycles recomputed a whole clearance grid."""
    if len(rows) < 2:
        return "too few cycles: fly a longer route or plan more often"
    later = rows[1:]
    lines = [f"{world_name}, {planner}: {len(later)} planning cycles after the first "
             f"(first: {rows[0]['cycle_s'] * 1000:.0f} ms)", "",
             "| phase | median ms | p95 ms | max ms |", "|---|---|---|---|"]
    for phase in ("snapshot_s", "route_check_s", "search_s", "cycle_s"):
        values = [r[phase] * 1000 for r in later]
        lines.append(f"| {phase[:-2].replace('_', ' ')} | {statistics.median(values):.0f} | "
                     f"{float(np.percentile(values, 95)):.0f} | {max(values):.0f} |")
    shadowed_full = sum(r["full_recomputes"][0] > 0 for r in later)
    bare_full = sum(r["full_recomputes"][1] > 0 for r in later)
    failed = [r for r in later if r["status"] != "ok"]
    lines += ["", f"whole-grid clearance recomputes: {shadowed_full} cycles (shadowed grid), "
                  f"{bare_full} (bare grid); cycles without a plan: {len(failed)}"]
    return "\n".join(lines)
