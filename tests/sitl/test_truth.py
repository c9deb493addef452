"""Following PX4 SIH at its ground truth: the truth in the world's frame, the referee judging it,
and the camera seeing from it while its frames are placed at the estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mapping.frames import enu_to_geodetic
from mapping.sensor_wire import Detection
from mapping.world import parse_world
from sitl.follow_server import FollowConfig, Follower
from sitl.truth import GroundTruth, camera_at_estimate, euler_from_quaternion

HOME = (47.397742, 8.545594, 488.0)
PX4 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _decoded(message):
    return mavlink.MAVLink(None).parse_char(message.pack(PX4))


def _truth(enu_from_boot, yaw_ned_rad=0.0, velocity_ned_cm_s=(0, 0, 0)):
    lat, lon, alt = enu_to_geodetic(enu_from_boot, HOME)
    q = [math.cos(yaw_ned_rad / 2), 0.0, 0.0, math.sin(yaw_ned_rad / 2)]
    return PX4.hil_state_quaternion_encode(0, q, 0, 0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                           int(round(alt * 1000)), *velocity_ned_cm_s, 0, 0, 0, 0, 0)


def _estimate(ned, time_boot_ms):
    return PX4.local_position_ned_encode(time_boot_ms, *ned, 0.0, 0.0, 0.0)


def _heartbeat(armed=True):
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return PX4.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, flags, 6 << 16, 4)


def test_the_truth_is_placed_from_where_the_vehicle_stood_at_boot():
    truth = GroundTruth([2.0, 4.0, 0.0])
    assert truth.on_message(_decoded(_truth([0.0, 0.0, 0.0])))  # at boot: the local origin in the world
    np.testing.assert_allclose(truth.state.position_m, [2.0, 4.0, 0.0], atol=0.01)
    assert truth.on_message(_decoded(_truth([3.0, -1.0, 1.5], yaw_ned_rad=math.pi / 2,
                                            velocity_ned_cm_s=(100, -50, -20))))
    np.testing.assert_allclose(truth.state.position_m, [5.0, 3.0, 1.5], atol=0.02)  # (degE7 is ~1 cm)
    np.testing.assert_allclose(truth.state.velocity_m_s, [-0.5, 1.0, 0.2])
    assert truth.state.yaw_rad == pytest.approx(0.0, abs=1e-6)  # NED yaw 90 deg (east) is ENU heading 0
    assert not truth.on_message(_decoded(_estimate((0.0, 0.0, 0.0), 0)))  # not a truth message


def test_quaternion_angles_match_mavlinks_attitude_convention():
    half = math.radians(30) / 2
    roll, pitch, yaw = euler_from_quaternion(math.cos(half), math.sin(half), 0.0, 0.0)
    assert (roll, pitch, yaw) == pytest.approx((math.radians(30), 0.0, 0.0))


def test_detections_seen_from_the_truth_are_placed_through_the_estimated_camera():
    T_truth, T_estimate = np.eye(4), np.eye(4)
    T_estimate[:3, 3] = [0.5, 0.0, 0.2]  # the estimate is 0.5 m east and 0.2 m up of the truth
    moved = camera_at_estimate(T_truth, T_estimate, (Detection(1, np.array([3.0, 1.0, 1.0]), 0.4),))
    np.testing.assert_allclose(moved[0].position_m, [3.5, 1.0, 1.2])  # where this vehicle would think it is


WALL_WORLD = {
    "format": "trilha-world/1", "name": "wall", "dims": 3, "bounds": {"min": [0, 0, 0], "max": [10, 10, 5]},
    "resolution": 0.1, "robot_radius": 0.3, "start": [2, 5, 1], "goal": [8, 5, 1],
    "obstacles": [{"type": "box", "min": [4.0, 0.0, 0.0], "max": [4.5, 10.0, 5.0]}],
}


def test_the_referee_judges_the_truth_and_reports_how_far_the_estimate_was():
    world = parse_world(WALL_WORLD)
    follower = Follower(world, FollowConfig(origin_enu=(2.0, 5.0, 0.0), truth="udpin:127.0.0.1:19410"))
    follower.receive(_heartbeat().pack(PX4))
    follower.receive_truth(_truth([0.0, 0.0, 0.0]).pack(PX4))  # no estimate yet: not judged
    assert follower.referee is None
    # The estimate says 1.5 m east of boot at 1 m up (0.2 m clear of the wall beyond the
    # radius); the truth is 1.8 m east, inside the robot's radius of the wall.
    follower.receive(_estimate((0.0, 1.5, -1.0), 10_000).pack(PX4))
    follower.receive_truth(_truth([1.8, 0.0, 1.0]).pack(PX4))
    report = follower.report()
    assert report["judged_at"] == "truth"
    assert len(report["collisions"]) == 1 and report["min_clearance_m"] < 0
    assert report["estimate_error_m"]["max"] == pytest.approx(0.3, abs=0.02)


def test_without_any_truth_arriving_the_estimate_is_judged_and_the_report_says_so():
    world = parse_world(WALL_WORLD)
    follower = Follower(world, FollowConfig(origin_enu=(2.0, 5.0, 0.0), truth="udpin:127.0.0.1:19410"))
    follower.receive(_heartbeat().pack(PX4))
    follower.receive(_estimate((0.0, 1.8, -1.0), 10_000).pack(PX4))
    report = follower.report()
    assert "no ground truth arrived" in report["judged_at"]
    assert len(report["collisions"]) == 1  # judged at the estimate: never a silent pass


def test_the_area_and_the_ground_are_judged_where_the_vehicle_really_is():
    world = parse_world(WALL_WORLD)  # bounds y 0..10; the vehicle booted at y = 5

    def judged(truth_enu, estimate_ned):
        follower = Follower(world, FollowConfig(origin_enu=(2.0, 5.0, 0.0), truth="udpin:127.0.0.1:19410"))
        follower.receive(_heartbeat().pack(PX4))
        follower.receive(_estimate((0.0, 0.0, 0.0), 9_000).pack(PX4))
        follower.receive_truth(_truth([0.0, 0.0, 0.0]).pack(PX4))
        follower.receive(_estimate((0.0, 0.0, -2.0), 9_500).pack(PX4))  # up and clear of the ground first
        follower.receive_truth(_truth([0.0, 0.0, 2.0]).pack(PX4))
        follower.receive(_estimate(estimate_ned, 10_000).pack(PX4))
        follower.receive_truth(_truth(truth_enu).pack(PX4))
        return follower.report()["collisions"]

    # Really 0.1 m from the north side, 0.6 m by its estimate: out of the area.
    assert "north side" in judged([0.0, 4.9, 2.0], (4.4, 0.0, -2.0))[0]["with"]
    assert judged([0.0, 4.4, 2.0], (4.9, 0.0, -2.0)) == []  # out by its estimate only: inside
    # Really 0.1 m over the ground, 0.6 m by its estimate.
    assert "floor" in judged([0.0, 0.0, 0.1], (0.0, 0.0, -0.6))[0]["with"]
