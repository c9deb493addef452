"""The warm-up before take-off runs the flight's planners around an obstacle, off the real map."""

from __future__ import annotations

import numpy as np

import companion.flight as flight_module
from tests.companion.test_failsafes import make_flight


def test_warm_up_plans_around_a_wall_with_every_configured_planner_and_leaves_the_map_alone(monkeypatch):
    f, _ = make_flight(planner="rrtconnect", replanner="astar", fallback_planner="prm")
    asked = []
    real_create = flight_module.create

    def recording_create(name):
        planner = real_create(name)
        plan = planner.plan

        def recorded(problem):
            result = plan(problem)
            asked.append((name, problem, result.path))
            return result

        planner.plan = recorded
        return planner

    monkeypatch.setattr(flight_module, "create", recording_create)
    f._warm_up_sync()
    assert [name for name, _, _ in asked] == ["rrtconnect", "astar", "prm"]
    for name, problem, path in asked:
        assert problem.occupied.any(), "the scratch map saw its wall"
        direct = np.linalg.norm(problem.goal - problem.start)
        length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
        assert length > direct + 0.1, f"{name} went around the wall, not through it"
        assert problem.segment_free(path[0], path[1])
    assert not f.map.occupied_grid().occupied.any() and not f.map.known_grid().any()


def test_warm_up_survives_bounds_too_small_to_plan_in():
    f, _ = make_flight()
    f.config.bounds_max = (0.5, 0.4, 0.3)
    f._warm_up_sync()  # nothing to plan in: planners refuse, the flight goes on
