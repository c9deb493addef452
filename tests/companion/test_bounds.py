"""The ground and the operating area are known obstacles from take-off: plans and the guard
keep the robot radius plus the margin from the floor, the ceiling and the sides, though the
camera never saw them."""

from __future__ import annotations

import numpy as np
import pytest

from companion import guard
from planners.trajectory import time_parametrise
from companion.flight import face_spare_m
from tests.companion.test_failsafes import make_flight


def _under_a_hanging_wall(f):
    """A wall across the room at x = 5 from z = 1.3 to the ceiling (3 m), seen: the way on
    is beneath it, along a floor that nothing has seen."""
    y, z = np.meshgrid(np.arange(0.05, 5.0, 0.1), np.arange(1.35, 3.0, 0.1), indexing="ij")
    wall = np.column_stack([np.full(y.size, 5.05), y.ravel(), z.ravel()])
    f.map.add_prior(wall)


def test_plans_keep_clear_of_an_unseen_floor():
    f, _ = make_flight()
    _under_a_hanging_wall(f)
    assert not f.map.known_grid()[:, :, :3].any(), "the floor was never seen"
    planned = f._plan_sync(np.array([1.0, 1.0, 1.0]), "astar")
    need = f.config.robot_radius_m + f._margin_m
    assert planned.path[:, 2].min() >= need - 1e-6, "a plan ran within the robot radius plus margin of the floor"
    under = planned.path[np.abs(planned.path[:, 0] - 5.05) < 0.3]
    assert len(under) and under[:, 2].max() <= 1.3 - need + 1e-6  # and it did go beneath the wall
    assert planned.path[:, 1].min() >= need - 1e-6  # the south side too


def test_a_goal_near_the_floor_is_reached_with_a_smaller_margin_not_refused():
    f, _ = make_flight()
    f.goal = np.array([9.0, 2.5, 0.55])  # as near the floor as a mission may ask: the least margin (0.1 m) fits
    f._margin_m = 0.1
    planned = f._plan_sync(np.array([1.0, 2.5, 1.0]), "astar")
    np.testing.assert_allclose(planned.path[-1], f.goal)
    assert planned.path[:, 2].min() >= 0.4 - 1e-6


def test_the_guard_sees_the_floor_and_the_walls_of_the_area():
    lo, hi = np.zeros(3), np.array([10.0, 5.0, 3.0])
    centres = guard.bounds_centres((4.0, 2.5, 0.5), 1.2, lo, hi, 0.1)
    assert len(centres) and np.allclose(centres[:, 2], -0.05)  # only the floor is within reach
    verdict = guard.check((4.0, 2.5, 0.5), (0.0, 0.0, -0.6), centres, 0.1, 0.3, 0.25, 0.4, 0.5)
    assert verdict.escape_point_m is not None and verdict.escape_point_m[2] >= 0.7 - 1e-6
    assert guard.check((4.0, 2.5, 1.5), (0.0, 0.0, 0.0), guard.bounds_centres((4.0, 2.5, 1.5), 1.2, lo, hi, 0.1),
                       0.1, 0.3, 0.25, 0.4, 0.5).escape_point_m is None
    corner = guard.bounds_centres((9.8, 4.8, 2.8), 0.5, lo, hi, 0.1)
    assert {round(v, 2) for v in corner[:, 0]} >= {10.05} and {round(v, 2) for v in corner[:, 1]} >= {5.05}
    assert np.isclose(corner[:, 2], 3.05).any()
    d, _ = guard.box_distances(np.array([[9.8, 4.8, 2.8]]), corner, 0.05)
    assert abs(d[0] - 0.2) < 1e-6  # to the nearest face, exactly


def test_the_flight_guard_trips_on_the_floor(monkeypatch):
    f, link = make_flight()
    f.log.cruise_start_s = 0.0
    link.position_m = np.array([4.0, 2.5, 0.45])
    link.velocity_m_s = np.array([0.0, 0.0, -0.5])
    f._guard(1.0)
    # held above where it is: it needs its stopping distance to turn round
    assert f.log.guard_trips == 1 and f.hold_point[2] > 0.45
    assert "guard" in f.log.failsafes[-1]


def test_the_guard_leaves_out_the_trails_of_tracked_movers_but_not_where_they_are():
    """A mover's trail (voxels with no return since it was there) is left out of the guard's
    view, as out of the planning grid: a trail tripped the guard 46 times in one flight.
    Where the mover is now stays in."""
    from companion.tracking import Movers

    f, link = make_flight()
    f.log.cruise_start_s = 0.0
    y, z = np.meshgrid(np.arange(2.0, 3.0, 0.1), np.arange(0.8, 1.6, 0.1), indexing="ij")
    blob = np.column_stack([np.full(y.size, 5.05), y.ravel(), z.ravel()])  # where a mover was seen
    f.map.add_prior(blob)
    link.position_m = np.array([4.6, 2.5, 1.2])
    link.velocity_m_s = np.array([0.5, 0.0, 0.0])
    f._guard(1.0)
    assert f.log.guard_trips == 1  # as a wall, it trips the guard
    f._guard_hold = None
    f.tracker.snapshot = lambda now: Movers(now=[(np.array([5.05, 2.5, 1.2]), 0.5)], trail=[])
    f._guard(1.1)
    assert f.log.guard_trips == 2  # as the mover where it is now, it still does: the last defence
    f._guard_hold = None
    frame = f.map.frames_integrated + 1  # (a prior map has no returns: mark them as returns of frame 1)
    f.map._last_hit.reshape(f.map.shape)[f.map.occupied_grid().occupied] = 1
    f.tracker.snapshot = lambda now: Movers(now=[], trail=[(np.array([5.05, 2.5, 1.2]), 0.5, frame)])
    f._guard(1.2)
    assert f.log.guard_trips == 2  # as where the mover has been, with no return since, it does not


def test_the_guard_never_holds_nearer_another_wall_than_where_the_vehicle_is():
    """In a gap between an obstacle and a side of the area, a push away from the one must
    not end at the other (measured: a hold 0.29 m from a side, inside the robot radius)."""
    lo, hi = np.zeros(3), np.array([10.0, 5.0, 3.0])
    x, z = np.meshgrid(np.arange(3.05, 5.0, 0.1), np.arange(0.05, 3.0, 0.1), indexing="ij")
    wall = np.column_stack([x.ravel(), np.full(x.size, 3.95), z.ravel()])  # a wall face at y = 4.0
    here = np.array([4.0, 4.45, 1.5])  # 0.45 m from the wall, 0.55 m from the north side
    centres = np.vstack([wall, guard.bounds_centres(here, 1.5, lo, hi, 0.1)])
    verdict = guard.check(here, (0.0, -0.5, 0.0), centres, 0.1, 0.3, 0.25, 0.6, 0.5)
    assert verdict.escape_point_m is not None
    room = guard.Clearance(wall, 0.1, lo, hi)
    assert room(verdict.escape_point_m[None, :])[0] >= room(here[None, :])[0] - 1e-9
    assert hi[1] - verdict.escape_point_m[1] > 0.3  # not pushed into the north side


def test_the_guard_does_not_stop_a_steady_vehicle_where_nowhere_has_more_room():
    """Under a hanging wall, in a low window over the floor, a vehicle about 0.25 m beyond its
    radius from the wall's bottom and from the floor at once, flying along the window: a hold
    would be where it is (nowhere has more room), so the guard lets it fly on. Closing on the
    floor, or nearer than 0.15 m beyond its radius, it still holds."""
    f, link = make_flight()
    f.log.cruise_start_s = 0.0
    y, x = np.meshgrid(np.arange(0.05, 5.0, 0.1), np.arange(4.05, 6.0, 0.1), indexing="ij")
    f.map.add_prior(np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 1.15)]))  # the wall's bottom at 1.1 m
    f._margin_m = 0.35  # the window's margin: the guard trips within 0.3 + 0.25 m
    link.position_m = np.array([5.0, 2.5, 0.53])  # 0.53 m from the floor, 0.57 m from the wall's bottom
    link.velocity_m_s = np.array([0.6, 0.0, 0.0])
    f._guard(1.0)
    assert f.log.guard_trips == 0
    link.velocity_m_s = np.array([0.3, 0.0, -0.3])  # sinking to the floor
    f._guard(1.1)
    assert f.log.guard_trips == 1
    f._guard_hold = None
    link.position_m = np.array([5.0, 2.5, 0.42])  # steady, but only 0.12 m beyond its radius from the floor
    link.velocity_m_s = np.array([0.6, 0.0, 0.0])
    f._guard(1.2)
    assert f.log.guard_trips == 2


def test_the_areas_sides_and_ceiling_are_kept_further_off_but_not_past_a_goal():
    from companion.flight import FlightConfig, within_area_margin

    c = FlightConfig(bounds_min=(0.0, 0.0, 0.0), bounds_max=(20.0, 10.0, 5.0), robot_radius_m=0.3, area_margin_m=0.3)
    inner = within_area_margin(c, [np.array([2.0, 4.0, 0.1]), np.array([19.0, 9.0, 3.0])])
    np.testing.assert_allclose(inner.bounds_min, [0.3, 0.3, 0.0])  # the floor stays
    # a goal 1 m from two faces keeps the robot radius, the largest margin and two cells (1 m)
    np.testing.assert_allclose(inner.bounds_max, [20.0, 10.0, 4.7])
    inner = within_area_margin(c, [np.array([2.0, 4.0, 0.1]), np.array([18.0, 8.8, 3.0])])
    np.testing.assert_allclose(inner.bounds_max, [19.7, 9.8, 4.7])
    near = within_area_margin(c, [np.array([2.0, 4.0, 0.1]), np.array([19.6, 9.0, 4.6])])
    # a goal 0.4 m from the east face and the ceiling: they move in only as far as it allows
    np.testing.assert_allclose(near.bounds_max, [20.0, 10.0, 5.0])
    assert within_area_margin(FlightConfig(bounds_min=(0, 0, 0), bounds_max=(9, 9, 9), area_margin_m=0.0), []) \
        .bounds_max == (9, 9, 9)


def test_the_ground_is_the_floor_unless_the_vehicle_stood_well_below_it():
    from companion.flight import FlightConfig, ground_height_m

    c = FlightConfig(bounds_min=(0.0, 0.0, 1.0), bounds_max=(20.0, 10.0, 5.0))
    assert ground_height_m(c, None) == 1.0
    assert ground_height_m(c, 0.6) == 1.0  # on the floor, its estimate 0.4 m off
    assert ground_height_m(c, 0.05) == 0.05  # a floor 1 m up: a minimum height; the ground is where it stood
    assert ground_height_m(c, 3.0) == 1.0  # airborne at the start: the floor it was given
    assert ground_height_m(FlightConfig(bounds_min=(0, 0, 1.0), bounds_max=(9, 9, 9), ground_z_m=-2.0), 0.05) == -2.0


def test_the_sides_and_the_goal_move_with_the_correction_across_and_plans_keep_off_them():
    """The area's sides and the waypoints are known in the autopilot's frame: when keyframes
    move the map's frame off it (`companion.drift`), plans, the guard and the goal follow, so
    that the estimate keeps to the sides as it does with no correction."""
    f, link = make_flight()
    goal = np.array(f.goal)
    np.testing.assert_allclose(f._goal_m(), goal)  # no correction: the waypoint as given
    assert f._walls_inset_m() is None
    f.drift.offset_m = np.array([-0.4, 0.3, 0.05])  # (the height's share is the ground's: not carried)
    lo, hi = f._area_m()
    np.testing.assert_allclose(lo, [0.0, 0.3, 0.0])  # moved in where the correction moves a side in ...
    np.testing.assert_allclose(hi, [9.6, 5.0, 3.0])  # ... and out no further than the map's grid
    carried = f._goal_m()
    np.testing.assert_allclose(carried, goal + [-0.4, 0.3, 0.0])
    planned = f._plan_sync(np.array([1.0, 1.0, 1.0]), "astar")
    need = f.config.robot_radius_m + f._margin_m
    np.testing.assert_allclose(planned.path[-1], carried, atol=0.1)
    assert planned.path[:, 1].min() >= 0.3 + need - 1e-6, "a plan ran within the margin of the moved south side"
    # at the carried goal, the autopilot's own estimate is at the waypoint it was given
    link.position_m = carried - f.drift.offset_m + [0.0, 0.0, 0.05]
    np.testing.assert_allclose(link.position_m[:2], goal[:2])
    assert f._at_goal(f.link.position_m)
    # a waypoint is not carried nearer a face than the robot radius, the largest tracking
    # margin and two cells (1 m), or than it was if it was nearer
    f.drift.offset_m = np.array([0.6, -0.6, 0.0])
    np.testing.assert_allclose(f._goal_m(), [9.0, 1.0, 1.0])  # (carried: 9.6, 0.4; the area: x to 10, y from 0)
    f.goal = np.array([8.0, 2.0, 1.0])
    np.testing.assert_allclose(f._goal_m(), [8.6, 1.4, 1.0])  # (room enough: carried all the way)
    f.drift.offset_m = np.array([1.5, -1.5, 0.0])
    np.testing.assert_allclose(f._goal_m(), [9.0, 1.0, 1.0])  # (carried no nearer than 1 m)


def test_a_waypoint_too_near_a_face_for_the_margin_is_reached_within_its_tolerance():
    """A plan whose waypoint's cell the margin blocks ends at the nearest free cell within the
    goal tolerance (less 0.1 m and half a cell's diagonal: one cell), and the vehicle there
    has reached the waypoint; further off, no plan."""
    from planners import PlanningError

    f, link = make_flight()
    f.goal = np.array([9.0, 4.35, 1.0])  # 0.65 m from the north face: its cell is 0.6 m off, too near
    planned = f._plan_sync(np.array([1.0, 1.0, 1.0]), "astar", margin_m=0.3)
    end = planned.path[-1]
    assert 0.05 < np.linalg.norm(end - f.goal) < f.config.goal_tolerance_m - 0.1
    assert 5.0 - end[1] > f.config.robot_radius_m + 0.3  # kept the margin from the face
    f.trajectory = time_parametrise(planned.path, speed_m_s=1.0)
    link.position_m = end.copy()
    assert f._at_goal(f.link.position_m) and not f._goal_moved_off_the_end()
    link.position_m = end + [0.0, -0.2, 0.0]
    assert not f._at_goal(f.link.position_m)
    f.drift.offset_m = np.array([-0.3, 0.0, 0.0])  # a keyframe moved the waypoint after the plan
    assert f._goal_moved_off_the_end()
    f.drift.offset_m = np.zeros(3)
    f.goal = np.array([9.0, 4.45, 1.0])  # 0.55 m from the face: nothing free within a cell of it
    with pytest.raises(PlanningError):
        f._plan_sync(np.array([1.0, 1.0, 1.0]), "astar", margin_m=0.3)


def test_the_nearest_free_cell_within_a_ball():
    from mapping.connectivity import nearest_free_cell

    free = np.zeros((9, 9, 9), dtype=bool)
    free[6, 6, 4] = True  # 2.83 cells from the centre: in the cube of 3, outside the ball of 2
    assert nearest_free_cell(free, (4, 4, 4), 3) == (6, 6, 4)
    assert nearest_free_cell(free, (4, 4, 4), 2, ball=True) is None
    assert nearest_free_cell(free, (4, 4, 4), 3, ball=True) == (6, 6, 4)


def test_a_vehicle_that_must_wait_waits_out_from_what_is_near_it():
    """A hold (a plan failed, the replan rate bound) is moved out from mapped obstacles to the
    margin paths are pushed to, by at most 0.5 m, and not into another wall or a face."""
    f, link = make_flight()
    y, z = np.meshgrid(np.arange(0.05, 5.0, 0.1), np.arange(0.05, 3.0, 0.1), indexing="ij")
    f.map.add_prior(np.column_stack([np.full(y.size, 5.05), y.ravel(), z.ravel()]))  # a wall across at x = 5
    link.position_m = np.array([4.6, 2.5, 1.5])  # 0.4 m from the wall's face: 0.1 m beyond the robot
    f._hold_here()
    held = f.hold_point  # out to 0.3 + 0.1 (the margin, unmeasured) + 0.2 m, 0.2 m back
    assert 4.6 - 0.5 - 1e-9 <= held[0] < 4.6 - 0.15
    np.testing.assert_allclose(held[1:], [2.5, 1.5], atol=1e-6)
    link.position_m = np.array([2.0, 2.5, 1.5])  # far from everything: held where it is
    f._hold_here()
    np.testing.assert_allclose(f.hold_point, [2.0, 2.5, 1.5])
    link.position_m = np.array([4.6, 0.45, 1.5])  # in a corner of the wall and the south face
    f._hold_here()
    assert f.hold_point[0] < 4.6 and f.hold_point[1] > 0.45  # out from both


def _height_unseen_for(f, seconds: float) -> None:
    """The ground showed the estimate wandering, and no frame has seen it for `seconds`."""
    f.drift.wander_seen_s, f.drift.ground_seen_s = 0.0, 0.0
    f.clock.t = seconds


def test_floor_and_ceiling_move_in_while_the_height_is_unseen_and_plans_and_the_guard_keep_off_them():
    """A height corrected only on the ground may wander while no frame sees it: the area's
    floor and ceiling move in by that uncertainty (at most a fifth of the room's height less
    the robot), plans keep off the moved faces, the guard holds a vehicle that is beyond
    them back inside, and the landing still goes down to the floor."""
    f, link = make_flight()
    lo, hi = f._area_m()
    assert lo[2] == 0.0 and hi[2] == 3.0 and f._walls_inset_m() is None  # nothing unseen yet
    _height_unseen_for(f, 1.0)
    band = f.drift.config.height_wander_m_per_sqrt_s  # 0.3 m after 1 s
    lo, hi = f._area_m()
    np.testing.assert_allclose([lo[2], hi[2]], [band, 3.0 - band])
    f._setpoint()  # (the decision loop's tick says so)
    _height_unseen_for(f, 100.0)
    f._setpoint()
    lo, hi = f._area_m()
    cap = 0.2 * (3.0 - 2 * f.config.robot_radius_m)  # 0.48 m: this 3 m room keeps room to fly
    np.testing.assert_allclose([lo[2], hi[2]], [cap, 3.0 - cap])
    said = [e for e in f.log.events if "more from the floor and the ceiling" in e]
    assert len(said) == 1 and "keeping 0.48 m" in said[0], f.log.events  # once, as it began
    np.testing.assert_allclose(f._area_m(height_band=False)[0][2], 0.0)  # (the landing's floor)
    f.goal = np.array([9.0, 2.5, 1.5])
    planned = f._plan_sync(np.array([1.0, 2.5, 1.5]), "astar")
    need = f.config.robot_radius_m + f._margin_m
    assert planned.path[:, 2].min() >= cap + need - 1e-6 and planned.path[:, 2].max() <= 3.0 - cap - need + 1e-6
    # a vehicle up by the old ceiling is held back below the moved one
    f.log.cruise_start_s = 0.0
    link.position_m = np.array([5.0, 2.5, 2.45])
    link.velocity_m_s = np.array([0.0, 0.0, 0.1])
    f._guard(f.clock.now())
    assert f._guard_hold is not None and f._guard_hold[2] <= 3.0 - cap - f.config.robot_radius_m, f._guard_hold


def test_plans_that_can_afford_it_keep_more_room_from_the_sides_away_from_the_waypoints():
    """The area's faces are known only through the estimate: the rungs that can afford it keep
    `area_room_en_route_m` more from the sides, except near the waypoints and
    the start, where a face comes no nearer than the largest margin allows."""
    f, _ = make_flight(area_room_en_route_m=0.5)  # area 10 x 5 x 3, start (1, 1, 1)-ish, goal (9, 1, 1)
    low, high = f._en_route_insets()
    res = f.config.resolution_m
    north = high[1][:, 0]  # the high-y face along x
    assert north[int(5.0 / res)] == 0.5, "mid-route, the whole room"
    assert high[1].shape == (f.map.shape[0], 1) and low[0].shape == (f.map.shape[1], 1)
    south = low[1][:, 0]  # the goal (9, 1) is 1 m from the south face: kept free at the largest margin
    spare = face_spare_m(f.config)
    assert south[int(9.05 / res)] <= max(1.0 - spare, 0.0) + 1e-9 and south[int(5.0 / res)] == 0.5
    assert low[2] == 0.0 and high[2] == 0.0, "the floor and the ceiling have their own band"
    # the plan in the conservative rung keeps the room, the fallback rung does not ask it
    f.goal = np.array([9.0, 4.4, 1.0])  # start and goal both by the north face: straight along it ...
    wide = f._plan_sync(np.array([1.0, 4.4, 1.0]), "astar", margin_m=0.1, shadowed=True).path
    narrow = f._plan_sync(np.array([1.0, 4.4, 1.0]), "astar", margin_m=0.1, shadowed=False).path
    mid = lambda p: p[(p[:, 0] > 4.0) & (p[:, 0] < 6.0)]  # noqa: E731
    assert mid(wide)[:, 1].max() <= 5.0 - 0.5 - f.config.robot_radius_m - 0.1 + res
    assert mid(narrow)[:, 1].min() > 4.3, "... unless the rung keeps the room"


def test_a_way_past_a_wall_by_a_side_is_flown_with_the_side_at_its_least_room_not_without_shadows():
    """The en-route room may close a gap between a wall and a side (a switchback's turn):
    the ladder then drops the room before it drops the unseen shadows."""
    f, _ = make_flight(area_room_en_route_m=0.5)
    ys, zs = np.meshgrid(np.arange(0.0, 3.6, 0.05), np.arange(0.0, 3.0, 0.05), indexing="ij")
    f.map.add_prior(np.column_stack([np.full(ys.size, 5.0), ys.ravel(), zs.ravel()]))  # open 3.6-5 m
    f.map.has_prior = False  # as if the camera had seen it: shadows count
    start, f.goal = np.array([1.0, 2.0, 1.5]), np.array([9.0, 2.0, 1.5])
    tries = [(0.1, True, True), (0.1, True, False), (0.1, False, False)]
    assert f._margins_with_a_route(start, tries) == [(0.1, True, False)]
    path = f._plan_sync(start, "astar", margin_m=0.1, shadowed=True, en_route=False).path
    assert path[:, 1].max() > 3.6 + f.config.robot_radius_m  # round the wall's end, by the side


def test_a_goal_one_metre_from_two_faces_can_be_planned_to_at_the_largest_margin():
    """The faces move in by the area margin, but not so far that a goal near them is blocked
    at a margin the vehicle's tracking may ask for, even carried by the correction across.

    Why: with the robot radius and 0.2 m of spare, such a goal came 0.7 m from the faces and
    every plan at the 0.45-0.5 m margins PX4's tracking asked for failed, for 70 s
    (indoor-dynamic-3d, astar, at 5815442)."""
    from companion.flight import Flight, FlightConfig
    from tests.companion.test_failsafes import FakeClock, FakeLink

    link = FakeLink()
    config = FlightConfig((0, 0, 0), (10, 5, 3), max_lead_m=1e9, unseen_speed_share=1.0)  # default area margins
    f = Flight(link, "tcp:127.0.0.1:1", [9.0, 4.0, 1.5], config)
    f.clock = FakeClock()
    for offset in ([0.0, 0.0], [0.3, 0.3], [-0.3, 0.2]):
        f.drift.offset_m = np.array([*offset, 0.0])
        goal = f._goal_m()
        lo, hi = f._area_m()
        assert np.all(hi[:2] - goal[:2] >= f.config.robot_radius_m + f.config.max_tracking_margin_m), (offset, goal, hi)
        path = f._plan_sync(np.array([2.0, 2.0, 1.5]), "astar", margin_m=f.config.max_tracking_margin_m).path
        assert path is not None and np.linalg.norm(path[-1] - goal) < f.config.goal_tolerance_m, offset



def test_a_waypoint_near_the_sides_is_held_further_in_within_its_tolerance():
    """The sides are known only through the estimate: a waypoint nearer them than
    `goal_side_room_m` is held further in, by no more than the goal tolerance less 0.1 m,
    and plans end there; a waypoint with the room stays where it is."""
    from companion.flight import side_room_step_m

    f, link = make_flight(goal_side_room_m=1.3)  # area 10 x 5 x 3, waypoint (9, 1, 1): 1 m from two sides
    held = f._goal_m()
    step = held - np.array([9.0, 1.0, 1.0])
    assert step[0] < -0.1 and step[1] > 0.1 and step[2] == 0.0, held  # in from the east and the south side
    assert np.linalg.norm(step) <= f.config.goal_tolerance_m - 0.1 + 1e-9
    planned = f._plan_sync(np.array([1.0, 1.5, 1.0]), "astar")
    assert np.linalg.norm(planned.path[-1] - held) < 0.1 + 1e-6
    link.position_m = held.copy()
    assert f._at_goal(f.link.position_m)
    f.goal = np.array([5.0, 2.5, 1.0])  # room on every side
    np.testing.assert_allclose(f._goal_m(), f.goal)
    # one side only: the whole step straight in; never past the middle of a narrow area
    np.testing.assert_allclose(side_room_step_m([5.0, 4.5, 1.0], [0, 0, 0], [10, 5, 3], 1.3, 0.2), [0.0, -0.2, 0.0])
    np.testing.assert_allclose(side_room_step_m([5.0, 0.9, 1.0], [0, 0, 0], [10, 2, 3], 1.3, 0.2), [0.0, 0.1, 0.0])
    np.testing.assert_allclose(side_room_step_m([5.0, 0.2, 1.0], [0, 0, 0], [10, 5, 3], 0.0, 0.2), [0.0, 0.0, 0.0])


def test_the_en_route_room_follows_the_estimates_reported_accuracy():
    """The sides are known only through the estimate: en route they are kept by as much as the
    autopilot says its horizontal position may be off (GPS_RAW_INT h_acc), times a share,
    between the least room and the most, and said when it changes or is more than the most."""
    f, link = make_flight(area_room_en_route_m=0.5, area_room_en_route_max_m=1.0, area_room_accuracy_share=1.0)
    res = f.config.resolution_m
    mid_north = lambda: f._en_route_insets()[1][1][int(5.0 / res), 0]  # noqa: E731
    assert f._en_route_room_m() == 0.5 and mid_north() == 0.5, "no report: the least room"
    link.horizontal_accuracy_m = 0.82  # rounded up to 0.1 m
    assert f._en_route_room_m() == pytest.approx(0.9) and mid_north() == pytest.approx(0.9)
    south = f._en_route_insets()[0][1][:, 0]  # the goal (9, 1) is 1 m from the south face: still kept free there
    assert south[int(9.05 / res)] <= max(1.0 - face_spare_m(f.config), 0.0) + 1e-9
    link.horizontal_accuracy_m = 0.2  # better than the least: the least
    assert f._en_route_room_m() == 0.5
    link.horizontal_accuracy_m = 2.5  # worse than the most: the most, and said once
    assert f._en_route_room_m() == 1.0 and f._en_route_room_m() == 1.0
    said = [e for e in f.log.events if "worse than the most room" in e]
    assert len(said) == 1 and "2.50 m" in said[0]
    assert any("kept 0.9 m further en route" in e for e in f.log.events)
    f2, link2 = make_flight(area_room_en_route_m=0.0)  # off: stays off whatever is reported
    link2.horizontal_accuracy_m = 0.9
    assert f2._en_route_room_m() == 0.0 and f2._en_route_insets() is None


def test_a_plan_keeps_the_sides_by_the_reported_accuracy_mid_route():
    """Start and goal both by the north face: mid-route the plan keeps the reported accuracy
    (0.9 m) and the robot radius from it, where with no report it kept 0.5 m."""
    f, link = make_flight(area_room_en_route_m=0.5, area_room_accuracy_share=1.0)
    f.goal = np.array([9.0, 4.4, 1.0])
    start = np.array([1.0, 4.4, 1.0])
    mid = lambda p: p[(p[:, 0] > 4.0) & (p[:, 0] < 6.0)]  # noqa: E731
    at_least = mid(f._plan_sync(start, "astar", margin_m=0.1, shadowed=True).path)[:, 1].max()
    link.horizontal_accuracy_m = 0.9
    kept = mid(f._plan_sync(start, "astar", margin_m=0.1, shadowed=True).path)[:, 1].max()
    assert kept <= 5.0 - 0.9 - f.config.robot_radius_m - 0.1 + f.config.resolution_m
    assert kept < at_least - 0.3


def test_the_en_route_room_is_a_share_of_the_reported_accuracy():
    """Off by default (the least room whatever is reported); three quarters of PX4 SIH's 0.9 m is 0.7 m."""
    f, link = make_flight(area_room_en_route_m=0.5)
    link.horizontal_accuracy_m = 0.9
    assert f._en_route_room_m() == pytest.approx(0.5)
    assert sum("accurate to 0.90 m" in e for e in f.log.events) == 1, "said once, even when not used"
    f, link = make_flight(area_room_en_route_m=0.5, area_room_accuracy_share=0.75)
    link.horizontal_accuracy_m = 0.9
    assert f._en_route_room_m() == pytest.approx(0.7)
    link.horizontal_accuracy_m = 1.5  # 1.125 m wanted, 1.0 kept: said
    assert f._en_route_room_m() == pytest.approx(1.0)
    assert any("worse than the most room" in e for e in f.log.events)
