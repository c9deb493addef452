"""The frame conversions at the MAVLink edge: ENU <-> NED, headings, and lat/lon <-> local metres."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.frames import enu_to_geodetic, enu_to_ned, geodetic_to_enu, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu

ZURICH = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home


def test_enu_and_ned_swap_the_horizontal_axes_and_flip_up():
    v = np.array([1.0, 2.0, 3.0])
    assert np.allclose(enu_to_ned(v), [2.0, 1.0, -3.0])
    assert np.allclose(ned_to_enu(enu_to_ned(v)), v)


@pytest.mark.parametrize("enu_deg, ned_deg", [(0.0, 90.0), (90.0, 0.0), (180.0, -90.0), (-90.0, 180.0), (45.0, 45.0)])
def test_headings_east_counter_clockwise_are_yaws_north_clockwise(enu_deg, ned_deg):
    got = math.degrees(yaw_enu_to_ned(math.radians(enu_deg)))
    assert math.isclose((got - ned_deg + 180.0) % 360.0 - 180.0, 0.0, abs_tol=1e-9)
    assert math.isclose(math.cos(yaw_ned_to_enu(yaw_enu_to_ned(math.radians(enu_deg)))), math.cos(math.radians(enu_deg)))


def test_a_point_100_m_east_and_north_round_trips_through_lat_lon():
    lat, lon, alt = enu_to_geodetic([100.0, 100.0, 5.0], ZURICH)
    assert lat > ZURICH[0] and lon > ZURICH[1] and alt == pytest.approx(493.0)
    assert (lat - ZURICH[0]) * 111_320 == pytest.approx(100.0, rel=0.01)  # a degree of latitude is ~111 km
    np.testing.assert_allclose(geodetic_to_enu(lat, lon, alt, ZURICH), [100.0, 100.0, 5.0], atol=1e-6)
