"""The blind sweep (`companion.blind_sweep`): where a plan's body would go before the
camera has looked there, and the cost that keeps the next plan out of it."""

import asyncio
import math

import numpy as np
import pytest

from companion.blind_sweep import Camera, blind_cells, blind_zone_cost, seen_clear
from companion.flight import BLIND_SWEEP_MARGIN_M
from companion.planning import problem_from_grid
from mapping import OccupancyGrid
from mapping.depth import look_at
from mapping.sensor_wire import DepthFrame
from planners import PlanningError, create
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


# The PX4 flight that hit indoor-unstructured-3d's hanging block (RRT-Connect 2, d9e1872):
# the vehicle, nearly stopped under the block's north-east corner, is sent back south and up
# beside it; moved by (+2, +1, 0) m into this flight's map, the block is [1.5, 2.0, 2.5]..[2.0, 2.5, 3.0].
BLOCK_LO, BLOCK_HI = np.array([1.5, 2.0, 2.5]), np.array([2.0, 2.5, 3.0])
TURN_BACK = np.array([[0.11, 1.81, 2.0], [0.3, 1.7, 2.4], [0.21, 1.57, 2.4], [0.06, 1.06, 2.39], [0.25, 0.52, 2.48],
                      [0.48, 0.04, 2.26], [2.0, -0.4, 2.0]]) + [2.0, 1.0, 0.0]


def _flight_with_blind_block_corner():
    f, link = make_flight()
    f._yaw = 90.0
    link.velocity_m_s = np.array([0.0, 0.2, 0.0])
    f._recent_frames.append(_frame(TURN_BACK[0], TURN_BACK[0] + [0.0, 1.0, 0.0]))
    cells = f._new_blind_cells(TURN_BACK, f.map, f.config.robot_radius_m + BLIND_SWEEP_MARGIN_M)
    corner = _box_distance_m((cells + 0.5) * RES, BLOCK_LO, BLOCK_HI) < RES
    assert corner.sum() >= 20  # the block's corner is blind on that path
    return f


def test_a_slow_vehicle_is_committed_only_to_its_own_stopping_distance():
    f, link = make_flight()
    link.velocity_m_s = np.array([0.0, 0.2, 0.0])
    slow = f._committed_m()
    link.velocity_m_s = np.array([1.0, 0.0, 0.0])
    assert slow < 0.2 < f._committed_m()
    link.velocity_m_s = np.array([np.nan, 0.0, 0.0])
    assert f._committed_m() == f._committed_m() > 0.5  # an unknown speed counts as the cruise speed


def test_blind_cells_near_the_start_are_obstacles_to_the_next_plan_and_it_keeps_clear_of_them():
    """The cost leaves out the blind cells whose zone covers the start; near it they are
    obstacles instead, beyond the body's own place, and only while shadows count."""
    f = _flight_with_blind_block_corner()
    start = TURN_BACK[0]
    near = f._near_blind_cells(f.map, start)
    centres = (near + 0.5) * RES
    distance = np.linalg.norm(centres - start, axis=1)
    assert len(near) >= 20 and distance.max() <= 1.0 + 1e-9 and distance.min() > f.config.robot_radius_m
    shadowed = f._planning_grid(f.map, None, True, start)
    assert shadowed.occupied[tuple(near.T)].all()
    bare = f._planning_grid(f.map, None, False, start)
    assert not bare.occupied[tuple(near.T)].any()
    # To the south, down the block's east side (where the flight's plan went): the path keeps
    # its planning radius from them once off its start (without them: 0.38 m of 0.4 m).
    path = f._plan_sync(start, "astar", view=f.map, goal_m=np.array([2.6, 0.6, 2.5])).path
    dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
    gap = np.linalg.norm(dense[:, None, :] - centres[None], axis=2).min(axis=1)
    leaving = np.linalg.norm(dense - start, axis=1) > 0.5  # (the plan may step off its start first)
    assert gap[leaving].min() >= f._planning_radius_m()
    assert _box_distance_m(dense, BLOCK_LO, BLOCK_HI).min() >= f._planning_radius_m() + 0.1


def test_the_climb_mask_blocks_centres_whose_top_rises_into_unseen_space_near_the_start_only():
    from companion.blind_sweep import blind_climb_mask

    unseen = np.ones((40, 20, 30), dtype=bool)
    unseen[25:, :, :] = False  # seen from afar, further on
    mask = blind_climb_mask(unseen, (10, 10, 5), top_cells=5, near_cells=15)
    assert not mask[:, :, :6].any()  # the start's layer and below: level flight is never blocked
    assert mask[10, 10, 6] and mask[20, 10, 20]  # a climb straight up, and one 1 m ahead
    assert not mask[26, 10, 12]  # the top where it was seen
    assert not mask[10, 10, 25:].any()  # a top above the grid counts as seen (the ceiling's business)
    assert not mask[10 + 16, 10, 10] and mask[10 + 14, 10, 10]  # near the start only


def test_a_plan_from_a_hover_climbs_only_where_the_camera_sees_its_top():
    """Nothing seen yet: the plan's first 1.5 m stay level; with the camera's view ahead
    seen clear, it may climb within that view, which a steep climb leaves."""
    start, goal = np.array([1.0, 2.5, 1.0]), np.array([5.0, 2.5, 2.2])

    def highest_near_start(frames):
        f, _ = make_flight()
        for frame in frames:
            f._recent_frames.append(frame)
        path = f._plan_sync(start, "astar", view=f.map, goal_m=goal).path
        dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
        near = np.hypot(*(dense[:, :2] - start[:2]).T) <= 1.4
        return float(dense[near, 2].max()), f

    blind, f = highest_near_start([])
    assert blind <= start[2] + RES
    looking, f = highest_near_start([_frame(start, start + [1.0, 0.0, 0.0])])
    assert looking > start[2] + RES
    # and the planning ladder's last rung (no shadows) climbs as it likes
    assert f._plan_sync(start, "astar", view=f.map, goal_m=goal, shadowed=False).path is not None


def test_a_plan_boxed_in_by_the_near_rules_is_made_without_them():
    """In a pit (walls 1 m round the start, up to 1.45 m, their tops unseen) the only way
    on climbs at once: the plan drops the blind-climb rule rather than fail."""
    f, _ = make_flight()
    start, goal = np.array([2.0, 2.5, 1.0]), np.array([6.0, 2.5, 1.0])
    ring = np.arange(-1.0, 1.01, 0.1)
    xy = [(2.0 + d, 2.5 + side) for d in ring for side in (-1.0, 1.0)] + \
        [(2.0 + side, 2.5 + d) for d in ring for side in (-1.0, 1.0)]
    f.map.insert_points(np.array([[x, y, z] for x, y in xy for z in np.arange(0.05, 1.45, 0.1)]),
                        origin_world=start)
    with pytest.raises(PlanningError):
        f._plan_once(start, "astar", view=f.map, goal_m=goal, near_rules=True)
    path = f._plan_sync(start, "astar", view=f.map, goal_m=goal).path
    assert path[:, 2].max() > 1.5 and np.linalg.norm(path[-1] - goal) < 0.2


def test_a_start_boxed_in_by_near_blind_cells_plans_without_them():
    """Blind cells all round the start, within 1 m (as under indoor-unstructured-3d's
    hanging block on PX4): with them as obstacles the start is boxed in; the plan is made
    without them rather than hold."""
    f, _ = make_flight()
    start, goal = np.array([2.0, 2.5, 1.2]), np.array([6.0, 2.5, 1.2])
    ring = [start + 0.55 * np.array([math.cos(a) * math.cos(e), math.sin(a) * math.cos(e), math.sin(e)])
            for a in np.linspace(0, 2 * math.pi, 48, endpoint=False) for e in np.linspace(-1.2, 1.2, 9)]
    cells = np.unique(np.floor(np.array(ring) / RES).astype(np.int64), axis=0)
    f._blind, f._blind_shape = np.ravel_multi_index(cells.T, f.map.shape), f.map.shape
    assert len(f._near_blind_cells(f.map, start)) == len(cells)
    with pytest.raises(PlanningError):
        f._plan_once(start, "astar", view=f.map, goal_m=goal, near_rules=True)
    path = f._plan_sync(start, "astar", view=f.map, goal_m=goal).path
    assert np.linalg.norm(path[-1] - goal) < 0.2
