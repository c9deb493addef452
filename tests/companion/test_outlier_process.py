"""The outlier filter's helper process: same answer as in-process, and a dead helper loses nothing."""

from __future__ import annotations

import numpy as np
import pytest

from companion.outlier_process import OutlierFilterProcess
from mapping import statistical_inliers


@pytest.fixture
def helper():
    h = OutlierFilterProcess()
    yield h
    h.close()


def cloud(seed: int, n: int = 2000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.vstack([rng.uniform(0, 4, (n, 3)), rng.uniform(20, 30, (10, 3))])


def test_the_helper_answers_what_open3d_answers_in_process(helper):
    for seed in range(3):
        points = cloud(seed)
        kept = helper(points, 6, 3.0)
        assert np.array_equal(kept, statistical_inliers(points, 6, 3.0))
        assert len(kept) < len(points)  # something was filtered: the comparison means something
    assert helper.calls == 3 and helper.alive and helper.failure is None


def test_a_dead_helper_falls_back_to_filtering_in_process(helper):
    points = cloud(7)
    helper(points, 6, 3.0)
    helper._process.kill()
    helper._process.wait(timeout=5)
    kept = helper(points, 6, 3.0)  # not an exception: the frame is filtered here instead
    assert np.array_equal(kept, statistical_inliers(points, 6, 3.0))
    assert helper.failure is not None and "in-process" in helper.failure and not helper.alive
    assert np.array_equal(helper(points, 6, 3.0), kept)  # and it stays that way
    assert helper.calls == 1


def test_an_answer_that_does_not_index_the_points_is_refused(helper, monkeypatch):
    points = cloud(3, n=100)
    helper(points, 6, 3.0)
    monkeypatch.setattr(helper._conn, "recv", lambda: ("ok", np.array([0, 5000])))
    kept = helper(points, 6, 3.0)
    assert np.array_equal(kept, statistical_inliers(points, 6, 3.0))
    assert "does not index" in helper.failure


def test_a_helper_that_cannot_start_filters_in_process(monkeypatch):
    import companion.outlier_process as module

    def no_processes(*args, **kwargs):
        raise OSError("Resource temporarily unavailable")

    monkeypatch.setattr(module.subprocess, "Popen", no_processes)
    helper = OutlierFilterProcess()
    points = cloud(5)
    assert np.array_equal(helper(points, 6, 3.0), statistical_inliers(points, 6, 3.0))
    assert "could not start" in helper.failure and not helper.alive
    helper.close()  # nothing to stop: no error


def test_a_closed_helper_reports_what_it_used():
    """The companion's CPU and memory in the report include the helper's (it says them on close)."""
    h = OutlierFilterProcess()
    for seed in range(3):
        h(cloud(seed, n=20000), 6, 3.0)
    h.close()
    assert h.cpu_s is not None and h.cpu_s > 0.1  # Open3D's import alone is more than this
    assert 50 < h.max_rss_mb < 4000  # an interpreter with Open3D loaded, in MB
    assert not h.alive
