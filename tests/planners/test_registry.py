from __future__ import annotations

import pytest

from planners import available, create, describe


def test_unknown_planner_lists_available():
    with pytest.raises(ValueError) as info:
        create("dijkstra-ish")
    for name in available():
        assert name in str(info.value)


def test_unknown_parameter_is_refused_with_what_it_takes():
    with pytest.raises(ValueError, match="does not take"):
        create("astar", speed=3)
    planner = create("apf", eta=3.0, smooth=False)
    assert planner.eta == 3.0 and planner.smooth is False


def test_every_planner_is_described():
    assert set(describe()) == set(available())
    assert all(describe().values())
