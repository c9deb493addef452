"""The SITL's pure parts: dynamics, modes, camera, referee, and the sensor wire format."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping import parse_world
from mapping.sensor_wire import (DepthFrame, Detection, Detections, WireError, decode_payload, encode_depth,
                                 encode_detections, parse_header)
from sitl.autopilot import ACCEPTED, DENIED, HOLD, OFFBOARD, Autopilot
from sitl.camera import DepthCamera
from sitl.referee import Referee
from sitl.vehicle import Setpoint, VehicleState

DT = 0.004


def wall_world(dynamic=()):
    return parse_world({
        "format": "trilha-world/1", "name": "wall", "dims": 3,
        "bounds": {"min": [0, 0, 0], "max": [20, 10, 5]}, "resolution": 0.1, "robot_radius": 0.3,
        "start": [2, 5, 1.5], "goal": [18, 5, 1.5],
        "obstacles": [{"type": "box", "min": [10, 0, 0], "max": [10.5, 10, 5]}],
        "dynamic_obstacles": list(dynamic),
    }, "wall")


def fly(ap, seconds, sp=None):
    for i in range(int(seconds / DT)):
        if sp is not None and i % 10 == 0:
            ap.offboard_setpoint(sp)
        ap.update(DT)


def test_takeoff_hover_and_tracking_limits():
    ap = Autopilot(np.array([2.0, 5.0, 1.5]))
    assert ap.takeoff() == DENIED  # not armed
    assert ap.arm(True) == ACCEPTED and ap.takeoff() == ACCEPTED
    fly(ap, 6)
    assert ap.mode == HOLD and abs(ap.state.position_m[2] - 1.5) < 0.1
    assert ap.arm(False) == DENIED  # flying
    sp = Setpoint(position_m=np.array([8.0, 5.0, 1.5]))
    ap.offboard_setpoint(sp)
    assert ap.set_mode(OFFBOARD) == ACCEPTED
    speeds, tilts = [], []
    for i in range(int(8 / DT)):
        if i % 10 == 0:
            ap.offboard_setpoint(sp)
        ap.update(DT)
        speeds.append(np.linalg.norm(ap.state.velocity_m_s[:2]))
        tilts.append(max(abs(ap.state.roll_rad), abs(ap.state.pitch_rad)))
    assert np.linalg.norm(ap.state.position_m - sp.position_m) < 0.1
    assert max(speeds) <= ap.params.max_speed_m_s * 1.1  # speed limit, not a teleport
    assert math.degrees(max(tilts)) <= ap.params.max_tilt_deg + 1e-6
    assert 0.05 < speeds[int(0.2 / DT)] < max(speeds)  # accelerates over time


def test_velocity_setpoint_and_offboard_loss_falls_back_to_hold():
    ap = Autopilot(np.array([2.0, 5.0, 1.5]))
    ap.arm(True)
    ap.takeoff()
    fly(ap, 5)
    sp = Setpoint(velocity_m_s=np.array([1.0, 0.0, 0.0]), yaw_rad=0.0)
    ap.offboard_setpoint(sp)
    ap.set_mode(OFFBOARD)
    fly(ap, 4, sp)
    assert abs(ap.state.velocity_m_s[0] - 1.0) < 0.05
    x_before = ap.state.position_m[0]
    fly(ap, 1)  # no more setpoints: PX4 falls back to hold after its timeout
    assert ap.mode == HOLD
    fly(ap, 5)
    assert np.linalg.norm(ap.state.velocity_m_s) < 0.1  # stopped near where the stream ended
    assert abs(ap.state.position_m[0] - x_before) < 1.0
    assert any("lost" in e.text for e in ap.events)


def test_battery_drains_with_flight():
    ap = Autopilot(np.array([2.0, 5.0, 1.5]))
    fly(ap, 10)
    idle = ap.battery.used_mah
    ap.arm(True)
    ap.takeoff()
    fly(ap, 10)
    assert ap.battery.used_mah - idle > 5 * idle
    assert ap.battery.voltage_v < ap.battery.params.voltage_full_v


def test_depth_camera_sees_the_wall_at_its_distance():
    cam = DepthCamera(wall_world(), rng=np.random.default_rng(0), outlier_share=0.0, noise=(0.0, 0.0))
    state = VehicleState(position_m=np.array([4.0, 5.0, 1.5]))  # yaw 0: looking east, at the wall
    depth = cam.render(cam.pose(state), 0.0)
    h, w = depth.shape
    assert depth[h // 2, w // 2] == pytest.approx(5.9, abs=1e-3)  # camera mounted 0.1 m ahead
    assert depth[0, w // 2] == pytest.approx(5.9, abs=1e-3)  # flat wall: same optical depth
    frame, _ = cam.capture(state, 0.0)
    noisy_cam = DepthCamera(wall_world(), rng=np.random.default_rng(1))
    noisy, _ = noisy_cam.capture(state, 0.0)
    err = noisy.depth_m[depth > 0] - depth[depth > 0]
    assert 0 < np.median(np.abs(err)) < 0.2  # noise is there, and small
    assert (np.abs(err) > 1.0).mean() < 0.02  # a few outliers


def test_detections_of_a_moving_obstacle_in_view():
    world = wall_world([{"id": 7, "type": "sphere", "radius": 0.4, "position": [6.0, 2.0, 1.5],
                         "velocity": [0.0, 1.0, 0.0], "start_time": 0.0, "motion": "linear"}])
    cam = DepthCamera(world, rng=np.random.default_rng(0))
    state = VehicleState(position_m=np.array([2.0, 5.0, 1.5]))
    T = cam.pose(state)
    seen = {t: cam.detections(T, t) for t in (0.0, 3.0, 20.0)}
    assert seen[3.0] and seen[3.0][0].id == 7
    np.testing.assert_allclose(seen[3.0][0].position_m, [6.0, 5.0, 1.5])
    assert not seen[20.0]  # it has left the field of view
    depth = cam.render(T, 3.0)
    assert depth[depth.shape[0] // 2, depth.shape[1] // 2] == pytest.approx(3.5, abs=0.02)  # its near side


@pytest.mark.parametrize("name", ["indoor-unstructured-3d", "indoor-dynamic-3d", "forest-3d"])
def test_analytic_renderer_agrees_with_open3d_raycasting(name):
    """The compiled analytic renderer against Open3D's Embree scene, from random free poses."""
    from mapping.resolve import resolve_world

    world = resolve_world(name)
    fast = DepthCamera(world, renderer="analytic")
    reference = DepthCamera(world, renderer="open3d")
    rng = np.random.default_rng(3)
    compared = 0
    while compared < 25:
        p = rng.uniform(world.bounds_min + 0.3, world.bounds_max - 0.3)
        if min(o.distance(p[None])[0] for o in world.obstacles) < 0.3:
            continue  # inside or touching a solid: Embree sees inner faces, the kernel reports contact
        state = VehicleState(position_m=p, yaw_rad=rng.uniform(-math.pi, math.pi),
                             pitch_rad=rng.uniform(-0.3, 0.3), roll_rad=rng.uniform(-0.3, 0.3))
        T, t = fast.pose(state), rng.uniform(0, 30)
        a, b = fast.render(T, t), reference.render(T, t)
        both = (a > 0) & (b > 0)
        assert ((a > 0) != (b > 0)).mean() < 0.01  # silhouettes of tessellated curves may differ
        if both.mean() < 0.1:
            continue  # looking at nothing in range: nothing to compare
        assert np.median(np.abs(a[both] - b[both])) < 0.005
        assert (np.abs(a[both] - b[both]) > 0.05).mean() < 0.01
        compared += 1


def test_unknown_renderer_is_refused():
    with pytest.raises(ValueError, match="renderer"):
        DepthCamera(wall_world(), renderer="gpu")


def _take_off_and_fly_to(world, start, target, seconds: float):
    """Take off at `start`, switch to offboard once up and fly at `target`, refereed: (autopilot, report)."""
    ap = Autopilot(np.array(start, dtype=float))
    ref = Referee(world, ap)
    ap.arm(True)
    ap.takeoff()
    sp = Setpoint(position_m=np.array(target, dtype=float))
    for i in range(int(seconds / DT)):
        if i % 10 == 0:
            ap.offboard_setpoint(sp)
            if ap.mode != OFFBOARD and not ap.crashed and ap.state.position_m[2] > 1.3:
                ap.set_mode(OFFBOARD)
        ap.update(DT)
        ref.check(ap.time_s)
    return ap, ref.report()


def test_referee_catches_a_deliberate_collision():
    ap, report = _take_off_and_fly_to(wall_world(), (8.0, 5.0, 1.5), (12.0, 5.0, 1.5), 15)  # through the wall
    assert report["crashed"] and len(report["collisions"]) == 1
    hit = report["collisions"][0]
    assert 9.6 < hit["position"][0] < 10.0 and hit["with"] == "obstacle"
    assert ap.state.position_m[0] < 10.0 and ap.state.position_m[2] == 0.0  # stopped, fell
    assert report["min_clearance_m"] <= 0
    assert any("COLLISION" in e.text for e in ap.events)


@pytest.mark.parametrize("target, face", [((5.0, 5.0, 0.1), "floor"), ((5.0, 5.0, 4.9), "ceiling"),
                                          ((5.0, 9.9, 1.5), "north side")])
def test_referee_counts_the_bounds_as_walls_but_not_taking_off_or_landing(target, face):
    """Flown into the floor, the ceiling or a side of the operating area, the vehicle
    collides with it; taking off from and landing on the ground are not collisions."""
    world = wall_world()
    _, report = _take_off_and_fly_to(world, (5.0, 5.0, 1.5), target, 12)
    assert len(report["collisions"]) == 1 and report["collisions"][0]["with"] == f"the {face} of the bounds"

    ap = Autopilot(np.array([5.0, 5.0, 1.5]))
    ref = Referee(world, ap)
    ap.arm(True)
    ap.takeoff()
    fly(ap, 8)
    ap.land()
    for _ in range(int(15 / DT)):
        ap.update(DT)
        ref.check(ap.time_s)
    assert ap.state.on_ground and not ref.report()["collisions"]


def _offboard_setpoints(world, start, setpoint_at, seconds: float):
    """Take off at `start`, then fly offboard along `setpoint_at(t)` (a Setpoint), refereed."""
    ap = Autopilot(np.array(start, dtype=float))
    ref = Referee(world, ap)
    ap.arm(True)
    ap.takeoff()
    fly(ap, 6)
    t0 = ap.time_s
    for i in range(int(seconds / DT)):
        if i % 10 == 0:
            ap.offboard_setpoint(setpoint_at(ap.time_s - t0))
            if ap.mode != OFFBOARD:
                ap.set_mode(OFFBOARD)
        ap.update(DT)
        ref.check(ap.time_s)
    return ap, ref.report()


def test_a_slow_touchdown_under_offboard_setpoints_is_a_landing_but_skimming_the_floor_is_not():
    world = wall_world()
    top = 1.5

    def down(t):  # 0.3 m/s, toward a point under the floor
        z = max(top - 0.3 * t, -0.5)
        return Setpoint(position_m=np.array([5.0, 5.0, z]), velocity_m_s=np.array([0.0, 0.0, -0.3 if z > -0.5 else 0.0]))

    ap, report = _offboard_setpoints(world, (5.0, 5.0, 0.0), down, 10)
    assert ap.state.on_ground and not report["collisions"], report["collisions"]

    def skim(t):  # down to 0.2 m, a hover there, then across at 1 m/s
        z = max(top - 0.3 * t, 0.2)
        x = 5.0 + max(0.0, t - 7.0)
        return Setpoint(position_m=np.array([x, 5.0, z]))

    _, report = _offboard_setpoints(world, (5.0, 5.0, 0.0), skim, 11)
    assert [c["with"] for c in report["collisions"]] == ["the floor of the bounds"]
    assert report["collisions"][0]["position"][0] > 5.05  # on the way across, not hovering after the slow descent


def test_sensor_wire_roundtrip_and_errors():
    depth = np.array([[0.0, 1.234], [7.9, np.nan]], dtype=np.float32)
    frame = DepthFrame(12.5, depth, (100.0, 101.0, 0.5, 0.5), np.eye(4), 0.3, 8.0)
    data = encode_depth(frame)
    kind, length = parse_header(data[:12])
    back = decode_payload(kind, data[12:12 + length])
    np.testing.assert_allclose(back.depth_m, [[0.0, 1.234], [7.9, 0.0]], atol=1e-3)
    assert back.time_s == 12.5 and back.intrinsics == pytest.approx((100.0, 101.0, 0.5, 0.5))
    dets = Detections(3.0, (Detection(4, np.array([1.0, 2.0, 3.0]), 0.5),))
    data = encode_detections(dets)
    kind, length = parse_header(data[:12])
    got = decode_payload(kind, data[12:])
    assert got.items[0].id == 4 and got.items[0].radius_m == 0.5
    with pytest.raises(WireError, match="magic"):
        parse_header(b"XXXX" + data[4:12])
    with pytest.raises(WireError, match="version"):
        parse_header(data[:4] + bytes([9]) + data[5:12])
    with pytest.raises(WireError, match="does not hold"):
        decode_payload(kind, data[12:-3])


def test_return_to_launch_comes_home_and_lands():
    ap = Autopilot(np.array([2.0, 5.0, 1.5]))
    ap.arm(True)
    ap.takeoff()
    fly(ap, 5)
    sp = Setpoint(position_m=np.array([7.0, 7.0, 2.0]))
    ap.offboard_setpoint(sp)
    ap.set_mode(OFFBOARD)
    fly(ap, 8, sp)
    assert ap.return_to_launch() == ACCEPTED
    fly(ap, 25)
    assert not ap.armed and ap.state.on_ground
    assert np.linalg.norm(ap.state.position_m[:2] - [2.0, 5.0]) < 0.3


def test_referee_catches_a_moving_obstacle():
    world = wall_world([{"id": 3, "type": "sphere", "radius": 0.5, "position": [5.0, 1.0, 1.5],
                         "velocity": [0.0, 1.0, 0.0], "start_time": 0.0, "motion": "linear"}])
    ap = Autopilot(np.array([5.0, 5.0, 1.5]))
    ref = Referee(world, ap)
    ap.arm(True)
    ap.takeoff()
    for _ in range(int(8 / DT)):
        ap.update(DT)
        ref.check(ap.time_s)
    report = ref.report()
    assert report["crashed"] and report["collisions"][0]["with"] == "moving obstacle 3"
    assert 2.0 < report["collisions"][0]["t_s"] < 4.0  # it arrives after ~3.2 s (4 m at 1 m/s, minus radii)


def test_wind_pushes_and_the_integrator_holds_position():
    from sitl.server import Wind

    ap = Autopilot(np.array([2.0, 5.0, 1.5]))
    ap.arm(True)
    ap.takeoff()
    wind = Wind(np.array([2.0, 0.0, 0.0]), 0.5, np.random.default_rng(0))
    drift = []
    for _ in range(int(30 / DT)):
        ap.update(DT, wind.sample(DT))
        drift.append(ap.state.position_m[0] - 2.0)
    assert max(drift) > 0.05  # the gusts and the wind push it
    assert abs(np.mean(drift[-int(5 / DT):])) < 0.15  # and it holds its point on average


def test_reposition_needs_a_flying_vehicle_and_a_near_target():
    from sitl.autopilot import POSCTL, Sticks

    ap = Autopilot(np.array([2.0, 5.0, 1.5]))
    assert ap.reposition(np.array([4.0, 5.0, 1.5])) == DENIED  # on the ground
    ap.arm(True)
    ap.takeoff()
    fly(ap, 6)
    assert ap.reposition(np.array([50_000.0, 5.0, 1.5])) == DENIED
    assert ap.reposition(np.array([np.nan, 7.0, np.nan])) == ACCEPTED  # keep x and height
    fly(ap, 10)
    np.testing.assert_allclose(ap.state.position_m, [2.0, 7.0, 1.5], atol=0.1)
    assert ap.set_mode(POSCTL) == DENIED  # no sticks yet
    ap.manual_control(Sticks(throttle=1.0))
    assert ap.set_mode(POSCTL) == ACCEPTED
    for _ in range(int(1.0 / DT)):
        ap.manual_control(Sticks(throttle=1.0))
        ap.update(DT)
    assert ap.state.position_m[2] > 2.3  # full throttle climbs


def test_landing_stays_in_land_and_disarms_later_like_px4():
    from sitl.autopilot import LAND, LAND_DISARM_DELAY_S

    ap = Autopilot(np.array([2.0, 5.0, 1.5]))
    assert ap.armable
    ap.arm(True)
    ap.takeoff()
    fly(ap, 5)
    assert ap.land() == ACCEPTED
    landed_at = None
    for _ in range(int(20 / DT)):
        ap.update(DT)
        if landed_at is None and any(e.text == "Landing detected" for e in ap.events):
            landed_at = ap.time_s
        if not ap.armed:
            break
    assert landed_at is not None and not ap.armed
    assert ap.time_s - landed_at >= LAND_DISARM_DELAY_S - DT  # a little after touching down
    assert ap.mode == LAND and not ap.armable  # PX4 stays in LAND ...
    assert ap.arm(True) == DENIED  # ... and will not arm there, saying only this:
    assert ap.events[-1].text == "Arming denied: Resolve system health failures first"
    assert ap.set_mode(HOLD) == ACCEPTED and ap.armable and ap.arm(True) == ACCEPTED


def test_landing_from_offboard_comes_down_where_it_is():
    from sitl.autopilot import LAND

    ap = Autopilot(np.array([2.0, 5.0, 0.0]))
    ap.arm(True)
    ap.takeoff(2.0)
    fly(ap, 6)
    sp = Setpoint(position_m=np.array([8.0, 7.0, 2.0]))
    fly(ap, 0.5, sp)
    assert ap.set_mode(OFFBOARD) == ACCEPTED
    fly(ap, 15, sp)
    assert np.linalg.norm(ap.state.position_m - [8.0, 7.0, 2.0]) < 0.1
    assert ap.land() == ACCEPTED and ap.mode == LAND  # straight from OFFBOARD, no hold between
    fly(ap, 10)
    assert ap.state.on_ground
    assert np.linalg.norm(ap.state.position_m[:2] - [8.0, 7.0]) < 0.1  # not back toward the take-off point


def test_followed_vehicle_from_telemetry():
    from pymavlink.dialects.v20 import common as mavlink

    from sitl.follower import FollowedVehicle

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def decoded(message, sender=mav):
        return mavlink.MAVLink(None).parse_char(message.pack(sender))

    v = FollowedVehicle([2.0, 5.0, 0.0])
    v.on_message(decoded(mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                              mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                              | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, (6 << 16), 4)))
    assert v.armed and v.mode.name == "OFFBOARD" and v.autopilot_id == (1, 1)
    assert v.on_message(decoded(mav.local_position_ned_encode(12_000, 1.0, 3.0, -1.5, 0.5, 0.0, 0.0)))
    np.testing.assert_allclose(v.state.position_m, [5.0, 6.0, 1.5])  # NED (1, 3, -1.5) + origin, in ENU
    np.testing.assert_allclose(v.state.velocity_m_s, [0.0, 0.5, 0.0])
    v.on_message(decoded(mav.attitude_encode(12_010, 0.1, 0.2, 0.0, 0, 0, 0)))  # yaw 0 = north
    assert v.state.roll_rad == pytest.approx(0.1) and v.state.pitch_rad == pytest.approx(-0.2)
    assert v.state.yaw_rad == pytest.approx(math.pi / 2)  # north, in ENU
    assert v.time_s == pytest.approx(12.01) and v.world_time_s == pytest.approx(0.01)
    other = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    assert not v.on_message(decoded(other.local_position_ned_encode(13_000, 50.0, 50.0, -1.0, 0, 0, 0), other))
    np.testing.assert_allclose(v.state.position_m, [5.0, 6.0, 1.5])  # another system's telemetry is not ours
    depth = DepthFrame(1.0, np.ones((2, 2), np.float32), (1, 1, 1, 1), np.eye(4), 0.3, 8.0)
    depth.T_world_camera[:3, 3] = [5.0, 6.0, 1.55]
    local, dets = v.to_local((depth, Detections(1.0, (Detection(3, np.array([7.0, 5.0, 1.0]), 0.3),))))
    np.testing.assert_allclose(local.T_world_camera[:3, 3], [3.0, 1.0, 1.55])
    np.testing.assert_allclose(dets.items[0].position_m, [5.0, 0.0, 1.0])
    assert local.time_s == dets.time_s == pytest.approx(12.01)  # the autopilot's clock
    # What its controller flies to, in its local ENU frame (not the world's), on its clock;
    # a target with no position (a velocity-only setpoint) is not recorded.
    v.on_message(decoded(mav.position_target_local_ned_encode(12_500, 1, 0, 1.0, 3.0, -1.5, 0.2, 0.0, 0.0,
                                                              0, 0, 0, 0, 0)))
    v.on_message(decoded(mav.position_target_local_ned_encode(12_600, 1, 0, float("nan"), 0, 0, 1, 0, 0,
                                                              0, 0, 0, 0, 0)))
    assert v.targets == [[12.5, 3.0, 1.0, 1.5, 0.0, 0.2, 0.0]]


@pytest.mark.parametrize("argv, says", [
    (["--world", "none", "--follow", "udpin:127.0.0.1:14550"], "--follow renders a world"),
    (["--world", "indoor-simple-3d", "--follow", "tcp:127.0.0.1:14550"], "udpin:HOST:PORT"),
    (["--world", "indoor-simple-3d", "--follow", "udpin:127.0.0.1:14550", "--origin", "1,2"], "--origin expects X,Y,Z"),
    (["--world", "indoor-simple-3d", "--follow", "udpin:127.0.0.1:14550", "--sensors", "none"], "sensor client"),
    (["--world", "indoor-simple-3d", "--follow", "udpin:127.0.0.1:14550", "--stale-after", "0"], "--stale-after"),
    (["--world", "indoor-simple-3d", "--truth", "udpin:127.0.0.1:19410"], "--truth is for --follow"),
    (["--world", "indoor-simple-3d", "--follow", "udpin:127.0.0.1:14550", "--truth", "19410"], "udpin:HOST:PORT"),
])
def test_follow_options_are_checked(argv, says, capsys):
    from companion.cli import main

    assert main(["sitl", *argv]) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1


def test_physics_options_are_refused_when_following(capsys):
    from companion.cli import main

    assert main(["sitl", "--world", "indoor-simple-3d", "--follow", "udpin:127.0.0.1:14550", "--speed", "4",
                 "--wind", "1,0,0"]) == 2
    assert "--speed, --wind have no effect with --follow" in capsys.readouterr().err
    assert main(["demo", "--follow", "udpin:127.0.0.1:14550", "--speed", "4"]) == 2
    assert "--speed: Trilha's own SITL only" in capsys.readouterr().err


def test_px4_like_vehicle_reports_the_velocity_its_controller_holds():
    """With the PX4 response, the velocity reported is the biased estimate the controller
    holds, and the reported position moves beyond it by that bias, as PX4 SIH's estimate
    does (what `companion.tracking_error.VelocityBiasEstimator` measures on the wire)."""
    from companion.tracking_error import VelocityBiasEstimator
    from sitl.vehicle import PX4_SIH

    ap = Autopilot(np.array([0.0, 0.0, 2.0]), params=PX4_SIH, rng=np.random.default_rng(3))
    ap.arm(True)
    ap.takeoff()
    sp = Setpoint(position_m=np.array([0.0, 0.0, 2.0]))
    est = VelocityBiasEstimator(window_s=0.5)
    gaps = []
    for i in range(int(30.0 / DT)):
        if i % 10 == 0:
            ap.offboard_setpoint(sp)
            if ap.mode != OFFBOARD and ap.state.position_m[2] > 1.5:
                ap.set_mode(OFFBOARD)
        ap.update(DT)
        est.add(ap.time_s, ap.state.position_m, ap.reported_velocity_m_s)
        if ap.time_s > 10.0 and i % 20 == 0:
            truth = ap.reported_velocity_m_s - ap.state.velocity_m_s  # the bias the controller sees
            gaps.append((np.linalg.norm(truth[:2]), np.linalg.norm(est.bias_m_s(ap.time_s)[:2] + truth[:2])))
    gaps = np.array(gaps)
    assert gaps[:, 0].mean() > 0.1  # there is a bias to see ...
    assert np.median(gaps[:, 1]) < 0.4 * gaps[:, 0].mean()  # ... and the wire shows it (with the opposite sign)


def test_followed_vehicle_on_the_ground_stays_where_it_landed():
    """PX4's estimate wanders on the ground; a vehicle its autopilot says is landed does not move."""
    from pymavlink.dialects.v20 import common as mavlink

    from sitl.follower import FollowedVehicle

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def feed(message):
        v.on_message(mavlink.MAVLink(None).parse_char(message.pack(mav)))

    v = FollowedVehicle([0.0, 0.0, 0.0])
    feed(mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                              mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 4 << 16, 4))
    feed(mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR))
    feed(mav.local_position_ned_encode(1_000, 1.0, 2.0, -0.5, 0.0, 0.0, 0.3))
    np.testing.assert_allclose(v.state.position_m, [2.0, 1.0, 0.5])  # in the air: where the estimate says
    feed(mav.local_position_ned_encode(1_100, 1.0, 2.0, -0.02, 0.0, 0.0, 0.0))
    feed(mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_ON_GROUND))
    feed(mav.local_position_ned_encode(1_200, 1.8, 2.4, 0.2, 0.3, 0.0, 0.0))  # the estimate wanders on
    assert v.state.on_ground
    np.testing.assert_allclose(v.state.position_m, [2.0, 1.0, 0.02])  # ... the vehicle does not
    feed(mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_TAKEOFF))
    feed(mav.local_position_ned_encode(1_300, 1.8, 2.4, -0.3, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(v.state.position_m, [2.4, 1.8, 0.3])  # taking off: the estimate again
    # Landing: once its estimate reaches the ground it is down, before the land detector says so.
    assert v.mode.name != "AUTO.LAND"
    feed(mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_LANDING))
    assert v.mode.name == "AUTO.LAND"  # known from the landed state, before the next HEARTBEAT says so
    feed(mav.local_position_ned_encode(1_400, 1.8, 2.4, -0.2, 0.0, 0.0, 0.3))
    assert not v.state.on_ground
    feed(mav.local_position_ned_encode(1_500, 1.8, 2.4, 0.01, 0.0, 0.0, 0.3))
    feed(mav.local_position_ned_encode(1_600, 2.7, 2.4, 0.25, 0.0, 0.0, 0.0))
    assert v.state.on_ground
    np.testing.assert_allclose(v.state.position_m, [2.4, 1.8, -0.01])


class _ReportedVehicle:
    """What a referee watches of a followed autopilot: positions as reported, in OFFBOARD."""

    def __init__(self, position):
        from types import SimpleNamespace

        self.state = SimpleNamespace(position_m=np.array(position, dtype=float), on_ground=False)
        self.mode = OFFBOARD
        self.armed, self.crashed, self.time_s = True, False, 0.0
        self.battery = SimpleNamespace(used_mah=0.0, remaining=1.0)

    def crash(self, text):
        self.crashed = True


def _referee_heights(heights, dt=0.05, across_after: int | None = None):
    """Refereed reported heights at 20 Hz; from sample `across_after` on, moving across at 1 m/s."""
    vehicle = _ReportedVehicle((5.0, 5.0, heights[0]))
    ref = Referee(wall_world(), vehicle)
    for i, z in enumerate(heights):
        vehicle.time_s = i * dt
        x = 5.0 + (0.0 if across_after is None else max(0, i - across_after) * dt)
        vehicle.state.position_m = np.array([x, 5.0, z])
        ref.check(vehicle.time_s)
    return ref.collisions


def test_an_estimate_that_wanders_on_the_ground_after_a_slow_touchdown_is_no_floor_strike():
    """PX4's height estimate crept up 0.2 m/s on the ground after an OFFBOARD touchdown and
    fell back below the robot's radius: still the landing. A fall from higher up, or one that
    begins slow above the touchdown zone and speeds up, is a strike."""
    up_high = list(np.full(20, 1.5))
    slow_down = list(np.arange(1.5, 0.0, -0.3 * 0.05))  # 0.3 m/s to the floor
    creep = list(np.arange(0.0, 0.45, 0.2 * 0.05)) + list(np.arange(0.45, 0.05, -0.2 * 0.05))
    assert _referee_heights(up_high + slow_down + creep) == []
    fast = list(np.arange(1.5, 0.0, -2.0 * 0.05))  # 2 m/s
    assert [c["with"] for c in _referee_heights(up_high + fast)] == ["the floor of the bounds"]
    slow_then_fast = list(np.arange(3.0, 1.0, -0.3 * 0.05)) + list(np.arange(1.0, 0.0, -2.0 * 0.05))
    assert [c["with"] for c in _referee_heights(up_high + slow_then_fast)] == ["the floor of the bounds"]
    # slowly into the touchdown zone, then a drop from there at 2 m/s: a strike
    slow_then_drop = list(np.arange(1.5, 0.6, -0.3 * 0.05)) + list(np.arange(0.6, 0.0, -2.0 * 0.05))
    assert [c["with"] for c in _referee_heights(up_high + slow_then_drop)] == ["the floor of the bounds"]
    # down slowly, then across along the floor: a strike, not a landing
    low = list(np.full(40, 0.2))
    heights = up_high + slow_down[:-14] + low
    assert [c["with"] for c in _referee_heights(heights, across_after=len(heights) - 20)] == ["the floor of the bounds"]
