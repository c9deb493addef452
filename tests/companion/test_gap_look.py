"""Looking at where the way on narrows through unseen space (`companion.gap_look`)."""

import math

import numpy as np

from companion.gap_look import LOOKS_PER_SPOT, GapLook, ViewCone, find_gap_look, look_schedule
from mapping.connectivity import joined
from mapping.raster import OccupancyGrid, free_at_radii

RES = 0.1
CONE = ViewCone(vfov_deg=58.0, min_range_m=0.3, max_range_m=8.0, pitch_deg=0.0)
ROBOT_M, LEAST_MARGIN_M = 0.3, 0.25


def _wall_across(top_seen_m: float):
    """A 6 x 4 x 3 m room, a wall across it at x = 3.0-3.2 m from the floor to the ceiling,
    seen (mapped and observed) up to `top_seen_m`; above that and beyond the wall, unseen."""
    shape = (60, 40, 30)
    occupied = np.zeros(shape, dtype=bool)
    known = np.zeros(shape, dtype=bool)
    known[:30] = True  # the vehicle's side of the wall
    seen_top = int(round(top_seen_m / RES))
    occupied[30:32, :, :seen_top] = True
    known[30:32, :, :seen_top] = True
    known[30:32, :, seen_top:] = False
    grid = OccupancyGrid(occupied, np.zeros(3), RES)
    bare, flyable = free_at_radii(grid, [ROBOT_M, ROBOT_M + LEAST_MARGIN_M])
    return grid, known, bare, flyable


def _look(top_seen_m, tried=(), vehicle=(1.0, 2.0, 1.2)):
    grid, known, bare, flyable = _wall_across(top_seen_m)
    goal_cell = (50, 20, 12)
    return find_gap_look(bare, flyable, known, grid.occupied, grid.origin_m, RES, np.array(vehicle), goal_cell,
                         np.array(vehicle), CONE, list(tried))[0], (grid, known, bare, flyable)


def test_an_unseen_wall_top_that_keeps_a_route_open_is_looked_at_from_where_the_camera_sees_it():
    look, (grid, known, bare, flyable) = _look(top_seen_m=2.0)
    assert look is not None
    # The premise: no plan fits at the least margin, but the bare robot's route is open.
    assert joined(bare, (10, 20, 12), (50, 20, 12)) and not joined(flyable, (10, 20, 12), (50, 20, 12))
    spot_cell = tuple(np.floor(look.look_at_m / RES).astype(int))
    assert not known[spot_cell]  # the spot is unseen ...
    assert 2.9 <= look.look_at_m[0] <= 3.3 and look.look_at_m[2] > 2.0  # ... the wall's top
    view_cell = tuple(np.floor(look.view_m / RES).astype(int))
    assert flyable[view_cell] and look.view_m[0] < 3.0  # flyable to, on the vehicle's side
    offset = look.look_at_m - look.view_m
    elevation = math.degrees(math.atan2(offset[2], np.linalg.norm(offset[:2])))
    assert abs(elevation) <= CONE.vfov_deg / 2  # in the view cone, facing it
    assert 1.2 <= np.linalg.norm(offset) <= 5.0
    assert abs(look.yaw_deg - math.degrees(math.atan2(offset[1], offset[0]))) < 1e-6


def test_a_route_through_seen_space_only_is_not_looked_at():
    look, _ = _look(top_seen_m=3.0)  # the wall seen to the ceiling: sealed, nothing unseen keeps it open
    assert look is None


def test_a_spot_is_looked_at_again_from_elsewhere_then_left_out():
    first, _ = _look(top_seen_m=2.0)
    second, _ = _look(top_seen_m=2.0, tried=[first])
    assert second is not None
    if second.same_spot(first.look_at_m):
        assert np.linalg.norm(second.view_m - first.view_m) > 1.0  # not from the same place
    tried = [first] + [GapLook(first.view_m + [0.0, 0.5 * i, 0.0], first.look_at_m, 0.0)
                       for i in range(1, LOOKS_PER_SPOT)]
    third, _ = _look(top_seen_m=2.0, tried=tried)
    assert third is None or not third.same_spot(first.look_at_m)


def test_the_look_turns_the_short_way_to_face_the_spot_and_holds():
    look = GapLook(np.zeros(3), np.array([0.0, -1.0, 0.0]), -90.0)
    schedule = look_schedule(10.0, 170.0, look)
    assert schedule[0] == (10.0, 170.0)
    assert math.isclose(schedule[1][1], 270.0)  # 170 -> 270 (= -90) through 180, not back through 0
    assert schedule[2][0] > schedule[1][0] and schedule[2][1] == schedule[1][1]


def test_the_view_cone_is_read_off_a_depth_frame():
    from mapping.depth import Intrinsics, look_at
    from mapping.sensor_wire import DepthFrame
    k = Intrinsics.from_fov(320, 240, 87.0)
    tilted_up = look_at([0.0, 0.0, 1.0], [1.0, 0.0, 1.0 + math.tan(math.radians(10.0))])
    frame = DepthFrame(0.0, np.zeros((240, 320), np.float32), (k.fx, k.fy, k.cx, k.cy), tilted_up, 0.3, 8.0)
    cone = ViewCone.of_frame(frame)
    assert math.isclose(cone.pitch_deg, 10.0, abs_tol=1e-6)
    assert math.isclose(cone.vfov_deg, 2 * math.degrees(math.atan2(120, k.fy)), rel_tol=1e-9)
    assert (cone.min_range_m, cone.max_range_m) == (0.3, 8.0)


def test_a_flight_whose_plans_fail_at_the_least_margin_flies_to_look_then_plans_on():
    """Flight-level: plans fail (the wall's unseen top leaves room for the bare robot only);
    the flight flies to a viewpoint that sees the top, turns to face it, holds, and then
    plans to the waypoint again."""
    import asyncio

    from companion.flight import Flight, FlightConfig
    from mapping import parse_world, render_depth
    from mapping.depth import Intrinsics, look_at
    from mapping.sensor_wire import DepthFrame
    from tests.companion.test_failsafes import FakeClock, FakeLink

    world = parse_world({"format": "trilha-world/1", "name": "wall", "dims": 3, "resolution": 0.1,
                         "bounds": {"min": [0, 0, 0], "max": [10, 5, 3]}, "robot_radius": 0.3,
                         "start": [2, 2.5, 1.2], "goal": [8, 2.5, 1.2],
                         "obstacles": [{"type": "box", "min": [5.0, 0.0, 0.0], "max": [5.2, 5.0, 3.0]}]})
    link = FakeLink()
    link.position_m = np.array([2.0, 2.5, 1.2])
    # The least margin (0.4 m) closes the way over the wall's unseen top under the 3 m
    # ceiling; the bare robot's route check keeps it open.
    f = Flight(link, "tcp:127.0.0.1:1", [8.0, 2.5, 1.2],
               FlightConfig((0, 0, 0), (10, 5, 3), area_margin_m=0.0, tracking_margin_m=0.4,
                            max_tracking_margin_m=0.4, unseen_shadow_m=0.0, max_lead_m=1e9, unseen_speed_share=1.0))
    f.clock = FakeClock()
    f._yaw = 0.0
    # A camera with a narrow vertical view, level, 3 m from the wall: it sees the wall up to
    # about 2 m and no higher.
    width, height = 64, 24
    fx = (width / 2) / math.tan(math.radians(87.0) / 2)
    fy = (height / 2) / math.tan(math.radians(30.0) / 2)
    k = Intrinsics(fx, fy, (width - 1) / 2, (height - 1) / 2)
    pose = look_at([2.0, 2.5, 1.2], [3.0, 2.5, 1.2])
    depth = render_depth(world, k, pose, width, height, max_range_m=8.0)
    f.map.insert_depth(depth, k, pose, 8.0)
    f._recent_frames.append(DepthFrame(0.0, depth, (k.fx, k.fy, k.cx, k.cy), pose, 0.3, 8.0))
    f.trajectory = None

    async def plan_until_looking():
        f._need_plan.set()
        task = asyncio.ensure_future(f._planning_job())
        for _ in range(3000):  # (planning runs in threads: real time)
            if f._gap_look_trajectory is not None or task.done():
                break
            await asyncio.sleep(0.01)
        f._done.set()
        f._need_plan.set()
        await asyncio.wait_for(task, 30)

    asyncio.run(plan_until_looking())
    look = f._gap_look
    assert look is not None and f._gap_look_phase == "fly", f.log.events[-6:]
    assert f.log.plan_failures >= 2 and f.log.gap_looks == 1
    assert any("flying to" in e and "to look at it" in e for e in f.log.events)
    spot_cell = tuple(np.floor(look.look_at_m / 0.1).astype(int))
    assert not f.map.known_grid()[spot_cell]  # unseen: on the way over the wall's top, above the view
    assert look.look_at_m[2] > 1.7 and 3.0 <= look.look_at_m[0] <= 5.3
    assert f.trajectory is f._gap_look_trajectory
    assert np.linalg.norm(f.trajectory.positions_m[-1] - look.view_m) < 0.2  # flown to the viewpoint
    # At the viewpoint: hold there, turning to face the spot.
    end_s = f.trajectory_t0 + f.trajectory.duration_s
    f._watch_gap_look(end_s + 0.1)
    assert f._gap_look_phase == "look" and f.trajectory is None
    assert np.allclose(f.hold_point, look.view_m, atol=0.2)
    reference = f._reference()
    assert reference.yaw_track and math.isclose(reference.yaw_track[-1][1] % 360, look.yaw_deg % 360, abs_tol=1e-6)
    f._need_plan.clear()
    f._watch_gap_look(f._gap_look_until + 0.01)
    assert f._gap_look is None and f._gap_looks_tried == [look] and f._need_plan.is_set()
    assert any("looked at" in e for e in f.log.events)


def _look_with_side_seen(seen_x_cells: tuple[int, int]):
    """The wall's unseen top, with the vehicle's side of the wall seen only between the
    given x cells (the vehicle is at x = 1.0 m)."""
    grid, known, bare, flyable = _wall_across(2.0)
    known[:30] = False
    known[seen_x_cells[0]:seen_x_cells[1]] = True
    vehicle = np.array([1.0, 2.0, 1.2])
    return find_gap_look(bare, flyable, known, grid.occupied, grid.origin_m, RES, vehicle, (50, 20, 12),
                         vehicle, CONE, [], body_radius_m=ROBOT_M)[0], known


def test_the_viewpoint_keeps_the_body_in_space_the_camera_has_seen_free_where_it_can():
    """A viewpoint whose body is all in seen-free space wins over nearer ones in unseen
    space (which may be inside what is not yet mapped); with no such place, the best
    flyable one is still taken (a narrow camera sees only a thin wedge)."""
    look, known = _look_with_side_seen((14, 24))  # seen 1.4-2.4 m: nearer the vehicle, unseen
    assert look is not None
    cell = np.floor(look.view_m / RES).astype(int)
    body = known[cell[0] - 3:cell[0] + 4, cell[1] - 3:cell[1] + 4, cell[2] - 3:cell[2] + 4]
    assert body.all() and 1.7 <= look.view_m[0] <= 2.1, look.view_m
    look, known = _look_with_side_seen((9, 11))  # too thin a slice for the body
    assert look is not None  # the fallback: flyable, if unseen
