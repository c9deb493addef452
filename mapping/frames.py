"""ENU <-> NED, the one conversion at the MAVLink edge (x east, y north, z up <-> north, east, down),
and latitude/longitude <-> local metres."""

from __future__ import annotations

import numpy as np


def enu_to_ned(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def yaw_enu_to_ned(yaw_rad: float) -> float:
    """An ENU heading (0 = east, counter-clockwise) as a NED yaw (0 = north, clockwise), in (-pi, pi]."""
    return (np.pi / 2 - yaw_rad + np.pi) % (2 * np.pi) - np.pi


yaw_ned_to_enu = yaw_enu_to_ned  # the map is its own inverse


EARTH_RADIUS_M = 6_378_137.0  # WGS-84's equatorial radius, for the local tangent plane below


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float, home: tuple[float, float, float]) -> np.ndarray:
    """East, north, up of (lat, lon, alt AMSL) from `home` (lat, lon, alt): the local
    tangent-plane approximation, fine over a flight's few km."""
    lat0, lon0, alt0 = home
    north = np.radians(lat_deg - lat0) * EARTH_RADIUS_M
    east = np.radians(lon_deg - lon0) * EARTH_RADIUS_M * np.cos(np.radians(lat0))
    return np.array([east, north, alt_m - alt0], dtype=float)


def enu_to_geodetic(enu_m, home: tuple[float, float, float]) -> tuple[float, float, float]:
    """The inverse of `geodetic_to_enu`: (lat deg, lon deg, alt m AMSL) of a point east, north, up of `home`."""
    lat0, lon0, alt0 = home
    east, north, up = (float(v) for v in enu_m)
    lat = lat0 + float(np.degrees(north / EARTH_RADIUS_M))
    lon = lon0 + float(np.degrees(east / (EARTH_RADIUS_M * np.cos(np.radians(lat0)))))
    return lat, lon, alt0 + up
