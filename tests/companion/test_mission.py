"""Mission files: trilha-mission/1 and QGC .plan; bad ones refused with every problem listed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.mission import MissionError, load_mission, parse_mission, parse_qgc_plan
from mapping.frames import geodetic_to_enu

HOME = (47.397742, 8.545594, 488.0)
GOOD = {"format": "trilha-mission/1", "name": "two legs",
        "waypoints": [[10.0, 5.0, 1.5], {"lat": 47.397742 + 9 / 111320.0, "lon": 8.545594, "alt": 490.0}],
        "bounds": {"min": [-5, 0, 0], "max": [20, 10, 5]}, "planner": "rrtconnect", "replanner": "astar",
        "speed_m_s": 1.5, "risk_zone_m": 0.5, "end": "return"}


def test_a_good_mission():
    m = parse_mission(GOOD, home=HOME, planners=["astar", "rrtconnect"])
    assert len(m.waypoints) == 2 and m.end == "return" and m.speed_m_s == 1.5
    np.testing.assert_allclose(m.waypoints[1], [0.0, 9.0, 2.0], atol=0.05)


def test_every_problem_is_listed_by_field():
    bad = dict(GOOD, format="x", speed_m_s=-1, end="explode", planner="teleport", colour="red",
               waypoints=[[1, 2], [30.0, 5.0, 1.0], {"lat": 95, "lon": 0, "alt": 1}])
    with pytest.raises(MissionError) as info:
        parse_mission(bad, "m.json", home=HOME, planners=["astar"])
    fields = [f for f, _ in info.value.problems]
    for expected in ("format", "speed_m_s", "end", "planner", "colour", "waypoints[0]", "waypoints[1]",
                     "waypoints[2].lat"):
        assert expected in fields, (expected, info.value.problems)
    assert str(info.value).startswith("m.json: ")


def test_waypoints_keep_clear_of_the_floor_ceiling_and_sides():
    """The faces of the operating area are obstacles: a waypoint nearer one than the robot
    radius plus 0.1 m is refused, naming the face; a far-off one names the area."""
    near = dict(GOOD, waypoints=[[10.0, 5.0, 0.2], [19.8, 5.0, 2.0], [10.0, 5.0, 4.55], [1e308, 0, 1]])
    with pytest.raises(MissionError) as info:
        parse_mission(near, home=HOME)
    text = str(info.value)
    for expected in ("waypoints[0]: [10.0, 5.0, 0.2] is 0.20 m from the operating area's floor (z = 0)",
                     "waypoints[1]: [19.8, 5.0, 2.0] is 0.20 m from the operating area's east side (x = 20)",
                     "waypoints[2]: [10.0, 5.0, 4.55] is 0.45 m from the operating area's ceiling (z = 5)",
                     "waypoints[3]: [1e+308, 0.0, 1.0] is outside the operating area"):
        assert expected in text, text
    assert parse_mission(dict(GOOD, waypoints=[[10.0, 5.0, 0.5]]), home=HOME).waypoints[0][2] == 0.5
    from companion.mission import check_in_bounds

    m = parse_mission(dict(GOOD, waypoints=[[10.0, 5.0, 0.35]], robot_radius_m=0.1), home=HOME)
    check_in_bounds(m, (-25, -25, 0), (25, 25, 8))  # a smaller robot may fly lower
    with pytest.raises(MissionError, match="floor"):
        check_in_bounds(dict_mission := parse_mission({"format": "trilha-mission/1", "waypoints": [[0, 0, 0.2]]}),
                        (-25, -25, 0), (25, 25, 8))
    assert dict_mission.bounds_min is None


def test_global_waypoints_need_a_home():
    with pytest.raises(MissionError, match="home"):
        parse_mission(dict(GOOD, bounds={"min": [-50, -50, -5], "max": [50, 50, 20]}))


def test_qgc_plan_import(tmp_path):
    lat, lon = HOME[0], HOME[1]
    plan = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"items": [
                {"type": "SimpleItem", "command": 22, "frame": 3, "params": [0, 0, 0, None, lat, lon, 2.0]},
                {"type": "SimpleItem", "command": 16, "frame": 3,
                 "params": [0, 0, 0, None, lat, lon + 10 / 75000.0, 2.0]},
                {"type": "SimpleItem", "command": 21, "frame": 3, "params": [0, 0, 0, None, lat, lon, 0]},
            ]}}
    path = tmp_path / "survey.plan"
    path.write_text(json.dumps(plan))
    m = load_mission(path, home=HOME)
    assert m.takeoff_altitude_m == pytest.approx(2.0) and m.end == "land" and len(m.waypoints) == 1
    np.testing.assert_allclose(m.waypoints[0], geodetic_to_enu(lat, lon + 10 / 75000.0, 490.0, HOME))
    plan["mission"]["items"].append({"type": "SimpleItem", "command": 183, "frame": 3, "params": [0] * 7})
    with pytest.raises(MissionError, match="183 is not supported"):
        parse_qgc_plan(plan, "p.plan", HOME)


def test_unreadable_files(tmp_path):
    with pytest.raises(MissionError, match="no such file"):
        load_mission(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{oops")
    with pytest.raises(MissionError, match="cannot be read as JSON"):
        load_mission(bad)


def test_origin_shifts_local_waypoints_and_bounds_into_the_autopilots_frame(tmp_path):
    bounds = {"min": [-5, 0, 0], "max": [20, 20, 5]}
    m = parse_mission(dict(GOOD, origin=[2.0, 4.0, 0.0], bounds=bounds), home=HOME)
    np.testing.assert_allclose(m.waypoints[0], [8.0, 1.0, 1.5])  # written in the world's frame
    np.testing.assert_allclose(m.waypoints[1], [0.0, 9.0, 2.0], atol=0.05)  # global: already the autopilot's
    assert m.bounds_min == (-7.0, -4.0, 0.0) and m.bounds_max == (18.0, 16.0, 5.0)
    with pytest.raises(MissionError, match=r"waypoints\[1\]: \[2.0, 13.0, 2.0\] is outside the operating area"):
        parse_mission(dict(GOOD, origin=[2.0, 4.0, 0.0]), home=HOME)  # y 9 from home is y 13 in the world
    assert m.origin_enu == (2.0, 4.0, 0.0)
    with pytest.raises(MissionError) as info:
        parse_mission(dict(GOOD, origin=[1, "x"]), home=HOME)
    assert [f for f, _ in info.value.problems] == ["origin"]
    path = tmp_path / "m.json"
    path.write_text(json.dumps(dict(GOOD, bounds=bounds)))
    shifted = load_mission(path, home=HOME, origin=[2.0, 4.0, 0.0])
    np.testing.assert_allclose(shifted.waypoints[0], [8.0, 1.0, 1.5])
    path.write_text(json.dumps(dict(GOOD, origin=[0, 0, 0], bounds=bounds)))  # its own origin wins
    np.testing.assert_allclose(load_mission(path, home=HOME, origin=[2.0, 4.0, 0.0]).waypoints[0], [10.0, 5.0, 1.5])


def test_fly_origin_option():
    from companion.cli import UserError
    from companion.fly_cli import _with_origin

    body = json.loads(_with_origin(json.dumps(GOOD).encode(), "2,4,0", "m.json"))
    assert body["origin"] == [2.0, 4.0, 0.0] and body["waypoints"] == GOOD["waypoints"]
    with pytest.raises(UserError, match="global"):
        _with_origin(json.dumps({"fileType": "Plan", "mission": {"items": []}}).encode(), "2,4,0", "m.plan")
    with pytest.raises(UserError, match="contradicts"):
        _with_origin(json.dumps(dict(GOOD, origin=[1, 1, 0])).encode(), "2,4,0", "m.json")
    with pytest.raises(UserError, match="X,Y,Z"):
        _with_origin(json.dumps(GOOD).encode(), "2,4", "m.json")
