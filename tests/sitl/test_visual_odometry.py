"""The follower as the vehicle's tracking camera: drifting visual odometry made from the truth,
sent to the autopilot as the MAVLink ODOMETRY that PX4's EKF2 fuses as external vision."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mapping.world import parse_world
from sitl.follow_server import FollowConfig, Follower, odometry_message
from sitl.udp_link import UdpLink
from sitl.visual_odometry import OdometryErrorParams, VisualOdometry
from tests.sitl.test_truth import PX4, WALL_WORLD, _heartbeat, _truth

LEVEL = (1.0, 0.0, 0.0, 0.0)


def _flown(odometry: VisualOdometry, length_m: float, step_m: float = 0.1):
    for i in range(int(length_m / step_m) + 1):
        sample = odometry.sample([i * step_m, 0.0, 1.0], [1.0, 0.0, 0.0], LEVEL)
    return sample


def test_the_drift_grows_with_the_distance_flown_not_with_time():
    still = VisualOdometry(np.random.default_rng(1), OdometryErrorParams(position_noise_m=0.0))
    for _ in range(500):  # hovering: no distance, no drift
        sample = still.sample([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], LEVEL)
    assert np.allclose(sample.position_ned_m, [0.0, 0.0, -1.0])
    errors = {}
    for length_m in (10.0, 90.0):
        drifts = []
        for seed in range(200):
            odometry = VisualOdometry(np.random.default_rng(seed), OdometryErrorParams(position_noise_m=0.0))
            _flown(odometry, length_m)
            drifts.append(odometry.drift_enu_m[0])
        errors[length_m] = float(np.std(drifts))
    # A random walk in the distance: sigma = 0.02 m per sqrt(m) flown, per axis.
    assert errors[10.0] == pytest.approx(0.02 * math.sqrt(10.0), rel=0.2)
    assert errors[90.0] == pytest.approx(0.02 * math.sqrt(90.0), rel=0.2)


def test_the_sample_is_in_the_autopilots_ned_frame_and_says_its_uncertainty():
    odometry = VisualOdometry(np.random.default_rng(0), OdometryErrorParams(drift_m_per_sqrt_m=0.0,
                                                                              position_noise_m=0.0,
                                                                              velocity_noise_m_s=0.0))
    sample = odometry.sample([3.0, 4.0, 2.0], [1.0, 2.0, 0.5], LEVEL)  # ENU: 3 m east, 4 m north, 2 m up
    assert np.allclose(sample.position_ned_m, [4.0, 3.0, -2.0])
    assert np.allclose(sample.velocity_ned_m_s, [2.0, 1.0, -0.5])
    drifting = VisualOdometry(np.random.default_rng(0))
    assert _flown(drifting, 25.0).position_variance_m2 == pytest.approx(0.01 ** 2 + 0.02 ** 2 * 25.0, rel=0.05)


def test_the_odometry_message_is_what_px4s_receiver_takes():
    odometry = VisualOdometry(np.random.default_rng(0), OdometryErrorParams(drift_m_per_sqrt_m=0.0,
                                                                              position_noise_m=0.0,
                                                                              velocity_noise_m_s=0.0))
    yaw_ned = math.radians(90.0)  # facing east
    q = (math.cos(yaw_ned / 2), 0.0, 0.0, math.sin(yaw_ned / 2))
    sample = odometry.sample([1.0, 2.0, 3.0], [1.0, 0.0, 0.0], q)  # flying east, nose first
    message = mavlink.MAVLink(None).parse_char(odometry_message(PX4, 123_456, sample).pack(PX4))
    assert message.get_type() == "ODOMETRY"
    assert (message.frame_id, message.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD)
    assert message.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VIO and message.time_usec == 123_456
    assert (message.x, message.y, message.z) == pytest.approx((2.0, 1.0, -3.0))
    assert (message.vx, message.vy, message.vz) == pytest.approx((1.0, 0.0, 0.0), abs=1e-6)  # forward in the body
    assert message.pose_covariance[0] > 0 and math.isnan(message.pose_covariance[15])  # angles unknown


def _follower_sending_to_an_autopilot_socket(timeout_s: float):
    """A follower with visual odometry whose link sends to a real UDP socket standing for PX4."""
    follower = Follower(parse_world(WALL_WORLD), FollowConfig(origin_enu=(2.0, 5.0, 0.0),
                                                              truth="udpin:127.0.0.1:19410", vision_odometry=True))
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", 0))
    autopilot.settimeout(timeout_s)
    follower.link = UdpLink(f"udpout:127.0.0.1:{autopilot.getsockname()[1]}", lambda data, addr: None)
    return follower, autopilot


def test_the_follower_sends_odometry_from_each_truth_sample_to_the_autopilot_over_udp():
    with pytest.raises(ValueError, match="ground truth"):
        Follower(parse_world(WALL_WORLD), FollowConfig(vision_odometry=True))
    follower, autopilot = _follower_sending_to_an_autopilot_socket(2.0)
    try:
        follower.receive(_heartbeat().pack(PX4))
        follower.receive_truth(_truth([0.0, 0.0, 0.0]).pack(PX4))  # the boot spot
        follower.receive_truth(_truth([1.0, 2.0, 1.5]).pack(PX4))  # 1 m east, 2 m north, 1.5 m up
        parser, received = mavlink.MAVLink(None), []
        while len(received) < 2:  # after the rate requests that the heartbeat brought
            received += [m for m in parser.parse_buffer(autopilot.recv(65535)) or [] if m.get_type() == "ODOMETRY"]
    finally:
        follower.link.close()
        autopilot.close()
    assert follower.odometry_sent == 2 and follower.report()["visual_odometry"]["sent"] == 2
    assert (received[1].x, received[1].y, received[1].z) == pytest.approx((2.0, 1.0, -1.5), abs=0.1)


def _estimator_status(flags: int):
    return PX4.estimator_status_encode(0, flags, 0, 0, 0, 0, 0, 0, 0.1, 0.1)


def test_the_global_origin_is_set_once_and_only_after_the_estimator_has_taken_up_the_odometry():
    """Set before EKF2 fused the odometry, the estimate's height jumped by the home altitude
    on PX4. An estimate that merely agrees at the boot spot (both near zero) is not enough:
    the estimator must say it has a horizontal position and velocity, for a second."""
    follower, autopilot = _follower_sending_to_an_autopilot_socket(0.2)
    parser = mavlink.MAVLink(None)

    def origins_sent():
        found = []
        while True:
            try:
                found += [m for m in parser.parse_buffer(autopilot.recv(65535)) or []
                          if m.get_type() == "SET_GPS_GLOBAL_ORIGIN"]
            except socket.timeout:
                return found

    def truth_samples(n):
        for _ in range(n):
            follower.receive_truth(_truth([0.0, 0.0, 0.0]).pack(PX4))

    try:
        follower.receive(_heartbeat().pack(PX4))
        truth_samples(40)  # no estimate yet: no origin
        assert origins_sent() == []
        follower.receive(PX4.local_position_ned_encode(1_000, 0.0, 0.0, 0.0, 0, 0, 0).pack(PX4))  # agrees ...
        follower.receive(_estimator_status(mavlink.ESTIMATOR_ATTITUDE).pack(PX4))  # ... but not aided yet
        truth_samples(40)
        assert origins_sent() == []
        aided = mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_POS_HORIZ_REL
        follower.receive(_estimator_status(aided).pack(PX4))
        follower.receive(PX4.local_position_ned_encode(1_040, 0.0, 0.0, -3.0, 0, 0, 0).pack(PX4))  # 3 m off
        truth_samples(40)
        assert origins_sent() == []
        follower.receive(PX4.local_position_ned_encode(1_080, 0.0, 0.0, 0.0, 0, 0, 0).pack(PX4))  # aligned
        truth_samples(5)
        sent = origins_sent()
    finally:
        follower.link.close()
        autopilot.close()
    assert len(sent) == 1
    assert sent[0].altitude == pytest.approx(488_000, abs=1)  # the boot spot, in mm
    said = follower.report()["visual_odometry"]
    assert 80 + 25 <= said["origin_after"] <= 125 and said["estimator_status_heard"]  # (a second after aided)


def test_an_autopilot_without_estimator_status_gets_the_origin_after_ten_seconds_of_agreement():
    follower, autopilot = _follower_sending_to_an_autopilot_socket(0.2)
    parser = mavlink.MAVLink(None)
    try:
        follower.receive(_heartbeat().pack(PX4))
        follower.receive(PX4.local_position_ned_encode(1_000, 0.0, 0.0, 0.0, 0, 0, 0).pack(PX4))
        counts = []
        for n in (200, 60):
            for _ in range(n):
                follower.receive_truth(_truth([0.0, 0.0, 0.0]).pack(PX4))
            found = []
            try:
                while True:
                    found += [m for m in parser.parse_buffer(autopilot.recv(65535)) or []
                              if m.get_type() == "SET_GPS_GLOBAL_ORIGIN"]
            except socket.timeout:
                counts.append(len(found))
    finally:
        follower.link.close()
        autopilot.close()
    assert counts == [0, 1]
