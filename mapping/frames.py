"""ENU <-> NED, the one conversion at the MAVLink edge (x east, y north, z up <-> north, east, down)."""

from __future__ import annotations

import numpy as np


def enu_to_ned(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return np.array([v[1], v[0], -v[2]])
