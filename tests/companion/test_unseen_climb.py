"""Climbing blind: the planning cost of unknown space outside the camera's vertical view,
and the vehicle's own body counting as seen."""

from __future__ import annotations

import numpy as np

from companion.flight import runway_speed_m_s
from companion.planning import problem_from_grid, unseen_climb_cost
from mapping import OccupancyGrid
from planners import create
from planners.trajectory import time_parametrise
from tests.companion.test_failsafes import frames_seen, make_flight

RES = 0.1


def _centres(shape, origin=(0.0, 0.0, 0.0)):
    axes = [origin[i] + (np.arange(n) + 0.5) * RES for i, n in enumerate(shape)]
    return np.meshgrid(*axes, indexing="ij")


def test_the_cost_lies_on_unknown_cells_outside_the_view_cone_only():
    shape = (60, 40, 30)
    known = np.zeros(shape, dtype=bool)
    known[:, :, :5] = True  # the floor seen
    apex = np.array([1.0, 2.0, 1.0])
    cost = unseen_climb_cost(known, (0.0, 0.0, 0.0), RES, apex, max_climb_deg=24.0, cost_per_m=2.5)
    assert cost.shape == shape and cost.dtype == np.float32
    x, y, z = _centres(shape)
    horizontal = np.hypot(x - apex[0], y - apex[1])
    depth = np.abs(z - apex[2]) - (np.tan(np.radians(24.0)) * horizontal + RES)
    unknown = ~known
    assert np.all(cost[(depth > 0.5 + 1e-4) & unknown] == np.float32(2.5))  # full beyond the ramp
    ramp = (depth > 1e-4) & (depth < 0.5 - 1e-4) & unknown
    np.testing.assert_allclose(cost[ramp], 2.5 * depth[ramp] / 0.5, rtol=1e-3)
    assert np.all(cost[depth <= 0] == 0) and np.all(cost[known] == 0)
    assert cost[10, 20, 25] > 0  # straight above the apex
    assert cost[50, 20, 12] == 0  # 4 m ahead, 0.2 m up
    assert unseen_climb_cost(known, (0.0, 0.0, 0.0), RES, apex, 24.0, 0.0) is None
    assert unseen_climb_cost(known[:, :, 0], (0.0, 0.0), RES, apex[:2], 24.0, 2.5) is None


def _wall_world():
    """A room 8 x 6 x 3 m. A wall 1.8 m high across y 0-4.4 at x 4.5-4.8 whose face has
    been seen, the space above it not; open round its end at y > 4.4."""
    shape = (80, 60, 30)
    occupied = np.zeros(shape, dtype=bool)
    occupied[45:48, :44, :18] = True
    known = np.zeros(shape, dtype=bool)
    known[:45, :, :18] = True  # the camera saw up to the wall's top, not over it
    known |= occupied
    return OccupancyGrid(occupied, np.zeros(3), RES), known


def _blind_depth_m(path, known, apex, max_climb_deg=24.0):
    """How far (vertically) the path's points go outside the view cone in unknown space."""
    pts = np.vstack([a + (b - a) * np.linspace(0, 1, 20)[:, None] for a, b in zip(path[:-1], path[1:])])
    idx = np.floor(pts / RES).astype(int)
    depth = np.abs(pts[:, 2] - apex[2]) - np.tan(np.radians(max_climb_deg)) * np.hypot(*(pts[:, :2] - apex[:2]).T)
    return float(np.where(known[tuple(idx.T)], 0.0, depth).max())


def test_astar_climbs_no_steeper_than_the_camera_sees_where_it_has_not_looked():
    """Over the wall straight ahead is 2 m shorter, but climbs blind: with the cost, the
    path keeps to what the camera will see on the way (round the end, or over it from
    far enough aside)."""
    grid, known = _wall_world()
    start, goal = np.array([3.8, 2.0, 1.0]), np.array([6.5, 2.0, 1.0])
    plain = problem_from_grid(grid, start, goal, robot_radius_m=0.3)
    over = create("astar").plan(plain).path
    assert _blind_depth_m(over, known, start) > 0.5, "without the cost the short way is blind over the wall"
    cost = unseen_climb_cost(known, grid.origin_m, RES, start, max_climb_deg=24.0, cost_per_m=1 / 0.3 - 1)
    costed = problem_from_grid(grid, start, goal, robot_radius_m=0.3, extra_cost=cost)
    seen_way = create("astar").plan(costed).path
    assert _blind_depth_m(seen_way, known, start) < 0.2 and plain.path_free(seen_way)


def test_a_cost_free_planner_goes_round_when_it_can_and_over_when_it_must():
    """RRT-Connect weighs no cost: it gets the blind space as blocked first (the risk-zone
    rule, Sec. 5.6), and as free only when that finds nothing."""
    grid, known = _wall_world()
    start, goal = np.array([3.8, 2.0, 1.0]), np.array([6.5, 2.0, 1.0])
    cost = unseen_climb_cost(known, grid.origin_m, RES, start, max_climb_deg=24.0, cost_per_m=1 / 0.3 - 1)
    problem = problem_from_grid(grid, start, goal, robot_radius_m=0.3, extra_cost=cost, time_limit_s=5.0)
    path = create("rrtconnect").plan(problem).path
    assert _blind_depth_m(path, known, start) < 0.2 and problem.path_free(path)
    # A narrower room, 4 m, sealed by a 2 m wall: over it is the only way, and blind.
    sealed = np.zeros((80, 40, 30), dtype=bool)
    sealed[45:48, :, :20] = True
    known = np.zeros(sealed.shape, dtype=bool)
    known[:45, :, :20] = True
    known |= sealed
    cost = unseen_climb_cost(known, np.zeros(3), RES, start, max_climb_deg=24.0, cost_per_m=1 / 0.3 - 1)
    problem = problem_from_grid(OccupancyGrid(sealed, np.zeros(3), RES), start, goal, robot_radius_m=0.3,
                                extra_cost=cost, time_limit_s=5.0)
    path = create("rrtconnect").plan(problem).path
    assert _blind_depth_m(path, known, start) > 0.2 and problem.path_free(path)


def test_the_vehicles_own_body_counts_as_seen_space():
    """A path leaving a hover straight up, into unknown space: within the robot radius of
    where the vehicle is nothing can be, so it flies as fast as stops within that, not at
    the floor."""
    f, link = make_flight(unseen_speed_share=0.1)
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 2.9]]), speed_m_s=1.0)
    f.clock.t = 1.0
    frames_seen(f, 1e9)
    v = np.zeros(3)
    for _ in range(40):
        link.position_m = f._setpoint()[0]  # a vehicle on its reference
        f.clock.t += 0.05
        _, v, _ = f._setpoint()
    r, a = f.config.robot_radius_m, f.config.accel_m_s2
    assert abs(np.linalg.norm(v) - runway_speed_m_s(r, a)) < 0.08
    assert np.linalg.norm(v) > 0.1 * 1.0 + 0.2  # well above the floor
