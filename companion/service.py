"""`trilha serve`: the companion as a service with an HTTP API (aiohttp).

    POST /mission   a trilha-mission/1 JSON (or a QGC .plan); 400 lists every problem by field
    GET  /status    state, pose, waypoint, plans, replans, map size, failsafes, recent events
    POST /command   {"command": "hold" | "continue" | "land" | "return" | "abort"}
    GET  /map.png   the voxel map seen from above, with the flown track

Bound to loopback by default; listening anywhere else needs `--token`, sent by clients as
`Authorization: Bearer TOKEN`. One mission flies at a time; a mission posted while one is
flying is refused (409) and changes nothing.
"""

from __future__ import annotations

import asyncio
import io
import ipaddress
import json
import sys

import numpy as np

from companion.cli import UserError, parse_numbers


def register(sub) -> None:
    p = sub.add_parser("serve", help="run the companion service (MAVSDK link, sensor stream, HTTP API)")
    p.add_argument("--connect", default="udpin://127.0.0.1:14540", help="autopilot link (MAVSDK URL)")
    p.add_argument("--sensors", default="tcp:127.0.0.1:5600", help="sensor stream (trilha-sensors/1)")
    p.add_argument("--api", default="127.0.0.1:8080", metavar="HOST:PORT")
    p.add_argument("--token", default=None, help="required when --api is not on loopback")
    p.add_argument("--bounds", default="-25,-25,0,25,25,8", metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
                   help="operating area mapped when a mission gives none (ENU m)")
    p.add_argument("--resolution", type=float, default=None, metavar="M", help="map voxel size (default 0.1)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="companion settings, TOML or JSON (see companion/config.py)")
    p.add_argument("--prior-map", default=None, metavar="FILE",
                   help="obstacles known before flying: a trilha-world/1 .json or a .pcd/.ply cloud")
    p.set_defaults(handler=run)


def load_settings(config_path: str | None, prior_map: str | None, resolution_m: float | None) -> tuple[dict, object]:
    """Settings from `--config` (CLI flags win) and the prior map's points; UserError on bad files."""
    from companion.config import ConfigError, load_config
    from mapping.prior import prior_points
    from planners import available

    settings: dict = {}
    if config_path:
        try:
            settings = load_config(config_path, available())
        except ConfigError as exc:
            raise UserError(str(exc)) from None
    if resolution_m is not None:
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise UserError(f"--resolution must be positive, got {resolution_m}")
        settings["resolution_m"] = resolution_m
    from_config = settings.pop("prior_map", None)  # not a FlightConfig field
    prior = prior_map or from_config
    points = None
    if prior:
        try:
            points = prior_points(prior, settings.get("resolution_m", 0.1))
        except ValueError as exc:
            raise UserError(f"prior map: {exc}") from None
    return settings, points


class CompanionService:
    def __init__(self, connect_url: str, sensors_url: str, bounds: tuple, token: str | None,
                 settings: dict | None = None, prior_points=None):
        self.connect_url, self.sensors_url = connect_url, sensors_url
        self.bounds, self.token = bounds, token
        self.settings = settings or {}  # FlightConfig fields from --config and the flags
        self.prior_points = prior_points
        self.state = "connecting"
        self.link = None
        self.flight = None
        self.flight_task: asyncio.Task | None = None
        self.missions_flown = 0
        self.last_error: str | None = None

    # --- HTTP handlers ---------------------------------------------------------------

    def _authorised(self, request) -> bool:
        return self.token is None or request.headers.get("Authorization") == f"Bearer {self.token}"

    async def post_mission(self, request):
        from aiohttp import web

        from companion.mission import MissionError, check_in_bounds, parse_mission, parse_qgc_plan
        from planners import available

        if not self._authorised(request):
            return web.json_response({"error": "unauthorised"}, status=401)
        try:
            data = json.loads(await request.text())
        except json.JSONDecodeError as exc:
            return web.json_response({"errors": [{"field": "", "problem": f"not JSON: {exc}"}]}, status=400)
        home = await self._home()
        try:
            if isinstance(data, dict) and data.get("fileType") == "Plan":
                mission = parse_qgc_plan(data, "mission", home)
            else:
                mission = parse_mission(data, "mission", home, available())
            if mission.bounds_min is None:  # flown in the service's bounds
                check_in_bounds(mission, self.bounds[:3], self.bounds[3:])
        except MissionError as exc:
            return web.json_response({"errors": [{"field": f, "problem": p} for f, p in exc.problems]}, status=400)
        if self.flight_task is not None and not self.flight_task.done():
            return web.json_response({"error": f"a mission is {self.state}; send a command first"}, status=409)
        if self.state == "connecting":
            return web.json_response({"error": "no autopilot yet"}, status=503)
        self.flight_task = asyncio.create_task(self._fly(mission))
        return web.json_response({"accepted": True, "waypoints": len(mission.waypoints)})

    async def get_status(self, request):
        from aiohttp import web

        if not self._authorised(request):
            return web.json_response({"error": "unauthorised"}, status=401)
        f = self.flight
        body = {
            "state": self.state,
            "position_enu": None if self.link is None else np.round(self.link.position_m, 3).tolist(),
            "battery": None if self.link is None else self.link.battery_remaining,
            "missions_flown": self.missions_flown,
            "error": self.last_error,
        }
        if f is not None:
            body.update({
                "waypoint": f.waypoint_index, "waypoints": len(f.waypoints),
                "goal_enu": np.round(f.goal, 3).tolist(),
                "paused": f.paused,
                "last_plan_time_s": f.log.plan_times_s[-1] if f.log.plan_times_s else None,
                "plans": len(f.log.plan_times_s), "replans": f.log.replans,
                "map_occupied_voxels": int(f.map.occupied_grid().occupied.sum()),
                "failsafes": f.log.failsafes, "events": f.log.events[-10:],
                "unreachable": f.log.unreachable, "unreachable_reason": f.log.unreachable_reason,
                "ended": f.log.ended,
                "reached_goal": f.log.reached_goal, "landed": f.log.landed,
            })
        return web.json_response(body)

    async def post_command(self, request):
        from aiohttp import web

        if not self._authorised(request):
            return web.json_response({"error": "unauthorised"}, status=401)
        try:
            command = json.loads(await request.text()).get("command")
        except (json.JSONDecodeError, AttributeError):
            command = None
        choices = ("hold", "continue", "land", "return", "abort")
        if command not in choices:
            return web.json_response({"errors": [{"field": "command", "problem": f"must be one of {', '.join(choices)}"}]},
                                     status=400)
        f = self.flight
        if f is None or self.flight_task is None or self.flight_task.done():
            return web.json_response({"error": "no mission is flying"}, status=409)
        if command == "hold":
            f.paused = True
        elif command == "continue":
            f.paused = False
        elif command == "return":
            f.finish("return", "operator: return to launch")
        else:
            f.finish("land", f"operator: {command}")
        return web.json_response({"done": command})

    async def get_map(self, request):
        from aiohttp import web

        from mapping.plot import plot_voxel_map

        if not self._authorised(request):
            return web.json_response({"error": "unauthorised"}, status=401)
        if self.flight is None:
            return web.json_response({"error": "no map yet"}, status=404)
        f = self.flight
        track = np.array([p[1:] for p in f.log.track]) if f.log.track else None
        buf = io.BytesIO()
        await asyncio.to_thread(plot_voxel_map, f.map, buf, None, track, "companion's map")
        return web.Response(body=buf.getvalue(), content_type="image/png")

    # --- flying ----------------------------------------------------------------------

    async def _home(self):
        try:
            home = await asyncio.wait_for(self.link.telemetry.home(), 2.0)
            return (home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
        except Exception:
            return None

    async def _fly(self, mission) -> None:
        from companion.flight import Flight, FlightConfig

        config = FlightConfig.for_mission(mission, self.bounds[:3], self.bounds[3:], **self.settings)
        self.flight = Flight(self.link, self.sensors_url, np.array(mission.waypoints), config, mission.end,
                             prior_points=self.prior_points)
        self.state = "flying"
        self.last_error = None
        try:
            await self.flight.fly()
            self.state = "done" if self.flight.log.reached_goal else "ended"
        except Exception as exc:  # reported in /status; the vehicle link keeps the vehicle in hold
            self.state, self.last_error = "failed", f"{type(exc).__name__}: {exc}"
        self.missions_flown += 1

    async def run(self, host: str, port: int) -> None:
        from aiohttp import web

        from companion.vehicle_link import VehicleLink

        app = web.Application()
        app.add_routes([web.post("/mission", self.post_mission), web.get("/status", self.get_status),
                        web.post("/command", self.post_command), web.get("/map.png", self.get_map)])
        runner = web.AppRunner(app)
        await runner.setup()
        await web.TCPSite(runner, host, port).start()
        print(f"trilha serve: API on http://{host}:{port}, autopilot {self.connect_url}", file=sys.stderr)
        self.link = VehicleLink()
        try:
            await self.link.connect(self.connect_url, timeout_s=3600)
            self.state = "idle"
            await asyncio.Event().wait()  # until cancelled (Ctrl-C)
        finally:
            await runner.cleanup()
            await self.link.close()


def run(args) -> int:
    host, _, port = args.api.rpartition(":")
    try:
        port_i = int(port)
        loopback = host in ("localhost",) or ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise UserError(f"--api expects HOST:PORT, got {args.api!r}") from None
    if not loopback and not args.token:
        raise UserError("--api listens beyond loopback: give --token, which clients send as a Bearer token")
    meaning = "XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX with min < max"
    bounds = tuple(parse_numbers(args.bounds, "--bounds", (6,), meaning))
    if any(bounds[i] >= bounds[i + 3] for i in range(3)):
        raise UserError(f"--bounds expects {meaning}, got {args.bounds!r}")
    settings, prior = load_settings(args.config, args.prior_map, args.resolution)
    service = CompanionService(args.connect, args.sensors, bounds, args.token, settings, prior)
    try:
        asyncio.run(service.run(host, port_i))
    except KeyboardInterrupt:
        pass
    return 0
