"""`trilha sitl`: a PX4-flavoured simulated quadrotor on MAVLink, with a depth camera."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser("sitl", help="run the simulated vehicle (MAVLink like PX4's SITL)")
    p.add_argument("--world", required=True,
                   help="3D world file or built-in name; 'none' flies an open field with the vehicle at the local "
                        "origin and no camera (a stand-in for an autopilot that knows no world, as PX4's own SITL)")
    p.add_argument("--follow", default=None, metavar="URL",
                   help="no physics: follow the autopilot whose ground-station stream reaches URL "
                        "(udpin:127.0.0.1:14550 for PX4), render and referee its vehicle in the world")
    p.add_argument("--origin", default=None, metavar="X,Y,Z",
                   help="with --follow: where the autopilot's local origin is in the world (default: the ground "
                        "under the world's start)")
    p.add_argument("--truth", default=None, metavar="URL",
                   help="with --follow: where the autopilot's simulated ground truth arrives (PX4 SIH sends "
                        "HIL_STATE_QUATERNION to udpin:127.0.0.1:19410): the camera renders from the truth, its frames "
                        "are placed at the estimate, and the referee judges the truth")
    p.add_argument("--vision-odometry", action="store_true",
                   help="with --follow and --truth: also be the vehicle's tracking camera, sending the autopilot "
                        "drifting visual odometry (MAVLink ODOMETRY) made from the truth; boot PX4 to fuse it "
                        "instead of GPS (PX4_PARAM_EKF2_EV_CTRL=7 PX4_PARAM_EKF2_HGT_REF=3 PX4_PARAM_EKF2_GPS_CTRL=0)")
    p.add_argument("--stale-after", type=float, default=0.5, metavar="S",
                   help="with --follow: wall seconds without a position before the autopilot counts as silent")
    p.add_argument("--mavlink", default="udpout:127.0.0.1:14540", help="companion link (PX4's offboard port)")
    p.add_argument("--gcs", default="udpout:127.0.0.1:14550", help="ground station link; 'none' to disable")
    p.add_argument("--sensors", default="tcp:127.0.0.1:5600", help="sensor stream server; 'none' to disable")
    p.add_argument("--no-camera", action="store_true", help="do not render depth frames")
    p.add_argument("--renderer", choices=("analytic", "open3d"), default="analytic",
                   help="depth renderer: exact compiled ray casting (fast) or Open3D's Embree scene (reference)")
    p.add_argument("--speed", type=float, default=1.0, metavar="K", help="simulated seconds per wall second")
    p.add_argument("--home", default="47.397742,8.545594,488.0", metavar="LAT,LON,ALT")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--response", choices=("px4", "ideal"), default="px4",
                   help="the vehicle's control response: calibrated on PX4 SIH (default: gains, limits and the "
                        "estimate's wander), or the ideal one that follows setpoints within centimetres")
    p.add_argument("--estimate-error", choices=("none", "px4"), default="none",
                   help="'px4': the vehicle flies on a position estimate that stands off and wanders from its truth "
                        "as PX4 SIH's EKF does (fitted on PX4 flights); the referee judges the truth")
    p.add_argument("--report", default=None, metavar="FILE", help="write the referee's JSON report here at exit")
    p.add_argument("--log", default=None, metavar="FILE", help="JSON-lines ground-truth log (10 Hz)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--wait-for-sensors", action="store_true", help="start the clock when a sensor client connects")
    p.add_argument("--wind", default="0,0,0", metavar="E,N,U", help="mean wind in m/s (ENU)")
    p.add_argument("--gusts", type=float, default=0.0, metavar="M_S", help="gust strength (std dev, m/s), seeded")
    p.add_argument("--position-noise", type=float, default=0.0, metavar="M",
                   help="std dev of the reported position (m), seeded")
    p.set_defaults(handler=run)
    _PHYSICS_DEFAULTS.update({dest: p.get_default(dest) for dest in _PHYSICS_ONLY})


# What only Trilha's own physics uses: given with --follow, it would do nothing, so it is refused.
_PHYSICS_ONLY = ("mavlink", "gcs", "no_camera", "speed", "home", "log", "duration", "wait_for_sensors", "wind",
                 "gusts", "position_noise", "estimate_error")
_PHYSICS_DEFAULTS: dict = {}


def _fail(text: str) -> int:
    print(f"trilha sitl: {text}", file=sys.stderr)
    return 2


def run(args) -> int:
    import asyncio
    import json
    import math

    from mapping.resolve import resolve_world
    from mapping.world import WorldError
    from sitl.sensor_server import parse_tcp
    from sitl.server import Sitl, SitlConfig, parse_udp

    if args.world.lower() == "none":
        if args.follow:
            return _fail("--follow renders a world: give one with --world")
        from sitl.follower import open_field

        world, args.no_camera = open_field(), True
    else:
        try:
            world = resolve_world(args.world)
        except WorldError as exc:
            return _fail(str(exc))
    if world.dims != 3:
        return _fail(f"{world.name} is a 2D world; the SITL flies in 3D worlds")
    if args.follow:
        return _follow(world, args)
    if args.truth is not None:
        return _fail("--truth is for --follow: Trilha's own SITL referees its own physics, which is the truth")
    if args.vision_odometry:
        return _fail("--vision-odometry is for --follow with --truth: Trilha's own SITL has no external estimator "
                     "to feed")
    try:
        home = tuple(float(v) for v in args.home.split(","))
        if len(home) != 3 or not all(math.isfinite(v) for v in home) or abs(home[0]) > 90 or abs(home[1]) > 180:
            raise ValueError
    except ValueError:
        return _fail(f"--home expects LAT,LON,ALT (degrees, degrees, metres), got {args.home!r}")
    if not (math.isfinite(args.speed) and args.speed > 0):
        return _fail(f"--speed must be positive, got {args.speed}")
    try:
        wind = tuple(float(v) for v in args.wind.split(","))
        if len(wind) != 3 or not all(math.isfinite(v) for v in wind):
            raise ValueError
    except ValueError:
        return _fail(f"--wind expects E,N,U in m/s, got {args.wind!r}")
    for name, value in (("--gusts", args.gusts), ("--position-noise", args.position_noise)):
        if not (math.isfinite(value) and value >= 0):
            return _fail(f"{name} must be zero or positive, got {value}")
    gcs = None if args.gcs.lower() == "none" else args.gcs
    sensors = None if args.sensors.lower() == "none" else args.sensors
    try:
        parse_udp(args.mavlink)
        if gcs:
            parse_udp(gcs)
        if sensors:
            parse_tcp(sensors)
    except ValueError as exc:
        return _fail(str(exc))
    config = SitlConfig(mavlink=args.mavlink, gcs=gcs, sensors=sensors, speed=args.speed, home=home,
                        seed=args.seed, report=args.report, log=args.log, camera=not args.no_camera, renderer=args.renderer,
                        duration_s=args.duration, wait_for_sensors=args.wait_for_sensors,
                        wind_m_s=wind, gust_m_s=args.gusts, position_noise_m=args.position_noise,
                        response=args.response, estimate_error=args.estimate_error)
    try:
        report = asyncio.run(Sitl(world, config).run())
    except OSError as exc:
        return _fail(f"cannot open a socket: {exc.strerror or exc}")
    print(json.dumps({k: report[k] for k in ("sim_time_s", "real_time_factor", "collisions", "crashed")}))
    return 0


def _follow(world, args) -> int:
    import asyncio
    import json
    import math

    given = [f"--{dest.replace('_', '-')}" for dest in _PHYSICS_ONLY if getattr(args, dest) != _PHYSICS_DEFAULTS[dest]]
    if given:
        return _fail(f"{', '.join(given)} {'has' if len(given) == 1 else 'have'} no effect with --follow: "
                     f"the followed autopilot flies the vehicle")

    from sitl.follow_server import FollowConfig, Follower
    from sitl.follower import parse_origin
    from sitl.sensor_server import parse_tcp
    from sitl.server import parse_udp

    try:
        parse_udp(args.follow)
        if args.truth is not None:
            parse_udp(args.truth)
        elif args.vision_odometry:
            raise ValueError("--vision-odometry is made from the autopilot's ground truth: give --truth too")
        origin = world.ground_below_start() if args.origin is None else parse_origin(args.origin)
        if args.sensors.lower() == "none":
            raise ValueError("--follow renders for a sensor client: --sensors cannot be 'none'")
        parse_tcp(args.sensors)
    except ValueError as exc:
        return _fail(str(exc))
    if not (math.isfinite(args.stale_after) and args.stale_after > 0):
        return _fail(f"--stale-after must be positive, got {args.stale_after}")
    config = FollowConfig(follow=args.follow, origin_enu=tuple(origin), sensors=args.sensors, report=args.report,
                          renderer=args.renderer, stale_after_s=args.stale_after, seed=args.seed,
                          truth=args.truth, vision_odometry=args.vision_odometry)
    try:
        report = asyncio.run(Follower(world, config).run())
    except OSError as exc:
        return _fail(f"cannot open a socket: {exc.strerror or exc}")
    print(json.dumps({k: report.get(k) for k in ("autopilot_time_s", "depth_frames_sent", "collisions", "crashed")}))
    return 0
