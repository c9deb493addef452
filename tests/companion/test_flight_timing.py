"""The report's timing figures, from a flight log made up to known numbers."""

from __future__ import annotations

import numpy as np
import pytest

from companion.demo import flight_timing
from companion.flight import FlightLog


def _log() -> FlightLog:
    """2 s of take-off, a 10 m straight cruise from t = 2 s to t = 16 s, 2 s of landing."""
    log = FlightLog()
    log.track = [(t, 0.0, 0.0, min(t, 2.0)) for t in np.arange(0.0, 2.0, 0.1)]
    log.track += [(2.0 + 1.4 * x, x, 0.0, 2.0) for x in np.arange(0.0, 10.01, 0.1)]
    log.track += [(16.0 + t, 10.0, 0.0, 2.0 - t) for t in np.arange(0.1, 2.01, 0.1)]
    log.cruise_start_s, log.goal_time_s = 2.0, 16.0
    log.waited_s, log.slowed_for_unseen_s = 1.0, 2.0
    log.setpoint_wall_s = list(np.arange(0.0, 18.0, 0.05))
    log.setpoint_vehicle_s = list(np.arange(0.0, 18.0, 0.05))
    return log


def test_cruise_and_flight_ratios_follow_their_definitions():
    out = flight_timing(_log(), speed_m_s=1.0)
    assert out["cruise_length_m"] == pytest.approx(10.0, abs=0.01)
    assert out["cruise_time_ratio"] == pytest.approx(14.0 / 10.0, abs=0.01)
    assert out["cruise_time_ratio_without_waits"] == pytest.approx(13.0 / 10.0, abs=0.01)
    assert out["cruise_time_ratio_without_waits_or_slowing"] == pytest.approx(11.0 / 10.0, abs=0.01)
    # the measure: 18 s flown against 10 m / 1 m/s plus the 4 s of take-off and landing
    assert out["flight_time_ratio"] == pytest.approx(18.0 / 14.0, abs=0.01)
    assert out["slowed_for_unseen_s"] == 2.0
    assert out["setpoint_jitter_p99_ms"] < 0.01


def test_the_companions_usage_counts_its_helper_process_and_not_the_sitls():
    import resource

    from companion.demo import _usage

    log = FlightLog()
    log.helper_cpu_s, log.helper_max_rss_mb = 0.5, 200.0
    before = resource.getrusage(resource.RUSAGE_SELF)
    mine_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out = _usage(before, 1.0, log, sitl_peak_rss_mb=123.0)
    assert out["cpu_percent_mean"] >= 50.0 and out["helper_cpu_percent_mean"] == 50.0
    assert out["max_rss_mb"] >= mine_mb + 200.0 - 0.1 and out["helper_max_rss_mb"] == 200.0
    assert out["sitl_max_rss_mb"] == 123.0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert out["sitl_cpu_percent_mean"] == round(100 * max(children.ru_utime + children.ru_stime - 0.5, 0.0), 1)
    without = _usage(before, 1.0, FlightLog())  # no helper (it failed, or ran in-process)
    assert without["helper_cpu_percent_mean"] is None and without["helper_max_rss_mb"] is None
