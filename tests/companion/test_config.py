"""The companion's `--config` file and prior maps."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.config import ConfigError, check_config, load_config
from companion.flight import FlightConfig
from tests.companion.test_plan_cli import trilha


def test_toml_settings_reach_the_flight_config(tmp_path):
    path = tmp_path / "companion.toml"
    path.write_text('setpoint_rate_hz = 30\nplan_time_limit_s = 1.5\nmax_plan_failures = 5\n'
                    'fallback_planner = "prm"\nlow_battery = 0.25\n')
    settings = load_config(path, ["astar", "prm", "rrtconnect"])
    config = FlightConfig((0, 0, 0), (10, 10, 3), **settings)
    assert (config.setpoint_rate_hz, config.plan_time_limit_s, config.max_plan_failures) == (30.0, 1.5, 5)
    assert config.fallback_planner == "prm" and config.low_battery == 0.25
    assert isinstance(config.max_plan_failures, int)


def test_switches_take_true_or_false_only():
    assert check_config({"outlier_filter_process": False}) == {"outlier_filter_process": False}
    with pytest.raises(ConfigError) as err:
        check_config({"outlier_filter_process": 1}, "c.toml")
    assert err.value.problems == [("outlier_filter_process", "must be true or false, got 1")]


def test_every_problem_is_listed_by_setting():
    with pytest.raises(ConfigError) as err:
        check_config({"speed_m_s": 2.0, "setpoint_rate_hz": -1, "low_battery": 1.5, "max_plan_failures": 2.5,
                      "fallback_planner": "warp", "wings": 2, "plan_time_limit_s": "fast"},
                     "c.toml", ["astar"])
    fields = [f for f, _ in err.value.problems]
    assert fields == ["speed_m_s", "setpoint_rate_hz", "low_battery", "max_plan_failures", "fallback_planner",
                      "wings", "plan_time_limit_s"]
    assert "per mission" in str(err.value) and "c.toml" in str(err.value)


def test_bad_config_and_prior_files_are_one_clear_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("setpoint_rate_hz = [")
    out = trilha("serve", "--config", str(bad))
    assert out.returncode == 2 and "bad.toml" in out.stderr and "TOML" in out.stderr
    assert "Traceback" not in out.stderr
    out = trilha("serve", "--prior-map", str(tmp_path / "missing.ply"))
    assert out.returncode == 2 and "prior map" in out.stderr and "Traceback" not in out.stderr


def test_a_prior_world_marks_its_solids_and_the_sensors_can_clear_them():
    from mapping import VoxelMap
    from mapping.prior import prior_points
    from mapping.resolve import resolve_world

    world = resolve_world("indoor-simple-3d")
    points = prior_points(world.path, 0.1)
    vmap = VoxelMap(world.bounds_min, world.bounds_max, 0.1)
    marked = vmap.add_prior(points)
    assert marked > 1000
    wall = np.array([[6.2, 5.0, 3.0]])  # inside the pass-under wall
    assert vmap.state(wall)[0] == 1 and vmap.state([[3.0, 5.0, 1.0]])[0] == -1
    for _ in range(20):  # rays through the wall's voxel: seen free often enough, the prior gives way
        vmap.insert_points(np.array([[8.0, 5.0, 3.0]]), [4.0, 5.0, 3.0])
    assert vmap.state(wall)[0] == 0


def test_tracking_and_guard_settings_are_checked():
    from companion.config import ConfigError, check_config

    ok = check_config({"max_tracking_margin_m": 0.3, "tracking_correction_gain": 0.0, "guard": False})
    assert ok == {"max_tracking_margin_m": 0.3, "tracking_correction_gain": 0.0, "guard": False}
    try:
        check_config({"tracking_correction_gain": 9, "guard_trip_margin_m": -1, "guard": "no"})
    except ConfigError as exc:
        text = str(exc)
    else:
        raise AssertionError("accepted")
    assert "tracking_correction_gain: must be at most 3" in text
    assert "guard_trip_margin_m: must not be negative" in text and "guard: must be true or false" in text


def test_unseen_shadows_may_be_turned_off_but_not_made_negative_or_huge(tmp_path):
    from companion.config import ConfigError, load_config

    off = tmp_path / "off.toml"
    off.write_text("unseen_shadow_m = 0\n")
    assert load_config(off)["unseen_shadow_m"] == 0.0
    for bad, words in (("-0.1", "must not be negative"), ("5", "must be at most 1")):
        path = tmp_path / "bad.toml"
        path.write_text(f"unseen_shadow_m = {bad}\n")
        with pytest.raises(ConfigError, match=words):
            load_config(path)


def test_the_horizontal_correction_is_one_of_its_modes():
    assert check_config({"horizontal_correction": "keyframes"}) == {"horizontal_correction": "keyframes"}
    with pytest.raises(ConfigError) as err:
        check_config({"horizontal_correction": "icp"}, "c.toml")
    assert err.value.problems == [("horizontal_correction", "must be one of auto, keyframes, none, got 'icp'")]
