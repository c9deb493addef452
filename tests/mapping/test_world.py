"""World files: every malformed file gets one clear error naming the file and the field."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mapping import WorldError, load_world, parse_world, resolve_world, scenarios

BASE = {
    "format": "trilha-world/1",
    "name": "t",
    "dims": 3,
    "bounds": {"min": [0, 0, 0], "max": [10, 10, 5]},
    "resolution": 0.1,
    "robot_radius": 0.3,
    "start": [1, 1, 1],
    "goal": [9, 9, 1],
    "obstacles": [
        {"type": "box", "min": [4, 0, 0], "max": [5, 8, 5]},
        {"type": "cylinder", "center": [7, 7], "radius": 0.5, "z": [0, 5]},
        {"type": "sphere", "center": [2, 8, 2], "radius": 0.5},
    ],
}


def _with(path, value):
    data = copy.deepcopy(BASE)
    target = data
    keys = path.split(".")
    for key in keys[:-1]:
        target = target[int(key)] if key.isdigit() else target[key]
    last = keys[-1]
    if value is _DELETE:
        del target[last]
    elif last.isdigit():
        target[int(last)] = value
    else:
        target[last] = value
    return data


_DELETE = object()


@pytest.mark.parametrize("name", scenarios.names())
def test_builtin_worlds_load(name):
    w = resolve_world(name)
    assert w.dims in (2, 3)
    assert not w.collides(w.start)[0] and not w.collides(w.goal)[0]


@pytest.mark.parametrize(
    "path,value,field,words",
    [
        ("format", "trilha-world/2", "format", "trilha-world/1"),
        ("dims", 4, "dims", "2 or 3"),
        ("bounds.min", [0, 0], "bounds.min", "3 numbers"),
        ("bounds.max", [10, 10, -1], "bounds", "below max"),
        ("resolution", 0, "resolution", "positive"),
        ("resolution", "fine", "resolution", "number"),
        ("robot_radius", -1, "robot_radius", "negative"),
        ("start", [1, 1], "start", "3 numbers"),
        ("start", [1, 1, "a"], "start[2]", "number"),
        ("start", [11, 1, 1], "start", "outside bounds"),
        ("goal", [4.5, 4, 1], "goal", "inside an obstacle"),
        ("goal", [5.2, 4, 1], "goal", "inside an obstacle"),  # within the robot radius
        ("obstacles.0.type", "pyramid", "obstacles[0].type", "unknown obstacle type"),
        ("obstacles.0.min", [6, 0, 0], "obstacles[0]", "above max"),
        ("obstacles.1.radius", -0.5, "obstacles[1].radius", "negative"),
        ("obstacles.1.z", [5, 0], "obstacles[1].z", "above top"),
        ("obstacles.2.center", [2, 8], "obstacles[2].center", "3 numbers"),
        ("obstacles", {"type": "box"}, "obstacles", "list"),
        ("bounds", _DELETE, "bounds", "missing"),
        ("obstacle", [], "obstacle", "unknown field"),
        ("obstacles.0.radius", 1.0, "obstacles[0].radius", "unknown field"),
        ("bounds.centre", [1, 1, 1], "bounds.centre", "unknown field"),
    ],
)
def test_malformed_world_names_file_and_field(tmp_world, path, value, field, words):
    file = tmp_world(_with(path, value))
    with pytest.raises(WorldError) as info:
        load_world(file)
    message = str(info.value)
    assert message.startswith(f"{file}: {field}"), message
    assert words in message
    assert "\n" not in message


def test_not_json_and_missing_file(tmp_world, tmp_path):
    with pytest.raises(WorldError, match="not valid JSON .line 1"):
        load_world(tmp_world("{not json"))
    with pytest.raises(WorldError, match="no such file"):
        load_world(tmp_path / "absent.json")
    with pytest.raises(WorldError, match="top level must be a JSON object"):
        load_world(tmp_world("[1, 2]"))


def test_2d_rules():
    data = {
        "format": "trilha-world/1", "dims": 2, "bounds": {"min": [0, 0], "max": [10, 10]},
        "resolution": 1, "robot_radius": 0.5, "start": [1, 1], "goal": [9, 9],
        "obstacles": [{"type": "sphere", "center": [5, 5, 1], "radius": 1}],
    }
    with pytest.raises(WorldError, match=r"obstacles\[0\].type: spheres are not used in 2D"):
        parse_world(data, "x.json")
    data["obstacles"] = [{"type": "cylinder", "center": [5, 5], "radius": 1, "z": [0, 1]}]
    with pytest.raises(WorldError, match=r"obstacles\[0\].z: 2D cylinders are discs"):
        parse_world(data, "x.json")


def test_clearance_matches_geometry():
    w = parse_world(BASE, "t")
    # box face at x = 4, cylinder surface at distance 0.5 from (7, 7), sphere around (2, 8, 2)
    pts = np.array([[3.0, 4.0, 1.0], [4.5, 4.0, 1.0], [7.0, 8.0, 2.0], [2.0, 8.0, 3.0]])
    np.testing.assert_allclose(w.clearance(pts), [1.0, -0.5, 0.5, 0.5], atol=1e-12)
    assert list(w.collides(pts)) == [False, True, False, False]
    assert w.collides(np.array([[3.7, 4.0, 1.0]]))[0]  # exactly robot_radius away: boundary is inside


def test_unknown_world_name_lists_builtins():
    with pytest.raises(WorldError, match="indoor-unstructured-3d"):
        resolve_world("no-such-world")


def test_dynamic_obstacles_move_and_bounce():
    w = resolve_world("indoor-dynamic-3d")
    dyn = w.dynamic_obstacles[0]
    np.testing.assert_allclose(dyn.position_at(0.0, w.bounds_min, w.bounds_max), dyn.position_m)
    p1 = dyn.position_at(1.0, w.bounds_min, w.bounds_max)
    np.testing.assert_allclose(p1, dyn.position_m + dyn.velocity_m_s)
    # after long enough it has bounced and stays inside the bounds by its radius
    for t in np.linspace(0, 60, 241):
        p = dyn.position_at(t, w.bounds_min, w.bounds_max)
        assert np.all(p >= w.bounds_min + dyn.shape.radius - 1e-9)
        assert np.all(p <= w.bounds_max - dyn.shape.radius + 1e-9)
    linear = resolve_world("dynamic-up-2d").dynamic_obstacles[0]
    np.testing.assert_allclose(linear.position_at(100.0, np.zeros(2), np.full(2, 50.0)),
                               linear.position_m + 100 * linear.velocity_m_s)
