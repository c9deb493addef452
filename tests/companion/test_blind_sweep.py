"""The blind sweep (`companion.blind_sweep`): where a plan's body would go before the
camera has looked there, and the cost that keeps the next plan out of it."""

import asyncio
import math

import numpy as np

from companion.blind_sweep import Camera, blind_cells, blind_zone_cost, seen_clear
from companion.flight import BLIND_SWEEP_MARGIN_M
from companion.planning import problem_from_grid
from mapping import OccupancyGrid
from mapping.depth import look_at
from mapping.sensor_wire import DepthFrame
from planners import create
from tests.companion.test_failsafes import make_flight

RES = 0.1
FX = 160.0 / math.tan(math.radians(87.0) / 2)  # the SITL's camera: 320 x 240, 87 x 58 degrees
FY = 120.0 / math.tan(math.radians(58.0) / 2)
SWEEP_M = 0.45  # robot radius 0.3 plus 0.15
LEAD_M = 0.63  # the stopping distance at 1 m/s, 1.5 m/s^2 (`companion.flight.runway_needed_m`)


def _frame(eye, target, depth_m=0.0) -> DepthFrame:
    return DepthFrame(0.0, np.full((240, 320), depth_m, np.float32), (FX, FY, 159.5, 119.5),
                      look_at(eye, target), 0.3, 8.0)


def _camera() -> Camera:
    return Camera.of_frame(_frame([0.0, 0.0, 1.0], [1.0, 0.0, 1.0]))


def _box_distance_m(points, lo, hi) -> np.ndarray:
    gap = np.maximum(np.maximum(np.asarray(lo) - points, 0.0), points - np.asarray(hi))
    return np.linalg.norm(gap, axis=-1)


def _blind(path, shape=(120, 80, 50), yaw0_deg=0.0, known=None, frames=()):
    known = np.zeros(shape, dtype=bool) if known is None else known
    return blind_cells(np.asarray(path, dtype=float), yaw0_deg, known, np.zeros(shape, dtype=bool), np.zeros(3),
                       RES, _camera(), SWEEP_M, LEAD_M, 1.0, 6.0, frames)


def test_the_predicted_view_agrees_with_the_frame_it_came_from():
    """A pose predicted at the frame's own position and heading sees what the frame saw
    clear (no return: nothing within range), point for point."""
    frame = _frame([2.0, 3.0, 1.5], [2.0 + math.cos(0.7), 3.0 + math.sin(0.7), 1.5])
    rng = np.random.default_rng(3)
    points = np.array([2.0, 3.0, 1.5]) + rng.uniform(-6, 6, size=(4000, 3))
    predicted = Camera.of_frame(frame).in_view(np.array([[2.0, 3.0, 1.5]]), np.array([0.7]), points)[0]
    seen = seen_clear(frame, points)
    assert seen.sum() > 200
    assert np.mean(predicted == seen) > 0.995  # (pixel rounding at the image's edges)


def test_a_straight_level_path_is_not_blind():
    """Flying straight, the camera sees every cell of the body's sweep from far enough back
    (those the body reaches within the stopping distance are the vehicle's already)."""
    assert len(_blind([[1.0, 4.0, 2.0], [9.0, 4.0, 2.0]])) == 0


# The PX4 flight that hit indoor-unstructured-3d's shelf (docs/results/flights-px4-shelf-ffd9bca,
# flight 6), its plan 56 s in, moved by (-12, +2, 0) m: it climbs 0.7 m over 0.6 m at a turn
# north, under the shelf's corner.
SHELF_LO, SHELF_HI = np.array([5.0, 3.5, 3.0]), np.array([6.0, 4.0, 3.2])
CLIMBING_TURN = np.array([[15.16, 1.15, 1.05], [15.69, 0.87, 1.3], [16.59, 0.89, 1.74], [16.95, 1.35, 2.46],
                          [16.95, 2.32, 2.64], [16.95, 3.31, 2.79], [16.95, 4.3, 2.95]]) + [-12.0, 2.0, 0.0]
CLIMBING_TURN_YAW_DEG = math.degrees(math.atan2(-0.28, 0.53))


def test_a_shelf_above_a_climbing_turn_is_blind_and_the_same_shelf_ahead_is_not():
    """The shelf was never mapped: its corner is blind on the path that hit it. A path that
    flies north towards it, level, from afar, sees it first."""
    near = _box_distance_m((_blind(CLIMBING_TURN, yaw0_deg=CLIMBING_TURN_YAW_DEG) + 0.5) * RES, SHELF_LO, SHELF_HI)
    assert (near < RES).sum() >= 5
    ahead = [[4.95, -1.0, 2.6], [4.95, 3.0, 2.7], [4.95, 6.3, 2.95]]
    assert len(_blind(ahead, yaw0_deg=90.0)) == 0


def test_what_a_recent_frame_saw_clear_is_not_blind():
    before = _blind(CLIMBING_TURN, yaw0_deg=CLIMBING_TURN_YAW_DEG)
    at_the_turn = CLIMBING_TURN[3]
    looked = _frame(at_the_turn, at_the_turn + [0.0, 1.0, 0.3])  # facing up the new leg, no return
    after = _blind(CLIMBING_TURN, yaw0_deg=CLIMBING_TURN_YAW_DEG, frames=[looked])
    assert 0 < len(after) < len(before) - 100


def test_known_cells_are_never_blind():
    known = np.ones((120, 80, 50), dtype=bool)
    assert len(_blind(CLIMBING_TURN, yaw0_deg=CLIMBING_TURN_YAW_DEG, known=known)) == 0


def test_the_blind_zone_costs_a_centre_within_it_graded_at_its_edge_and_leaves_the_start_free():
    shape = (60, 60, 40)
    cell = np.array([[30, 30, 20]])
    cost = blind_zone_cost(cell, shape, np.zeros(3), RES, zone_m=0.5, cost_per_m=5.0, ramp_m=0.1)
    assert cost[30, 30, 20] == 5.0 and cost[30, 30 + 3, 20] == 5.0  # 0.3 m: full cost
    assert 0.0 < cost[30 + 4, 30 + 1, 20] < 5.0  # 0.41 m: graded towards the edge ...
    assert cost[30, 30 + 5, 20] == 0.0  # ... 0.5 m, none
    start = (np.array([30, 33, 20]) + 0.5) * RES  # 0.3 m from the cell: inside its zone
    assert blind_zone_cost(cell, shape, np.zeros(3), RES, 0.5, 5.0, 0.1, start_m=start) is None
    assert blind_zone_cost(np.zeros((0, 3), dtype=int), shape, np.zeros(3), RES, 0.5, 5.0, 0.1) is None


def test_astar_keeps_the_body_out_of_the_blind_zone_when_there_is_room():
    """A* weighs the cost: a path from the same start to the same goal goes round a blind
    cluster it would otherwise cross, and stays free."""
    occupied = np.zeros((80, 40, 30), dtype=bool)
    grid = OccupancyGrid(occupied, np.zeros(3), RES)
    start, goal = np.array([1.0, 2.0, 1.5]), np.array([7.0, 2.0, 1.5])
    blind = np.argwhere(np.ones((4, 4, 4), dtype=bool)) + np.array([38, 18, 13])  # about (4, 2, 1.5)
    cost = blind_zone_cost(blind, occupied.shape, np.zeros(3), RES, 0.45, 5.0, 0.1, start_m=start)
    plain = create("astar").plan(problem_from_grid(grid, start, goal, robot_radius_m=0.3)).path
    costed_problem = problem_from_grid(grid, start, goal, robot_radius_m=0.3, extra_cost=cost)
    costed = create("astar").plan(costed_problem).path
    centres = (blind + 0.5) * RES

    def least_m(path):
        dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
        return np.linalg.norm(dense[:, None, :] - centres[None], axis=2).min()

    assert least_m(plain) < 0.3
    assert least_m(costed) >= 0.4 and costed_problem.path_free(costed)


def test_a_flight_records_blind_cells_costs_them_and_plans_again_once():
    """Flight-level: a plan that climbs at a turn passes cells the camera will not have
    seen; they are recorded once, costed near the next plan's start (never at it), and the
    planning job is asked for one plan more, and not once the follow-ups are used up."""
    f, _ = make_flight()
    path = CLIMBING_TURN - [2.5, 2.5, 0.0]  # inside this flight's 10 x 5 x 3 m map
    f._yaw = CLIMBING_TURN_YAW_DEG
    f._recent_frames.append(_frame(path[0], path[0] - [1.0, 0.0, 0.0]))  # (a frame is needed: the camera model)
    asked = asyncio.run(f._plan_again_if_blind(path, f.map, now=0.0, may_ask=True))
    found = f.log.blind_cells
    assert found >= 27 and asked and f._need_plan.is_set() and f.log.blind_sweep_replans == 1
    assert len(f._new_blind_cells(path, f.map, f.config.robot_radius_m + BLIND_SWEEP_MARGIN_M)) == 0  # recorded
    cost = f._blind_sweep_cost(f.map, 0.5, path[0])
    blind = np.stack(np.unravel_index(f._blind, f._blind_shape), axis=1)
    assert cost is not None and (cost[tuple(blind.T)] > 0).mean() > 0.9
    assert cost[tuple(np.floor(path[0] / RES).astype(int))] == 0.0
    f._need_plan.clear()
    asked = asyncio.run(f._plan_again_if_blind(path - [0.0, 0.0, 0.3], f.map, now=1.0, may_ask=False))
    assert f.log.blind_cells > found and not asked and not f._need_plan.is_set() and f.log.blind_sweep_replans == 1
