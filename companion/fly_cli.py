"""`trilha fly MISSION`: upload a mission to a running `trilha serve` and follow it to the end."""

from __future__ import annotations

import json
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from companion.cli import UserError, parse_numbers


def register(sub) -> None:
    p = sub.add_parser("fly", help="upload a mission to `trilha serve` and follow it")
    p.add_argument("mission", help="trilha-mission/1 JSON or QGC .plan")
    p.add_argument("--api", default="http://127.0.0.1:8080", metavar="URL")
    p.add_argument("--token", default=None)
    p.add_argument("--timeout", type=float, default=900.0, metavar="S", help="give up following after S seconds")
    p.add_argument("--origin", default=None, metavar="X,Y,Z",
                   help="the mission's local waypoints are in a frame (a world's) where the autopilot's local "
                        "origin is at X,Y,Z: shift them (sets the mission's 'origin')")
    p.set_defaults(handler=run)


def _request(api: str, method: str, path: str, token: str | None, body: bytes | None = None):
    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    req = urllib.request.Request(api.rstrip("/") + path, data=body, method=method, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, json.loads(resp.read() or b"{}")
    except urllib.error.HTTPError as exc:
        try:
            return exc.code, json.loads(exc.read() or b"{}")
        except json.JSONDecodeError:
            return exc.code, {}
    except (urllib.error.URLError, OSError) as exc:
        raise UserError(f"cannot reach the service at {api}: {getattr(exc, 'reason', exc)}") from None


def run(args) -> int:
    try:
        body = Path(args.mission).read_bytes()
    except OSError as exc:
        raise UserError(f"{args.mission}: {exc.strerror}") from None
    if args.origin is not None:
        body = _with_origin(body, args.origin, args.mission)
    code, reply = _request(args.api, "POST", "/mission", args.token, body)
    if code == 400:
        problems = "; ".join(f"{e['field']}: {e['problem']}" for e in reply.get("errors", []))
        raise UserError(f"{args.mission}: {problems}")
    if code != 200:
        raise UserError(f"the service refused the mission ({code}): {reply.get('error', reply)}")
    deadline = time.monotonic() + args.timeout
    status: dict = {}
    tty = sys.stdout.isatty()
    while time.monotonic() < deadline:
        _, status = _request(args.api, "GET", "/status", args.token)
        line = _progress(status)
        print(("\r" + line.ljust(100)) if tty else line, end="" if tty else "\n", flush=True)
        if status.get("state") in ("done", "ended", "failed"):
            break
        time.sleep(0.5 if tty else 2.0)
    if tty:
        print()
    ok = status.get("state") == "done"
    print(f"{'done' if ok else 'not done'}: state {status.get('state')}, reached goal {status.get('reached_goal')}, "
          f"landed {status.get('landed')}, plans {status.get('plans')}, replans {status.get('replans')}, "
          f"failsafes {status.get('failsafes') or 'none'}" + (f", error {status['error']}" if status.get("error") else ""))
    return 0 if ok else 1


def _with_origin(body: bytes, origin_text: str, source: str) -> bytes:
    origin = parse_numbers(origin_text, "--origin", (3,), "X,Y,Z in metres")
    try:
        mission = json.loads(body)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{source}: not JSON ({exc})") from None
    if not isinstance(mission, dict) or mission.get("fileType") == "Plan" or "mission" in mission:
        raise UserError(f"{source}: --origin shifts a trilha-mission/1's local waypoints; a QGC .plan is global")
    if "origin" in mission and mission["origin"] != origin:
        raise UserError(f"{source} has its own origin {mission['origin']}; --origin {origin_text} contradicts it")
    mission["origin"] = origin
    return json.dumps(mission).encode()


def _progress(s: dict) -> str:
    pos, goal = s.get("position_enu"), s.get("goal_enu")
    to_go = "" if not pos or not goal else \
        f", {sum((a - b) ** 2 for a, b in zip(pos, goal)) ** 0.5:5.1f} m to waypoint {s.get('waypoint', 0) + 1}/{s.get('waypoints')}"
    battery = "" if s.get("battery") is None else f", battery {100 * s['battery']:.0f}%"
    return f"{s.get('state', '?'):>8}{to_go}, replans {s.get('replans', 0)}{battery}"
