"""`--config FILE`: the companion's own settings (TOML or JSON), checked field by field.

A config file tunes how the companion flies any mission: setpoint rate, time limits,
failsafe thresholds, acceleration limits, margins, map resolution, a prior map. What a
mission says for itself (planners, speed, radius, risk zone, horizon, take-off altitude,
bounds, what to do at the end or when the goal is unreachable) belongs in the mission and
is refused here, so that one setting never has two sources.

Example (TOML):

    setpoint_rate_hz = 20
    plan_time_limit_s = 1.5
    low_battery = 0.25
    fallback_planner = "rrtconnect"
    prior_map = "building.json"
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

MISSION_FIELDS = {"bounds_min", "bounds_max", "planner", "replanner", "speed_m_s", "robot_radius_m", "risk_zone_m",
                  "horizon_m", "takeoff_altitude_m", "unreachable_action"}
NON_NEGATIVE = {"dynamic_margin_m", "tracking_margin_m", "seed", "max_tracking_margin_m", "tracking_correction_gain",
                "tracking_correction_integral_gain", "guard_trip_margin_m", "unseen_shadow_m",
                "blind_sweep_cost_per_m", "area_room_en_route_m"}  # (0: off)
AT_MOST = {"tracking_correction_gain": 3.0, "tracking_correction_integral_gain": 2.0, "max_tracking_margin_m": 2.0,
           "guard_lookahead_s": 3.0, "unseen_shadow_m": 1.0, "area_room_en_route_m": 2.0}  # beyond these the outer loop oscillates or nothing fits the margin
SHARES = {"low_battery"}  # 0..1
EXTRA_FIELDS = {"prior_map": str}  # not FlightConfig fields: read by the service
CHOICES = {"horizontal_correction": ("auto", "keyframes", "none")}


class ConfigError(ValueError):
    def __init__(self, source: str, problems: list[tuple[str, str]]):
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(f"{k}: {p}" for k, p in problems))


def tunable_fields() -> dict[str, type]:
    from companion.flight import FlightConfig

    out = {}
    for f in dataclasses.fields(FlightConfig):
        if f.name not in MISSION_FIELDS:
            default = f.default
            out[f.name] = type(default) if default is not None and default is not dataclasses.MISSING else float
    return out


def load_config(path: str | Path, planners: list[str] | None = None) -> dict:
    """The settings of a `.toml` or `.json` file as a dict; ConfigError listing every problem."""
    p = Path(path)
    source = str(p)
    if not p.is_file():
        raise ConfigError(source, [("", "no such file")])
    try:
        text = p.read_text()
        data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(source, [("", f"not valid {'TOML' if p.suffix.lower() == '.toml' else 'JSON'}: {exc}")])
    return check_config(data, source, planners)


def check_config(data, source: str = "config", planners: list[str] | None = None) -> dict:
    if not isinstance(data, dict):
        raise ConfigError(source, [("", "must be a table / object of settings")])
    fields = tunable_fields()
    problems: list[tuple[str, str]] = []
    out: dict = {}
    for key, value in data.items():
        if key in MISSION_FIELDS:
            problems.append((key, "is set per mission, not in the companion's config"))
            continue
        kind = fields.get(key) or EXTRA_FIELDS.get(key)
        if kind is None:
            problems.append((key, f"unknown setting (known: {', '.join(sorted([*fields, *EXTRA_FIELDS]))})"))
            continue
        if kind is bool:
            if not isinstance(value, bool):
                problems.append((key, f"must be true or false, got {value!r}"))
            else:
                out[key] = value
            continue
        if kind is str:
            if not isinstance(value, str):
                problems.append((key, f"must be a string, got {value!r}"))
                continue
            if key in CHOICES and value not in CHOICES[key]:
                problems.append((key, f"must be one of {', '.join(CHOICES[key])}, got {value!r}"))
                continue
            if key == "fallback_planner" and value and planners is not None and value not in planners:
                problems.append((key, f"unknown planner {value!r} (available: {', '.join(planners)})"))
                continue
            out[key] = value
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            problems.append((key, f"must be a finite number, got {value!r}"))
            continue
        if kind is int and value != int(value):
            problems.append((key, f"must be a whole number, got {value}"))
            continue
        if key in NON_NEGATIVE:
            if value < 0:
                problems.append((key, f"must not be negative, got {value}"))
                continue
        elif value <= 0:
            problems.append((key, f"must be positive, got {value}"))
            continue
        if key in AT_MOST and value > AT_MOST[key]:
            problems.append((key, f"must be at most {AT_MOST[key]:g}, got {value}"))
            continue
        if key in SHARES and value >= 1:
            problems.append((key, f"is a share of the battery, 0..1, got {value}"))
            continue
        out[key] = int(value) if kind is int else float(value)
    if problems:
        raise ConfigError(source, problems)
    return out
