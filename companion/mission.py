"""Missions: `trilha-mission/1` JSON (schema in docs/mission.schema.json) and QGC `.plan` files.

A bad mission is refused whole with every problem listed by field, so a user fixes it in
one pass and nothing half-valid ever reaches the vehicle.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapping.frames import geodetic_to_enu

MISSION_FORMAT = "trilha-mission/1"
UNREACHABLE_ACTIONS = ("land", "return")
END_ACTIONS = ("land", "hold", "return")

# MAVLink mission commands a QGC .plan may hold
_NAV_WAYPOINT, _NAV_RTL, _NAV_LAND, _NAV_TAKEOFF = 16, 20, 21, 22


class MissionError(ValueError):
    """Every problem with a mission, as (field, problem) pairs."""

    def __init__(self, problems: list[tuple[str, str]], source: str = "mission"):
        self.problems = problems
        self.source = source
        super().__init__(f"{source}: " + "; ".join(f"{f}: {p}" for f, p in problems))


@dataclass(frozen=True)
class Mission:
    waypoints: tuple[np.ndarray, ...]  # ENU metres, in order
    bounds_min: tuple[float, float, float] | None = None
    bounds_max: tuple[float, float, float] | None = None
    planner: str = "astar"
    replanner: str = "astar"
    speed_m_s: float = 1.0
    robot_radius_m: float = 0.3
    risk_zone_m: float = 0.0
    horizon_m: float = 4.0
    takeoff_altitude_m: float | None = None
    end: str = "land"
    on_unreachable: str = "land"  # when the goal cannot be reached: hold and report, then this
    name: str = ""
    origin_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the shift applied to local waypoints and bounds
    extra: dict = field(default_factory=dict)


# Beyond the robot radius, a waypoint nearer a face of the area than this cannot be flown:
# the least tracking margin (0.1 m) and one map cell, which inflation counts whole.
LEAST_CLEARANCE_M = 0.2
_FACES = (("west side", "east side"), ("south side", "north side"), ("floor", "ceiling"))


def bounds_problems(mission: Mission, bounds_min, bounds_max, indices=None) -> list[tuple[str, str]]:
    """Every waypoint that the flight could not reach inside the operating area: outside
    it, or nearer a face (the floor, the ceiling, a side) than the robot radius plus
    `LEAST_CLEARANCE_M`, which are obstacles to the planner. Positions as written;
    `indices`: each waypoint's index in the file, where some did not parse."""
    lo, hi = np.asarray(bounds_min, dtype=float), np.asarray(bounds_max, dtype=float)
    need = mission.robot_radius_m + LEAST_CLEARANCE_M
    origin = np.asarray(mission.origin_enu, dtype=float)
    problems = []
    for i, wp in zip(range(len(mission.waypoints)) if indices is None else indices, mission.waypoints):
        written = _rounded(wp + origin)
        if np.any(wp < lo) or np.any(wp > hi):
            area = f"{_rounded(lo + origin)}..{_rounded(hi + origin)}"
            problems.append((f"waypoints[{i}]", f"{written} is outside the operating area {area}"))
            continue
        for axis in range(3):
            for face, gap, value in ((0, wp[axis] - lo[axis], lo[axis]), (1, hi[axis] - wp[axis], hi[axis])):
                if gap < need:
                    problems.append((f"waypoints[{i}]", f"{written} is {gap:.2f} m from the operating area's "
                                     f"{_FACES[axis][face]} ({'xyz'[axis]} = {value + origin[axis]:g}); it must be "
                                     f"at least {need:.2f} m inside (robot radius {mission.robot_radius_m:g} m "
                                     f"+ {LEAST_CLEARANCE_M:g} m)"))
    return problems


def _rounded(point) -> list[float]:
    """A point as a user wrote it, to the millimetre (Python's round: 1e308 stays 1e308)."""
    return [round(float(v), 3) for v in point]


def check_in_bounds(mission: Mission, bounds_min, bounds_max, source: str = "mission") -> None:
    """`bounds_problems` as one `MissionError`, for a mission flown in given (default) bounds."""
    problems = bounds_problems(mission, bounds_min, bounds_max)
    if problems:
        raise MissionError(problems, source)


def _number(value, path, problems, positive=False, non_negative=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        problems.append((path, f"must be a finite number, got {value!r}"))
        return None
    if positive and value <= 0:
        problems.append((path, f"must be positive, got {value}"))
        return None
    if non_negative and value < 0:
        problems.append((path, f"must not be negative, got {value}"))
        return None
    return float(value)


def _point3(value, path, problems):
    if not isinstance(value, list) or len(value) != 3:
        problems.append((path, f"must be [x, y, z] in metres (ENU), got {value!r}"))
        return None
    nums = [_number(v, f"{path}[{i}]", problems) for i, v in enumerate(value)]
    return None if any(n is None for n in nums) else np.array(nums)


def parse_mission(data, source: str = "mission", home: tuple[float, float, float] | None = None,
                  planners: list[str] | None = None) -> Mission:
    """Validate a decoded `trilha-mission/1` object. Raises MissionError listing every problem."""
    problems: list[tuple[str, str]] = []
    if not isinstance(data, dict):
        raise MissionError([("", "a mission must be a JSON object")], source)
    known = {"format", "name", "waypoints", "bounds", "planner", "replanner", "speed_m_s", "robot_radius_m",
             "risk_zone_m", "horizon_m", "takeoff_altitude_m", "end", "on_unreachable", "origin"}
    for key in data:
        if key not in known:
            problems.append((key, f"unknown field (expected one of: {', '.join(sorted(known))})"))
    if data.get("format") != MISSION_FORMAT:
        problems.append(("format", f"must be {MISSION_FORMAT!r}, got {data.get('format')!r}"))
    # `origin`: where the autopilot's local origin is in the frame the local waypoints and
    # bounds are written in (a world's coordinates, for a vehicle that booted elsewhere);
    # they are shifted into the autopilot's frame. Global waypoints need no shift.
    origin = np.zeros(3)
    if "origin" in data:
        parsed = _point3(data["origin"], "origin", problems)
        if parsed is not None:
            origin = parsed
    waypoints = []
    raw = data.get("waypoints")
    if not isinstance(raw, list) or not raw:
        problems.append(("waypoints", "must be a non-empty list"))
        raw = []
    for i, wp in enumerate(raw):
        path = f"waypoints[{i}]"
        if isinstance(wp, dict):
            if set(wp) - {"lat", "lon", "alt"} or not {"lat", "lon", "alt"} <= set(wp):
                problems.append((path, "a global waypoint is {\"lat\", \"lon\", \"alt\"} (degrees, degrees, m AMSL)"))
                continue
            lat = _number(wp["lat"], f"{path}.lat", problems)
            lon = _number(wp["lon"], f"{path}.lon", problems)
            alt = _number(wp["alt"], f"{path}.alt", problems)
            if lat is not None and not -90 <= lat <= 90:
                problems.append((f"{path}.lat", f"must be within -90..90, got {lat}"))
                continue
            if lon is not None and not -180 <= lon <= 180:
                problems.append((f"{path}.lon", f"must be within -180..180, got {lon}"))
                continue
            if None in (lat, lon, alt):
                continue
            if home is None:
                problems.append((path, "global waypoints need the vehicle's home position (not known yet)"))
                continue
            waypoints.append((i, geodetic_to_enu(lat, lon, alt, home)))
        else:
            p = _point3(wp, path, problems)
            if p is not None:
                waypoints.append((i, p - origin))
    bounds_min = bounds_max = None
    if "bounds" in data:
        b = data["bounds"]
        if not isinstance(b, dict) or set(b) != {"min", "max"}:
            problems.append(("bounds", "must be {\"min\": [x, y, z], \"max\": [x, y, z]}"))
        else:
            lo, hi = _point3(b["min"], "bounds.min", problems), _point3(b["max"], "bounds.max", problems)
            if lo is not None and hi is not None:
                lo, hi = lo - origin, hi - origin
                if np.any(lo >= hi):
                    problems.append(("bounds", "min must be below max on every axis"))
                else:
                    bounds_min, bounds_max = tuple(lo), tuple(hi)
    values = {}
    for key, kind in (("speed_m_s", "positive"), ("robot_radius_m", "positive"), ("horizon_m", "positive"),
                      ("risk_zone_m", "non_negative"), ("takeoff_altitude_m", "positive")):
        if key in data:
            values[key] = _number(data[key], key, problems, positive=kind == "positive",
                                  non_negative=kind == "non_negative")
    if "speed_m_s" in values and values["speed_m_s"] is not None and values["speed_m_s"] > 10:
        problems.append(("speed_m_s", f"{values['speed_m_s']} m/s is beyond what the companion flies (10)"))
    for key in ("planner", "replanner"):
        if key in data:
            if not isinstance(data[key], str):
                problems.append((key, "must be a planner name"))
            elif planners is not None and data[key] not in planners:
                problems.append((key, f"unknown planner {data[key]!r} (available: {', '.join(planners)})"))
    end = data.get("end", "land")
    if end not in END_ACTIONS:
        problems.append(("end", f"must be one of {', '.join(END_ACTIONS)}, got {end!r}"))
    on_unreachable = data.get("on_unreachable", "land")
    if on_unreachable not in UNREACHABLE_ACTIONS:
        problems.append(("on_unreachable", f"must be one of {', '.join(UNREACHABLE_ACTIONS)}, got {on_unreachable!r}"))
    if "name" in data and not isinstance(data["name"], str):
        problems.append(("name", "must be a string"))
    if bounds_min is not None:
        radius = values.get("robot_radius_m") or Mission.robot_radius_m  # (None when it was wrong)
        problems += bounds_problems(Mission(waypoints=tuple(wp for _, wp in waypoints), robot_radius_m=radius,
                                            origin_enu=tuple(origin)), bounds_min, bounds_max,
                                    [i for i, _ in waypoints])
    if problems:
        raise MissionError(problems, source)
    return Mission(
        waypoints=tuple(wp for _, wp in waypoints), bounds_min=bounds_min, bounds_max=bounds_max,
        planner=data.get("planner", "astar"), replanner=data.get("replanner", "astar"),
        **{k: v for k, v in values.items() if v is not None}, end=end, on_unreachable=on_unreachable,
        name=data.get("name", ""), origin_enu=tuple(origin),
    )


def parse_qgc_plan(data, source: str, home: tuple[float, float, float]) -> Mission:
    """A QGroundControl `.plan`: takeoff, waypoints, land or return to launch (others refused)."""
    problems: list[tuple[str, str]] = []
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise MissionError([("fileType", "a QGC plan has \"fileType\": \"Plan\"")], source)
    items = data.get("mission", {}).get("items") if isinstance(data.get("mission"), dict) else None
    if not isinstance(items, list) or not items:
        raise MissionError([("mission.items", "must be a non-empty list")], source)
    waypoints, end, takeoff = [], "hold", None
    for i, item in enumerate(items):
        path = f"mission.items[{i}]"
        if not isinstance(item, dict) or item.get("type") != "SimpleItem":
            problems.append((path, "only SimpleItem entries are supported"))
            continue
        cmd, params = item.get("command"), item.get("params")
        if not isinstance(params, list) or len(params) != 7:
            problems.append((f"{path}.params", "must hold 7 numbers"))
            continue
        lat, lon, alt = params[4], params[5], params[6]
        frame = item.get("frame", 3)
        if cmd in (_NAV_TAKEOFF, _NAV_WAYPOINT):
            if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (lat, lon, alt)):
                problems.append((f"{path}.params", "latitude, longitude and altitude must be numbers"))
                continue
            amsl = alt if frame == 0 else home[2] + alt  # frame 3 (relative altitude) is QGC's default
            if cmd == _NAV_TAKEOFF:
                takeoff = float(amsl - home[2])
            else:
                waypoints.append(geodetic_to_enu(lat, lon, amsl, home))
        elif cmd == _NAV_LAND:
            end = "land"
        elif cmd == _NAV_RTL:
            end = "return"
        else:
            problems.append((f"{path}.command", f"MAVLink command {cmd} is not supported (takeoff, waypoint, "
                                                f"land, return to launch are)"))
    if not waypoints and not problems:
        problems.append(("mission.items", "no waypoints"))
    if problems:
        raise MissionError(problems, source)
    return Mission(waypoints=tuple(waypoints), takeoff_altitude_m=takeoff, end=end, name=Path(source).stem)


def load_mission(path: str | Path, home: tuple[float, float, float] | None = None,
                 planners: list[str] | None = None, origin=None) -> Mission:
    """A mission file: `.plan` (QGC) or `trilha-mission/1` JSON. `origin`, unless the mission
    sets its own, shifts its local waypoints (see the mission's `origin`)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MissionError([("", "no such file")], str(p)) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MissionError([("", f"cannot be read as JSON ({exc})")], str(p)) from None
    if p.suffix == ".plan" or (isinstance(data, dict) and data.get("fileType") == "Plan"):
        if home is None:
            raise MissionError([("", "a .plan is in latitude/longitude: the vehicle's home is needed")], str(p))
        return parse_qgc_plan(data, str(p), home)
    if origin is not None and isinstance(data, dict) and "origin" not in data:
        data = {**data, "origin": [float(v) for v in origin]}
    return parse_mission(data, str(p), home, planners)
