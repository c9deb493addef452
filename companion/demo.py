"""`trilha demo`: the SITL on a world, the companion flying it from start to goal, a report.

The SITL runs as its own process (the companion reaches it only over MAVLink and the
sensor stream) and is the referee; the companion is never given the world's obstacles,
only the operating area's bounds and the goal.
"""

from __future__ import annotations

import asyncio
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from companion import px4_sitl
from companion.cli import UserError, parse_numbers


def register(sub) -> None:
    p = sub.add_parser("demo", help="fly a world end to end: SITL + companion, then a report")
    p.add_argument("--world", default="indoor-unstructured-3d", help="3D world file or built-in name")
    p.add_argument("--mission", default=None, metavar="FILE",
                   help="trilha-mission/1 JSON or QGC .plan (default: the world's start to its goal)")
    p.add_argument("--planner", default="astar")
    p.add_argument("--replanner", default="astar")
    p.add_argument("--speed", type=float, default=2.0, metavar="K", help="SITL speed factor")
    p.add_argument("--flight-speed", type=float, default=1.0, metavar="M_S", help="cruise speed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--risk-zone", type=float, default=0.0, metavar="M", help="risk zone around obstacles (Sec. 5.6)")
    p.add_argument("--wind", default="0,0,0", metavar="E,N,U", help="the SITL's mean wind, m/s")
    p.add_argument("--response", choices=("px4", "ideal"), default="px4",
                   help="the SITL vehicle's control response: calibrated on PX4 SIH (default) or ideal")
    p.add_argument("--estimate-error", choices=("none", "px4"), default="none",
                   help="'px4': the SITL vehicle flies on a position estimate that wanders from its truth as PX4 "
                        "SIH's does; the camera sees and the referee judges the truth")
    p.add_argument("--gusts", type=float, default=0.0, metavar="M_S", help="the SITL's gusts (std dev), seeded")
    p.add_argument("--position-noise", type=float, default=0.0, metavar="M",
                   help="std dev of the position the SITL reports, seeded")
    p.add_argument("--config", default=None, metavar="FILE", help="companion settings, TOML or JSON")
    p.add_argument("--prior-map", default=None, metavar="FILE",
                   help="give the companion a prior map (a world .json or a .pcd/.ply cloud): a known-map flight")
    p.add_argument("--follow", default=None, metavar="URL",
                   help="fly an external autopilot (PX4's SITL) instead of Trilha's: the SITL only follows its "
                        "ground-station stream at URL (udpin:127.0.0.1:14550), rendering and refereeing")
    p.add_argument("--connect", default="udpin://127.0.0.1:14540", metavar="URL",
                   help="with --follow: the autopilot's offboard link for the companion (PX4: udpin://127.0.0.1:14540)")
    p.add_argument("--origin", default=None, metavar="X,Y,Z",
                   help="with --follow: where the autopilot's local origin is in the world "
                        "(default: the ground under the world's start)")
    p.add_argument("--truth", default=None, metavar="URL",
                   help="with --follow: the autopilot's simulated ground truth (PX4 SIH: udpin:127.0.0.1:19410); "
                        "the camera then sees from the truth and the referee judges it, while the companion flies "
                        "on the estimate, as a real vehicle does")
    p.add_argument("--vision-odometry", action="store_true",
                   help="with --follow and --truth: the follower is also the vehicle's tracking camera, sending the "
                        "autopilot drifting visual odometry made from the truth, as indoor vehicles fly; boot PX4 to "
                        "fuse it (" + " ".join(f"PX4_PARAM_{k}={v}" for k, v in px4_sitl.VISION_PARAMETERS.items())
                        + ")")
    p.add_argument("--report", default="out/demo-report.json", metavar="FILE")
    p.add_argument("--png", default="out/demo-flight.png", metavar="FILE")
    p.set_defaults(handler=run)
    _SITL_PHYSICS_DEFAULTS.update({dest: p.get_default(dest) for dest in _SITL_PHYSICS_ONLY})


_SITL_PHYSICS_ONLY = ("speed", "wind", "gusts", "position_noise", "response", "estimate_error")  # meaningless with --follow: refused there
_SITL_PHYSICS_DEFAULTS: dict = {}


def _xyz(text: str, option: str) -> np.ndarray:
    return np.array(parse_numbers(text, option, (3,), "three comma-separated numbers (x,y,z in metres or m/s)"))


def _free_port(kind) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


SITL_HOME = (47.397742, 8.545594, 488.0)
SITL_NICENESS = 5  # the SITL's default home, which the demo launches it with


async def _fly(world, args, mav_url: str, sensor_port: int, mission=None, settings=None, prior=None,
               origin=np.zeros(3)):
    """Fly `world` (or `mission`) through the vehicle at `mav_url`, whose local frame has its
    origin at `origin` in the world: the companion only ever sees that local frame."""
    from companion.flight import Flight, FlightConfig
    from companion.vehicle_link import VehicleLink, VehicleRefused

    lo, hi = world.bounds_min - origin, world.bounds_max - origin
    takeoff_m = float(world.start[2] - origin[2])
    link = VehicleLink()
    await link.connect(mav_url, timeout_s=30)
    try:
        if mission is None:
            config = FlightConfig(tuple(lo), tuple(hi), planner=args.planner,
                                  replanner=args.replanner, speed_m_s=args.flight_speed,
                                  robot_radius_m=world.robot_radius_m, takeoff_altitude_m=takeoff_m,
                                  risk_zone_m=args.risk_zone,
                                  **{**(settings or {}), "seed": args.seed})
            flight = Flight(link, f"tcp:127.0.0.1:{sensor_port}", world.goal - origin, config, prior_points=prior)
        else:
            config = FlightConfig.for_mission(mission, lo, hi, **{**(settings or {}), "seed": args.seed})
            if config.takeoff_altitude_m is None:
                config.takeoff_altitude_m = takeoff_m
            flight = Flight(link, f"tcp:127.0.0.1:{sensor_port}", np.array(mission.waypoints), config, mission.end,
                            prior_points=prior)
        try:
            return await flight.fly(), flight, None
        except VehicleRefused as exc:  # (the autopilot said no: its words, not a bug report)
            flight.log.events.append(f"the autopilot refused: {exc}")
            return flight.log, flight, f"{type(exc).__name__}: {exc}"
        except Exception as exc:  # the flight failed: keep what it logged for the report
            import traceback

            flight.log.events.append("internal error, for a bug report: "
                                     + " | ".join(traceback.format_exception(exc)[-4:]).replace("\n", " "))
            return flight.log, flight, f"{type(exc).__name__}: {exc}"
    finally:
        await link.close()


def run(args) -> int:
    from mapping import WorldError, resolve_world
    from planners import available

    try:
        world = resolve_world(args.world)
    except WorldError as exc:
        raise UserError(str(exc)) from None
    if world.dims != 3:
        raise UserError(f"{world.name} is 2D; the demo flies 3D worlds")
    for name in (args.planner, args.replanner):
        if name not in available():
            raise UserError(f"unknown planner {name!r}; available: {', '.join(available())}")
    if not (args.speed > 0 and args.flight_speed > 0):
        raise UserError("--speed and --flight-speed must be positive")
    if not (args.risk_zone >= 0 and args.gusts >= 0 and args.position_noise >= 0):
        raise UserError("--risk-zone, --gusts and --position-noise must not be negative")
    _xyz(args.wind, "--wind")
    origin = np.zeros(3)
    if args.follow:
        physics = [f"--{dest.replace('_', '-')}" for dest in _SITL_PHYSICS_ONLY
                   if getattr(args, dest) != _SITL_PHYSICS_DEFAULTS[dest]]
        if physics:
            raise UserError(f"{', '.join(physics)}: Trilha's own SITL only; with --follow the external autopilot "
                            f"flies (PX4: PX4_SIM_SPEED_FACTOR for speed)")
        origin = world.ground_below_start() if args.origin is None else _xyz(args.origin, "--origin")
    elif args.origin is not None:
        raise UserError("--origin is for --follow: Trilha's own SITL flies in the world's frame")
    if args.truth is not None and not args.follow:
        raise UserError("--truth is for --follow: Trilha's own SITL referees its own physics, which is the truth")
    if args.vision_odometry and args.truth is None:
        raise UserError("--vision-odometry is made from the autopilot's ground truth: give --follow and --truth too")
    mission = None
    if args.mission:
        from companion.mission import MissionError, load_mission

        try:
            mission = load_mission(args.mission, home=SITL_HOME, planners=available(),
                                   origin=origin if args.follow else None)
        except MissionError as exc:
            raise UserError(str(exc)) from None
    from companion.mission import Mission, MissionError, check_in_bounds

    try:  # the world's goal, or the mission's waypoints, inside the area that the flight keeps to
        if mission is None:
            check_in_bounds(Mission(waypoints=(world.goal,), robot_radius_m=world.robot_radius_m),
                            world.bounds_min, world.bounds_max, f"{world.name}: goal")
        elif mission.bounds_min is None:
            check_in_bounds(mission, world.bounds_min - origin, world.bounds_max - origin, str(args.mission))
    except MissionError as exc:
        raise UserError(str(exc)) from None
    from companion.service import load_settings

    settings, prior = load_settings(args.config, args.prior_map, None)
    if prior is not None:
        prior = prior - origin
    mav_port, sensor_port = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_STREAM)
    out = Path(args.report)
    out.parent.mkdir(parents=True, exist_ok=True)
    sitl_report = out.with_name(out.stem + "-referee.json")
    if args.follow:
        mav_url = args.connect
        command = ["--follow", args.follow, "--origin", ",".join(f"{v:g}" for v in origin)]
        if args.truth is not None:
            command += ["--truth", args.truth]
        if args.vision_odometry:
            command += ["--vision-odometry"]
    else:
        mav_url = f"udpin://127.0.0.1:{mav_port}"
        command = ["--mavlink", f"udpout:127.0.0.1:{mav_port}", "--gcs", "none", "--speed", str(args.speed),
                   "--wind", args.wind, "--gusts", str(args.gusts), "--position-noise", str(args.position_noise),
                   "--response", args.response, "--estimate-error", args.estimate_error]
    sitl = subprocess.Popen(
        [sys.executable, "-m", "companion", "sitl", "--world", world.path or args.world, *command,
         "--sensors", f"tcp:127.0.0.1:{sensor_port}", "--seed", str(args.seed), "--report", str(sitl_report)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"),
        # The simulated world runs at a lower priority than the companion it tests: on a
        # vehicle the autopilot has its own processor, here they share two cores.
        preexec_fn=lambda: os.nice(SITL_NICENESS))
    wall0 = time.monotonic()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    try:
        log, flight, error = asyncio.run(_fly(world, args, mav_url, sensor_port, mission, settings, prior, origin))
    except Exception as exc:  # the flight failed: still report what happened, and exit 1
        log, flight, error = None, None, f"{type(exc).__name__}: {exc}"
    finally:
        sitl_peak_rss_mb = _peak_rss_mb(sitl.pid)
        sitl.send_signal(signal.SIGTERM)
        try:
            sitl.wait(timeout=20)
        except subprocess.TimeoutExpired:
            sitl.kill()
    referee = json.loads(sitl_report.read_text()) if sitl_report.exists() else {}
    usage = _usage(cpu0, time.monotonic() - wall0, log, sitl_peak_rss_mb)
    report = _report(world, log, referee, error, time.monotonic() - wall0, usage,
                     flight.config.speed_m_s if flight else args.flight_speed)
    out.write_text(json.dumps(report, indent=1))
    if log is not None and args.png:
        from mapping.plot import plot_world

        track = np.array([p[1:] for p in log.track]) + origin if log.track else np.zeros((0, 3))
        paths = {"flown": track}
        if flight.trajectory is not None:
            paths["last plan"] = flight.trajectory.positions_m + origin
        plot_world(world, paths, args.png, title=f"{world.name}: flown {report['flown_length_m']:.1f} m, "
                                                  f"{report['replans']} replans, collisions {len(report['collisions'])}")
    print(f"{world.name}: {'SUCCESS' if report['success'] else 'FAILED'} - reached goal {report['reached_goal']}, "
          f"landed {report['landed']}, collisions {len(report['collisions'])}, flown {report['flown_length_m']:.1f} m "
          f"in {report['flight_time_s']:.1f} s, {report['replans']} replans, median plan "
          f"{report['median_plan_time_s'] * 1000:.0f} ms")
    print(f"{world.name}: {report['outcome']}")
    if error:
        print(f"trilha demo: {error}", file=sys.stderr)
    print(f"report: {out}" + (f", picture: {args.png}" if args.png and log is not None else ""))
    return 0 if report["success"] else 1


def _usage(before, wall_s: float, log=None, sitl_peak_rss_mb: float | None = None) -> dict:
    """CPU and peak memory of the companion (this process plus its outlier-filter helper,
    as the helper reported them) and of the SITL.

    The children's rusage counts every child reaped, the helper too: the SITL's CPU is
    what is left of it, and its peak memory is read from /proc before it stops
    (`sitl_peak_rss_mb`; the children's largest peak where that is unavailable)."""
    me, child = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = (me.ru_utime + me.ru_stime) - (before.ru_utime + before.ru_stime)
    helper_cpu_s = getattr(log, "helper_cpu_s", None)
    helper_rss_mb = getattr(log, "helper_max_rss_mb", None)
    self_rss_mb = me.ru_maxrss / 1024  # Linux reports KiB
    sitl_cpu_s = (child.ru_utime + child.ru_stime) - (helper_cpu_s or 0.0)

    def percent(seconds: float) -> float:
        return round(100 * seconds / max(wall_s, 1e-9), 1)

    return {"cpu_percent_mean": percent(cpu_s + (helper_cpu_s or 0.0)),
            # both peaks added: an upper bound on what the two held at once
            "max_rss_mb": round(self_rss_mb + (helper_rss_mb or 0.0), 1),
            "helper_cpu_percent_mean": percent(helper_cpu_s) if helper_cpu_s is not None else None,
            "helper_max_rss_mb": round(helper_rss_mb, 1) if helper_rss_mb is not None else None,
            "sitl_cpu_percent_mean": percent(max(sitl_cpu_s, 0.0)),
            "sitl_max_rss_mb": round(sitl_peak_rss_mb if sitl_peak_rss_mb is not None else child.ru_maxrss / 1024, 1)}


def _peak_rss_mb(pid: int) -> float | None:
    """A running process's peak resident memory (Linux's VmHWM), or None where unknown."""
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _percentile(values, q: float) -> float | None:
    return round(float(np.percentile(values, q)), 4) if len(values) else None


def flight_timing(log, speed_m_s: float, setpoint_rate_hz: float = 20.0) -> dict:
    """Replan latency, setpoint period jitter and how close the cruise came to length / speed.

    The cruise runs from the first trajectory to the goal; its ideal time is the track's
    length over that span divided by the cruise speed. `flight_time_ratio` is the whole
    flight over that ideal plus the take-off and landing as flown (the issue's measure);
    `cruise_time_ratio` leaves take-off and landing out, so it is the stricter. Waiting for a moving obstacle is
    counted in `cruise_time_ratio` and taken out in `cruise_time_ratio_without_waits`; the
    time lost slowing into unseen space (`slowed_for_unseen_s`, a safety cost of the camera's
    field of view, not of planning) is taken out as well in `..._without_waits_or_slowing`.
    Jitter is |period - nominal| of the setpoints' wall-clock send times, the nominal period
    being 1 / rate of vehicle time divided by the vehicle clock's speed factor.
    """
    out: dict = {"replan_latencies_s": [round(v, 4) for v in log.replan_latencies_s],
                 "replan_latency_p95_s": _percentile(log.replan_latencies_s, 95)}
    wall, vehicle = np.array(log.setpoint_wall_s), np.array(log.setpoint_vehicle_s)
    if len(wall) > 10:
        dw, dv = np.diff(wall), np.diff(vehicle)
        rate = np.clip(np.median(dv) / max(np.median(dw), 1e-9), 1e-3, None)  # the speed factor seen
        jitter = np.abs(dw - (1.0 / setpoint_rate_hz) / rate)
        out["setpoint_jitter_p99_ms"] = round(float(np.percentile(jitter, 99)) * 1000, 2)
        out["setpoint_period_ms"] = round(float(np.median(dw)) * 1000, 2)
    else:
        out["setpoint_jitter_p99_ms"] = out["setpoint_period_ms"] = None
    track = np.array(log.track) if log.track else np.zeros((0, 4))
    if log.cruise_start_s is not None and log.goal_time_s is not None and len(track) > 2:
        span = track[(track[:, 0] >= log.cruise_start_s) & (track[:, 0] <= log.goal_time_s)]
        length = float(np.linalg.norm(np.diff(span[:, 1:], axis=0), axis=1).sum()) if len(span) > 1 else 0.0
        cruise_s = log.goal_time_s - log.cruise_start_s
        ideal = length / speed_m_s
        # The measure: the whole flight against length / speed plus the take-off and
        # landing as flown (before the first trajectory, after the goal).
        vertical_s = (log.cruise_start_s - track[0, 0]) + (track[-1, 0] - log.goal_time_s)
        flight_s = track[-1, 0] - track[0, 0]
        out.update(cruise_time_s=round(cruise_s, 2), cruise_length_m=round(length, 2),
                   flight_time_ratio=round(flight_s / (ideal + vertical_s), 3) if ideal + vertical_s > 0 else None,
                   cruise_time_ratio=round(cruise_s / ideal, 3) if ideal > 0 else None,
                   cruise_time_ratio_without_waits=round((cruise_s - log.waited_s) / ideal, 3) if ideal > 0 else None,
                   cruise_time_ratio_without_waits_or_slowing=(
                       round((cruise_s - log.waited_s - log.slowed_for_unseen_s) / ideal, 3) if ideal > 0 else None),
                   slowed_for_unseen_s=round(log.slowed_for_unseen_s, 2),
                   stalled_s=round(log.stalled_s, 2), lead_holds=log.lead_holds)
    out.update(guard_trips=getattr(log, "guard_trips", 0), gap_looks=getattr(log, "gap_looks", 0),
               blind_sweep_replans=getattr(log, "blind_sweep_replans", 0), blind_cells=getattr(log, "blind_cells", 0),
               tracking_margins_m=list(getattr(log, "margins_m", [])),
               landing_spot_m=getattr(log, "landing_spot_m", None),
               landing_clearance_m=getattr(log, "landing_clearance_m", None),
               frame_alignment=getattr(log, "frame_alignment", None),
               frame_offsets=[list(row) for row in getattr(log, "frame_offsets", [])[::5]])
    return out


def _phase_medians(log) -> dict | None:
    phases = getattr(log, "plan_phases_s", None) if log else None
    if not phases:
        return None
    route, search, after = (float(np.median(col)) for col in zip(*phases))
    return {"route_check": round(route, 4), "search": round(search, 4), "after": round(after, 4)}


def replans_per_window(times_s, window_s: float = 60.0) -> int:
    """The most replans in any `window_s` of the flight."""
    times = np.sort(np.asarray(times_s, dtype=float))
    if not len(times):
        return 0
    return int((np.searchsorted(times, times + window_s, side="left") - np.arange(len(times))).max())


def outcome(log, collisions: list, referee: dict, error: str | None) -> str:
    """How the flight ended, in one sentence for the user."""
    parts = []
    if collisions:
        first = collisions[0]
        parts.append(f"collided with {first.get('with', 'an obstacle')} at {first.get('position')} "
                     f"(t = {first.get('t_s')} s)" + ("; the vehicle crashed" if referee.get("crashed") else ""))
    if log is not None:
        if log.reached_goal:
            parts.append("reached the goal" + (" and landed" if log.landed else ""))
        elif log.unreachable:
            why = [f for f in log.failsafes if "unreachable" in f]
            parts.append(f"gave the goal up ({log.unreachable_reason}): {why[-1] if why else ''}".rstrip(": "))
        if log.ended:
            parts.append(log.ended)
    if error:
        parts.append(f"failed: {error}")
    return "; ".join(parts) or "ended without reaching the goal"


def _report(world, log, referee: dict, error: str | None, wall_s: float, usage: dict | None = None,
            speed_m_s: float = 1.0) -> dict:
    collisions = referee.get("collisions", [])
    track = log.track if log else []
    times = [t for t, *_ in track]
    plan_times = log.plan_times_s if log else []
    timing = flight_timing(log, speed_m_s) if log else {}
    from companion.tracking_error import tracking_errors
    return {
        "world": world.name,
        "success": bool(log and log.reached_goal and log.landed and not collisions and not error),
        "reached_goal": bool(log and log.reached_goal),
        "landed": bool(log and log.landed),
        "collisions": collisions,
        "min_clearance_m": referee.get("min_clearance_m"),
        # Following an autopilot with its ground truth: the verdict above is at the truth, and
        # how far the estimate the companion flew on was from it.
        **({"judged_at": referee["judged_at"], "estimate_error_m": referee.get("estimate_error_m")}
           if "judged_at" in referee else {}),
        "flight_time_s": round(times[-1] - times[0], 2) if len(times) > 1 else 0.0,
        "flown_length_m": referee.get("path_length_m", 0.0),
        "planned_length_m": round(log.planned_lengths_m[0], 3) if log and log.planned_lengths_m else None,
        "plan_times_s": [round(t, 4) for t in plan_times],
        "plan_time_mean_s": round(float(np.mean(plan_times)), 4) if plan_times else None,
        "plan_time_std_s": round(float(np.std(plan_times)), 4) if plan_times else None,
        "median_plan_time_s": float(np.median(plan_times)) if plan_times else 0.0,
        # median seconds per plan: the margin ladder's route check, grid and search, what follows
        "plan_phases_median_s": _phase_medians(log),
        "replans": log.replans if log else 0,
        "replan_times_s": log.replan_times_s if log else [],
        "replans_per_minute_max": replans_per_window(log.replan_times_s if log else []),
        "unreachable": bool(log and log.unreachable),
        "unreachable_reason": log.unreachable_reason if log else None,
        "crashed": bool(referee.get("crashed")),
        "outcome": outcome(log, collisions, referee, error),
        "battery_used_pct": round(100 * (1 - referee.get("battery_remaining", 1.0)), 2),
        "sitl_real_time_factor": referee.get("real_time_factor"),
        "wall_time_s": round(wall_s, 1),
        "events": log.events if log else [],
        "failsafes": log.failsafes if log else [],
        "waits_for_moving_obstacles": log.waits if log else 0,
        "detours_around_moving_obstacles": log.detours if log else 0,
        "looks_along_mover_lanes": log.lane_looks if log else 0,
        "waited_s": round(log.waited_s, 2) if log else 0.0,
        **timing,
        **(usage or {}),
        "error": error,
        "first_plan_path": log.first_path_m if log else [],
        "tracking": tracking_errors(log.setpoints, log.track) if log else {},
        "track": [[round(v, 3) for v in p] for p in track[::5]],
        # Every setpoint sent with the position read as it went out: t, setpoint xyz, its
        # velocity xyz, the reference's kind, position xyz (`track` above is every 5th).
        "setpoints": [[round(v, 3) for v in (*s, *p[1:])] for s, p in zip(log.setpoints, track)] if log else [],
        # ... and for each, what went out: the outer loop's offset xyz and the velocity sent xyz.
        "sent": [[round(v, 3) for v in row] for row in log.sent] if log else [],
    }
