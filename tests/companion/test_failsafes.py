"""Failsafes of the decision loop, with a fake vehicle link and a fake clock."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

import companion.flight as flight_module
from companion.flight import Flight, FlightConfig
from mapping import Intrinsics, look_at, parse_world, render_depth
from planners import PlanningError, PlanStatus, create
from planners.trajectory import time_parametrise


class FakeLink:
    def __init__(self):
        import time

        self.last_telemetry_wall = time.monotonic() + 1e6  # always fresh unless a test says otherwise
        self.position_m = np.array([1.0, 1.0, 1.0])
        self.velocity_m_s = np.zeros(3)
        self.battery_remaining = 0.9
        self.armed = True
        self.on_ground = False
        self.sent = []

    def send_setpoint_blocking(self, p, v, yaw, acceleration=None):
        self.sent.append((np.array(p), np.array(v), yaw))


class FakeClock:
    def __init__(self):
        self.t = 0.0
        self.rate = 1.0
        self.started = True

    def now(self):
        return self.t

    async def sleep(self, seconds):
        self.t += seconds
        await asyncio.sleep(0)


def make_flight(**config):
    link = FakeLink()
    config.setdefault("max_lead_m", 1e9)  # this fake vehicle never moves; most tests are not about that
    config.setdefault("unseen_speed_share", 1.0)  # its map is empty: all unseen; most tests are not about that
    config.setdefault("area_margin_m", 0.0)  # the area is the map these tests lay out (test_bounds tests the margin)
    config.setdefault("goal_side_room_m", 0.0)  # (and the waypoints are where they are laid out; test_bounds tests it)
    f = Flight(link, "tcp:127.0.0.1:1", [9.0, 1.0, 1.0], FlightConfig((0, 0, 0), (10, 5, 3), **config))
    f.clock = FakeClock()
    f._yaw = 0.0
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]]), speed_m_s=1.0)
    f.trajectory_t0 = 0.0
    return f, link


def frames_seen(f, vehicle_time_s, mapped=True):
    """Frames received up to `vehicle_time_s` (and integrated into the map, unless not `mapped`)."""
    f._last_frame_t = vehicle_time_s
    if mapped:
        f._mapped_frame_t = vehicle_time_s


def test_a_lagging_map_holds_the_trajectory_until_it_catches_up():
    f, _ = make_flight()
    frames_seen(f, 0.4)
    f.clock.t = 0.5
    _, v1, _ = f._setpoint()
    assert np.linalg.norm(v1) > 0
    frames_seen(f, 1.9, mapped=False)  # frames arrive; the map is still at 0.4 s
    f.clock.t = 1.95
    p_lag, _, _ = f._setpoint()
    lagging = dict(before=lambda t: frames_seen(f, t - 0.05, mapped=False))  # frames go on arriving, unmapped
    braking = ticks(f, 2.0, 2.8, **lagging)
    p3, v3 = braking[-1][1:]
    assert np.allclose(v3, 0) and np.allclose(ticks(f, 2.85, 3.0, **lagging)[-1][1], p3)  # stopped, and held there
    assert_braked(f, braking, p_lag)
    assert any("map lags" in e for e in f.log.events)
    assert not any("sensor stream lost" in e for e in f.log.failsafes)
    frames_seen(f, 3.0)
    flying = ticks(f, 3.05, 4.0)
    assert np.linalg.norm(flying[-1][1] - p3) > 0.5  # caught up: flying again
    speeds = [np.linalg.norm(v) for _, _, v in flying]
    assert speeds[0] < 0.2 and max(np.diff(speeds)) <= f.config.accel_m_s2 * 0.05 + 1e-6  # picking up speed smoothly


def ticks(f, first_s: float, last_s: float, dt: float = 0.05, before=None):
    """The decision loop's ticks from `first_s` to `last_s`: (t, setpoint, velocity) of each
    (`before(t)` runs ahead of each)."""
    out = []
    for t in np.arange(first_s, last_s + 1e-9, dt):
        f.clock.t = float(t)
        if before is not None:
            before(float(t))
        p, v, _ = f._setpoint()
        out.append((float(t), p.copy(), v.copy()))
    return out


def assert_braked(f, braking, from_m):
    """The setpoint slowed at the configured deceleration along the trajectory and stopped
    within its stopping distance of `from_m` (not at once: PX4 overshoots that)."""
    speeds = np.array([np.linalg.norm(v) for _, _, v in braking])
    a = f.config.accel_m_s2
    v0 = speeds[0] + a * 0.05  # (the first tick is one into the stop)
    assert speeds[0] > 0.2 and speeds[-1] == 0
    # (trajectory time slows at a fixed rate; the trajectory's own speed varies a little)
    assert np.all(np.diff(speeds) <= 1e-9) and np.all(np.diff(speeds) >= -1.1 * a * 0.05)
    braked_m = float(np.linalg.norm(braking[-1][1] - from_m))
    assert 0.5 * v0 ** 2 / (2 * a) < braked_m <= v0 ** 2 / (2 * a) + 0.1


def test_a_late_replan_stops_the_vehicle_where_the_new_plan_starts():
    f, _ = make_flight()
    frames_seen(f, 1e9)
    f.clock.t = 1.0
    f._setpoint()
    f._replan_asked = (1.0, 0.0, flight_module.PLAN_LEAD_S)  # a blockage seen at t = 1.0 s
    ticks(f, 1.05, 1.0 + flight_module.PLAN_LEAD_S - 0.01)
    splice = f.trajectory.sample(1.0 + flight_module.PLAN_LEAD_S - f.trajectory_t0).position_m
    braking = ticks(f, 1.0 + flight_module.PLAN_LEAD_S + 0.01, 3.0)  # the plan is late
    p_late, v_late = braking[-1][1:]
    assert np.allclose(v_late, 0)
    assert_braked(f, braking, splice)  # from the splice point, on along the trajectory
    assert f.log.stalled_s > 1.0


def test_the_trajectory_waits_for_a_vehicle_that_falls_behind():
    f, link = make_flight(max_lead_m=0.3)
    frames_seen(f, 1e9)
    f.clock.t = 0.2
    p1, v1, _ = f._setpoint()
    assert np.linalg.norm(v1) > 0  # 0.2 s in, the setpoint is a few cm ahead: flying
    f.clock.t = 1.5  # the vehicle has not moved (wind, a slow airframe): the setpoint is far ahead
    p2, v2, _ = f._setpoint()
    f.clock.t = 2.5
    p3, v3, _ = f._setpoint()
    assert np.allclose(v3, 0) and np.allclose(p2, p3)  # held, not running away
    assert np.linalg.norm(p3 - link.position_m) < 0.6 and f.log.lead_holds == 1
    link.position_m = p3.copy()  # it catches up
    going = ticks(f, 3.0, 3.4)  # (this fake vehicle stays put: soon it is behind again)
    p4, v4 = going[-1][1:]
    assert np.linalg.norm(v4) > 0 and np.linalg.norm(p4 - p3) > 0.1  # and the trajectory goes on
    speeds = [np.linalg.norm(v) for _, _, v in going]
    # From rest, within the acceleration (plus the trajectory's own: it was still speeding up here).
    assert max(np.diff(speeds)) <= 2 * f.config.accel_m_s2 * 0.05


def test_a_vehicle_that_never_catches_up_is_replanned_from_where_it_is():
    f, link = make_flight(max_lead_m=0.3, behind_replan_s=5.0)
    frames_seen(f, 1e9)
    link.position_m = np.array([2.0, 1.6, 1.0])  # pushed off its path, and it stays there
    for step in range(1, 81):  # 4 s: held, waiting for it
        f.clock.t = 0.05 * step
        frames_seen(f, f.clock.t)
        f._setpoint()
    assert f.trajectory is not None and not f._need_plan.is_set() and f.log.lead_holds == 1
    for step in range(81, 141):  # past 5 s: plan again from where it is, and hold there meanwhile
        f.clock.t = 0.05 * step
        frames_seen(f, f.clock.t)
        p, v, _ = f._setpoint()
    assert f.trajectory is None and f._need_plan.is_set()
    np.testing.assert_allclose(p, link.position_m) and np.testing.assert_allclose(v, 0)
    assert any("not caught up" in e for e in f.log.events)


def test_sensor_stream_lost_holds_then_continues():
    f, _ = make_flight()
    frames_seen(f, 0.0)
    f.clock.t = 0.5
    p1, v1, _ = f._setpoint()
    assert np.linalg.norm(v1) > 0  # flying
    ticks(f, 0.55, 0.95)
    lost_at = ticks(f, 1.0, 1.0)[0][1]  # 1 s without a depth frame: lost
    braking = ticks(f, 1.05, 2.0)
    assert_braked(f, braking, lost_at)
    p2, v2 = braking[-1][1:]
    f.clock.t = 3.0
    p3, v3, _ = f._setpoint()
    assert np.allclose(v2, 0) and np.allclose(v3, 0) and np.allclose(p2, p3)  # holding
    assert any("sensor stream lost" in text for text in f.log.failsafes)
    frames_seen(f, 3.1)  # frames are back
    f.clock.t = 3.2
    p4, v4, _ = f._setpoint()
    p5 = ticks(f, 3.25, 4.2, before=lambda t: frames_seen(f, t - 0.05))[-1][1]
    assert np.linalg.norm(p5 - p4) > 0.1  # moving on from where it held
    assert any("sensor stream back" in text for text in f.log.events)


def test_planner_failure_falls_back(monkeypatch):
    f, _ = make_flight(planner="astar", fallback_planner="rrtconnect")
    calls = []

    class Failing:
        def plan(self, problem):
            raise PlanningError(PlanStatus.TIMEOUT, "astar: too slow")

    def fake_create(name, **kw):
        calls.append(name)
        return Failing() if name == "astar" else create(name, **kw)

    monkeypatch.setattr(flight_module, "create", fake_create)
    path = f._plan_sync(np.array([1.0, 1.0, 1.0]), "astar").path
    assert calls == ["astar", "rrtconnect"]
    np.testing.assert_allclose(path[-1], [9.0, 1.0, 1.0])
    assert any("tried rrtconnect" in text for text in f.log.failsafes)


def test_a_planner_that_is_its_own_fallback_falls_back_on_astar(monkeypatch):
    f, _ = make_flight(planner="rrtconnect", fallback_planner="rrtconnect")
    calls = []

    class Failing:
        def plan(self, problem):
            raise PlanningError(PlanStatus.TIMEOUT, "rrtconnect: no path within 2 s")

    def fake_create(name, **kw):
        calls.append(name)
        return Failing() if name == "rrtconnect" else create(name, **kw)

    monkeypatch.setattr(flight_module, "create", fake_create)
    path = f._plan_sync(np.array([1.0, 1.0, 1.0]), "rrtconnect").path
    assert calls == ["rrtconnect", "astar"] and np.allclose(path[-1], [9.0, 1.0, 1.0])


def test_both_planners_failing_raises(monkeypatch):
    f, _ = make_flight()

    class Failing:
        def plan(self, problem):
            raise PlanningError(PlanStatus.NO_PATH, "nothing")

    monkeypatch.setattr(flight_module, "create", lambda name, **kw: Failing())
    with pytest.raises(PlanningError):
        f._plan_sync(np.array([1.0, 1.0, 1.0]), "astar")


def test_low_battery_ends_the_mission():
    f, link = make_flight()
    frames_seen(f, 1e9)  # frames keep coming
    link.battery_remaining = 0.15

    async def run():
        await asyncio.wait_for(f._decision_job(), 5)

    asyncio.run(run())
    assert f._done.is_set()
    assert any("battery 15%" in text for text in f.log.failsafes)
    assert link.sent  # it kept streaming until then


def test_autopilot_link_lost_stops_streaming_and_does_not_resume():
    import time

    f, link = make_flight()
    frames_seen(f, 1e9)
    link.last_telemetry_wall = time.monotonic() - 5.0  # nothing heard for 5 s

    async def run():
        await asyncio.wait_for(f._decision_job(), 5)

    asyncio.run(run())
    assert f._done.is_set() and f.link_lost
    assert any("link lost" in text for text in f.log.failsafes)
    sent = len(link.sent)
    link.last_telemetry_wall = time.monotonic() + 1e6  # it comes back
    assert len(link.sent) == sent  # but nothing more is streamed: the job has ended


def test_a_start_cell_blocked_by_inflation_steps_to_the_nearest_free_cell():
    f, _ = make_flight()
    start = np.array([1.0, 1.0, 1.0])
    wall = f.map.origin_m + np.array([1.25, 1.05, 1.05])  # a voxel 0.25 m beside the vehicle
    idx = np.ravel_multi_index(tuple(((wall - f.map.origin_m) / f.map.resolution_m).astype(int)), f.map.shape)
    f.map._logodds[idx] = 1.0
    f.map._stamp[idx] = 1
    path = f._plan_sync(start, "astar").path
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_allclose(path[-1], [9.0, 1.0, 1.0])
    assert np.linalg.norm(path[1] - start) <= 1.0  # first a short step away


def test_a_step_back_out_of_the_inflation_from_rest_is_flown_in_seconds():
    """The vehicle at rest 8 cm inside the inflation of a voxel on its way: the path steps
    back to the nearest free cell, then turns round it. Start and turn are both stops
    less than a densified step apart; that segment once took 1.6e8 s, and the vehicle
    hovered at the start until the mission timed out (the silent hovers of the benchmarks).
    (Its one voxel has no seen space round it: no unseen shadows, or they would be the hook.)"""
    f, _ = make_flight(unseen_shadow_m=0.0)
    start = np.array([1.03, 1.05, 1.05])
    wall = start + np.array([0.5, 0.0, 0.0])  # its box is 0.47 m ahead: the start is blocked
    idx = np.ravel_multi_index(tuple(((wall - f.map.origin_m) / f.map.resolution_m).astype(int)), f.map.shape)
    f.map._logodds[idx] = 1.0
    f.map._stamp[idx] = 1
    path = f._plan_sync(start, "astar").path
    step_back, onwards = path[1] - path[0], path[2] - path[1]
    assert np.linalg.norm(step_back) < 0.1 and step_back @ onwards < 0  # the hook this is about
    c = f.config
    traj = time_parametrise(path, speed_m_s=c.speed_m_s, accel_m_s2=c.accel_m_s2,
                            lateral_accel_m_s2=c.lateral_accel_m_s2, start_speed_m_s=0.0)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert traj.duration_s < 1.5 * length / c.speed_m_s + 2.0


def _wall_in_the_goal(f, half_m: float = 0.8):
    """Mapped walls all round the goal (9, 1, 1) (and the floor and ceiling close it)."""
    g = f.goal
    axes = [np.arange(g[i] - half_m, g[i] + half_m + 1e-9, 0.05) for i in range(3)]
    points = []
    for i in range(3):
        for side in (-half_m, half_m):
            grids = np.meshgrid(*[axes[j] if j != i else np.array([g[i] + side]) for j in range(3)], indexing="ij")
            points.append(np.column_stack([a.ravel() for a in grids]))
    f.map.add_prior(np.vstack(points))


@pytest.mark.parametrize("action", ["land", "return"])
def test_a_sealed_goal_is_given_up_at_once_with_the_reason_and_acts_as_configured(monkeypatch, action):
    f, link = make_flight(max_plan_failures=3, unreachable_action=action)
    f.goal = np.array([8.0, 2.5, 1.5])
    _wall_in_the_goal(f)
    f.trajectory = None  # hovering, about to plan

    async def run():
        f._need_plan.set()
        await asyncio.wait_for(f._planning_job(), 5)

    asyncio.run(run())
    assert f._done.is_set() and f.log.unreachable and f.end == action and f.log.unreachable_reason == "sealed"
    assert f.trajectory is None and f.hold_point is not None  # it held meanwhile
    assert any("sealed off" in text and text.endswith(action) for text in f.log.failsafes), f.log.failsafes
    assert f.log.plan_failures == 1  # the real planners failed once; the known map then showed why


def test_failing_plans_are_no_reason_to_give_up_while_the_known_map_shows_a_route(monkeypatch):
    f, link = make_flight(max_plan_failures=3)
    f.trajectory = None

    class Failing:
        def plan(self, problem):
            raise PlanningError(PlanStatus.TIMEOUT, "out of time")

    monkeypatch.setattr(flight_module, "create", lambda name, **kw: Failing())

    async def run():
        f._need_plan.set()
        task = asyncio.ensure_future(f._planning_job())
        while f.log.plan_failures < 7:
            await asyncio.sleep(0)
        f._done.set()
        f._need_plan.set()
        await asyncio.wait_for(task, 5)

    asyncio.run(run())
    assert not f.log.unreachable and f.log.unreachable_reason is None
    assert any("shows a route: planning on" in e for e in f.log.events) and f._prefer_known


def test_the_mission_time_limit_is_the_other_reason_to_give_up():
    f, link = make_flight(mission_timeout_s=30.0)
    f.log.takeoff_time_s = 0.0
    f._watch_time_limit(29.0)
    assert not f._done.is_set()
    f._watch_time_limit(31.0)
    assert f._done.is_set() and f.log.unreachable and f.log.unreachable_reason == "time_limit"
    assert any("time limit (30 s) ran out" in text for text in f.log.failsafes)


def test_mission_on_unreachable_reaches_the_flight_config():
    from companion.mission import MissionError, parse_mission

    mission = parse_mission({"format": "trilha-mission/1", "waypoints": [[1, 1, 1]], "on_unreachable": "return"},
                            "m.json")
    assert FlightConfig.for_mission(mission, (0, 0, 0), (10, 10, 3)).unreachable_action == "return"
    with pytest.raises(MissionError, match="on_unreachable"):
        parse_mission({"format": "trilha-mission/1", "waypoints": [[1, 1, 1]], "on_unreachable": "panic"}, "m.json")


def test_replan_latency_ends_at_the_first_setpoint_even_when_the_new_trajectory_starts_held():
    f, _ = make_flight()
    frames_seen(f, 1e9)
    f._trajectory_answers_wall = 100.0  # the frame the current trajectory answers arrived then
    f.paused = True  # held (an operator's hold, a wait for a moving obstacle...)
    reference = f._reference()
    assert reference.frozen_at_s is not None
    f._on_sent(100.08, f.clock.now(), reference)
    f._on_sent(100.13, f.clock.now(), f._reference())  # the same trajectory: counted once
    assert f.log.replan_latencies_s == [pytest.approx(0.08)]


def _watch(f, link, from_s, to_s):
    t = from_s
    while t < to_s - 1e-9:
        t += 0.05
        f.clock.t = t
        f._watch_progress(t, link.position_m)


def test_a_vehicle_that_makes_no_progress_is_replanned_with_an_event_that_says_why():
    """A trajectory that ends short of the goal left the vehicle hovering, silently, until
    the mission timed out; now it is replanned from where it is after `stuck_replan_s`."""
    f, link = make_flight()
    f.log.cruise_start_s = 0.0
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [3.0, 1.0, 1.0]]), speed_m_s=1.0)  # goal: x = 9
    link.position_m = np.array([3.0, 1.0, 1.0])
    _watch(f, link, 0.0, 9.5)
    assert f.trajectory is not None and not f._need_plan.is_set()
    _watch(f, link, 9.5, 10.2)
    assert f.trajectory is None and f._need_plan.is_set()
    np.testing.assert_allclose(f.hold_point, [3.0, 1.0, 1.0])
    event = next(e for e in f.log.events if "no progress" in e)
    assert "ending at [3.0, 1.0, 1.0]" in event and "replanning from where it is" in event
    assert not f._done.is_set()


def test_holds_on_purpose_are_not_taken_for_being_stuck_and_progress_resets_the_count():
    f, link = make_flight()
    f.log.cruise_start_s = 0.0
    f.paused = True  # an operator's hold
    _watch(f, link, 0.0, 30.0)
    f.paused, f._waiting_since = False, 30.0  # giving way to a moving obstacle
    _watch(f, link, 30.0, 60.0)
    assert not any("no progress" in e for e in f.log.events) and f.trajectory is not None
    f._waiting_since = None
    _watch(f, link, 60.0, 71.0)
    assert f._stuck_replans == 1
    link.position_m = link.position_m + [0.5, 0.0, 0.0]  # it moved
    _watch(f, link, 71.0, 71.1)
    assert f._stuck_replans == 0


def test_a_vehicle_that_stays_stuck_gives_up_only_when_the_known_map_shows_no_route():
    f, link = make_flight(max_stuck_replans=2, unreachable_action="return")
    f.log.cruise_start_s = 0.0
    _watch(f, link, 0.0, 10.0 * 3 + 1.0)
    assert sum("no progress for" in e for e in f.log.events) == 3
    assert not f._done.is_set() and not f.log.unreachable and f._prefer_known  # a route exists: on it goes
    assert any("shows a route: planning on, preferring known-free space" in e for e in f.log.events)

    f, link = make_flight(max_stuck_replans=2, unreachable_action="return")
    f.goal = np.array([8.0, 2.5, 1.5])
    _wall_in_the_goal(f)
    f.log.cruise_start_s = 0.0
    _watch(f, link, 0.0, 10.0 * 3 + 1.0)
    assert f._done.is_set() and f.end == "return" and f.log.unreachable and f.log.unreachable_reason == "sealed"
    assert any("unreachable: no progress" in e and "sealed off" in e for e in f.log.failsafes)


def test_a_vehicle_disarmed_mid_mission_ends_it_without_more_commands():
    f, link = make_flight()
    frames_seen(f, 1e9)
    f.log.takeoff_time_s = 0.0
    link.armed = False  # crashed: the autopilot disarmed

    async def run():
        await asyncio.wait_for(f._decision_job(), 5)

    asyncio.run(run())
    assert f._done.is_set() and f.disarmed_in_flight
    assert any("disarmed during the mission" in text for text in f.log.failsafes)
    assert f.clock.t >= 1.0  # not on one stale message: it waited a second


def test_the_replan_rate_bound_holds_the_vehicle_until_the_minute_has_passed():
    f, link = make_flight(max_replans_per_minute=4)
    f.clock.t = 100.0
    f.log.replan_times_s = [30.0, 70.0, 80.0]
    asyncio.run(f._bound_replan_rate())  # 2 in the last minute: on it goes, preferring known-free space
    assert f.clock.t == 100.0 and f._prefer_known and f.log.rate_bound_holds == 0
    f.log.replan_times_s += [90.0, 95.0]  # 4 in the last minute: the bound bites
    asyncio.run(f._bound_replan_rate())
    assert f.log.rate_bound_holds == 1 and f.trajectory is None and f.hold_point is not None
    assert f.clock.t == pytest.approx(130.0, abs=0.11)  # until the oldest of the four (70 s) is a minute old
    assert any("replan rate bound: 4 replans in the last minute; holding 30.0 s" in e for e in f.log.events)
    assert f._rate_bound_until is None


def _wall_with_a_hole(f, x_m: float, hole_half_m: float):
    """A mapped wall across the whole area at `x_m`, with a square hole round (x, 2.5, 1.5)."""
    ys, zs = np.meshgrid(np.arange(0.0, 5.0, 0.05), np.arange(0.0, 3.0, 0.05), indexing="ij")
    keep = (np.abs(ys - 2.5) > hole_half_m) | (np.abs(zs - 1.5) > hole_half_m)
    f.map.add_prior(np.column_stack([np.full(keep.sum(), x_m), ys[keep], zs[keep]]))


def test_margins_that_close_the_way_are_skipped_before_any_planner_runs():
    f, _ = make_flight()
    radius = f.config.robot_radius_m
    _wall_with_a_hole(f, 5.0, hole_half_m=radius + 0.4)  # open at 0.1 and 0.25 m, shut at 0.5 m (voxels cost ~0.15 m)
    start = np.array([1.0, 2.5, 1.5])
    f.goal = np.array([9.0, 2.5, 1.5])
    tries = [(0.5, False, False), (0.25, False, False), (0.1, False, False)]
    assert f._margins_with_a_route(start, tries) == tries[1:]
    f2, _ = make_flight()
    f2.goal = f.goal
    _wall_with_a_hole(f2, 5.0, hole_half_m=0.0)
    assert f2._margins_with_a_route(start, tries) == tries[-1:]  # none: the last, to fail on


def test_a_plan_is_asked_only_at_margins_the_map_leaves_a_route_for(monkeypatch):
    f, _ = make_flight()
    radius = f.config.robot_radius_m
    _wall_with_a_hole(f, 5.0, hole_half_m=radius + 0.5)  # open at 0.3 m, shut at 0.5 m
    f.goal = np.array([9.0, 2.5, 1.5])
    f.link.position_m = np.array([1.0, 2.5, 1.5])
    f.trajectory = None
    monkeypatch.setattr(f, "_measured_margin_m", lambda now: 0.5)
    monkeypatch.setattr(f, "_least_margin_m", lambda now: 0.1)
    asked = []
    real_create = flight_module.create

    class Recording:
        def __init__(self, name):
            self.planner = real_create(name)

        def plan(self, problem):
            asked.append(round(problem.robot_radius_m - radius, 3))
            return self.planner.plan(problem)

    monkeypatch.setattr(flight_module, "create", lambda name, **kw: Recording(name))

    async def run():
        f._need_plan.set()
        task = asyncio.ensure_future(f._planning_job())
        while f.trajectory is None and f.log.plan_failures == 0:
            await asyncio.sleep(0.01)
        f._done.set()
        f._need_plan.set()
        await asyncio.wait_for(task, 10)

    asyncio.run(run())
    assert f.trajectory is not None and asked == [0.3], asked  # (0.5 + 0.1) / 2: 0.5 shuts the hole
    assert any("no route with a 0.50 m tracking margin: planning with a 0.30 m" in e for e in f.log.events), f.log.events


def test_a_replan_may_take_as_long_as_plans_do_but_leaves_room_to_stop_short_of_the_blockage():
    f, _ = make_flight()
    f.trajectory = time_parametrise(np.array([[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]]), speed_m_s=1.0, accel_m_s2=1.0)
    f.trajectory_t0 = -5.0  # cruising at 1 m/s
    assert f._plan_lead_s(0.0) == flight_module.PLAN_LEAD_S  # no plans timed yet
    f.log.plan_times_s = [0.8, 0.9, 1.0, 0.9, 0.8]
    assert abs(f._plan_lead_s(0.0) - 1.25 * np.percentile(f.log.plan_times_s, 80)) < 1e-9
    f.log.plan_times_s = [3.0] * 5
    assert f._plan_lead_s(0.0) == flight_module.MAX_PLAN_LEAD_S
    # Blocked 1.6 m ahead: flying on for the lead at 1 m/s, then stopping, must end 0.3 m short of it.
    lead = f._plan_lead_s(0.0, blocked_m=1.6)
    stop_m = 1.0 / (2 * f.config.accel_m_s2)
    assert flight_module.PLAN_LEAD_S < lead <= 1.6 - 0.3 - stop_m + 1e-9 and lead > 1.6 - 0.3 - stop_m - 0.06, lead
    assert f._plan_lead_s(0.0, blocked_m=0.5) == flight_module.PLAN_LEAD_S  # no room: as before


def test_a_held_trajectory_goes_on_once_the_vehicle_is_as_close_as_it_ever_holds():
    from companion.tracking_error import TrackingMonitor

    f, link = make_flight(max_lead_m=0.75)
    frames_seen(f, 1e9)
    f.clock.t = 2.0  # the setpoint is well ahead of a vehicle that has not moved: held
    f._setpoint()
    assert f._vehicle_behind
    held_at = f.trajectory.sample(f.clock.t - f.trajectory_t0).position_m
    link.position_m = held_at + np.array([0.0, 0.45, 0.0])  # back, but 0.45 m off (PX4's wander)
    f.clock.t = 2.1
    f._setpoint()
    assert f._vehicle_behind  # not within half the limit, and nothing says it holds closer
    f.tracking = TrackingMonitor()
    for i in range(100):
        f.tracking.add(f.clock.t - 5 + i * 0.05, [0, 0, 0], [0.5, 0, 0])  # its p95: 0.5 m
    f.clock.t = 2.2
    f._setpoint()
    assert not f._vehicle_behind  # as close as this vehicle holds anything: go on


def test_plans_keep_clear_of_what_may_lie_behind_an_obstacle_seen_in_part():
    """The camera saw a box's near face only; the shortest way round it cuts across its
    unseen depth. With unseen shadows the plan keeps the robot clear of the real box."""
    K = Intrinsics.from_fov(160, 120, 90.0)
    hidden = parse_world({"format": "trilha-world/1", "name": "hidden-box", "dims": 3,
                          "bounds": {"min": [0, 0, 0], "max": [10, 5, 3]}, "resolution": 0.1, "robot_radius": 0.3,
                          "start": [1, 2.5, 1.2], "goal": [9, 2.5, 1.2],
                          "obstacles": [{"type": "box", "min": [4.5, 2.1, 0.0], "max": [5.3, 2.9, 3.0]}]}, "hidden")
    camera = look_at([1.0, 2.5, 1.2], [8.0, 2.5, 1.2])
    clearance = {}
    for shadow_m in (0.0, 0.3):
        f, _ = make_flight(unseen_shadow_m=shadow_m)
        f.map.insert_depth(render_depth(hidden, K, camera, 160, 120, 10.0), K, camera, 10.0)
        f.goal = np.array([6.5, 2.6, 1.2])
        path = f._plan_sync(np.array([3.5, 1.3, 1.2]), "astar", margin_m=0.1).path
        dense = np.vstack([a + np.linspace(0, 1, 20)[:, None] * (b - a) for a, b in zip(path[:-1], path[1:])])
        clearance[shadow_m] = float(hidden.clearance(dense).min())
    assert clearance[0.0] < f.config.robot_radius_m  # without: through the box's unseen far corner
    assert clearance[0.3] > f.config.robot_radius_m + 0.1


def test_a_goal_reachable_only_through_unseen_shadows_is_still_planned_for():
    """A gap between two obstacles seen only in part, no wider than their shadows leave
    open: the last rung of the margin ladder plans without them rather than fail."""
    f, _ = make_flight()
    radius = f.config.robot_radius_m
    occupied = f.map.occupied_grid().occupied
    assert not occupied.any()
    start = np.array([1.0, 2.5, 1.5])
    f.goal = np.array([9.0, 2.5, 1.5])
    tries = [(0.1, True, True), (0.1, False, False)]
    _wall_with_a_hole(f, 5.0, hole_half_m=radius + 0.25)
    f.map.has_prior = False  # as if the camera had seen the wall (its hole unobserved): shadows count
    assert f._margins_with_a_route(start, tries) == [(0.1, False, False)]
    f.goal = np.array([1.0, 4.0, 1.5])  # on this side: the shadows leave a route
    assert f._margins_with_a_route(start, tries) == [(0.1, True, True)]  # (and no grid without them is needed)


def test_a_mover_passing_the_trajectory_within_the_vehicles_tracking_error_is_waited_for():
    """The give-way check runs against the timed trajectory; a vehicle that strays 0.4 m
    from its setpoints (PX4) needs that much more room from a mover's prediction."""
    from mapping.sensor_wire import Detection

    def waits(strays_m):
        f, _ = make_flight()
        for i in range(200):
            f.tracking.add(i * 0.05, [0.0, 0.0, 0.0], [strays_m, 0.0, 0.0], speed_m_s=1.0)
        now = 10.0
        f.trajectory_t0 = now  # the trajectory (east along y = 1 at 1 m/s) starts now at x = 1
        # A sphere (r 0.4) crossing x = 3.5 northward as the vehicle gets there (3.5 s, from rest),
        # 0.55 m above the path beyond both radii.
        centre_z = 1.0 + 0.3 + 0.4 + 0.55
        for k in range(5):
            t = now - 0.4 + 0.1 * k
            f.tracker.update(t, [Detection(1, np.array([3.5, 1.0 - 0.8 * (now + 3.5 - t), centre_z]), 0.4)])
        return f._give_way(now)

    assert not waits(0.0)  # 0.55 m clear, beyond the 0.3 m margin: fly on
    assert waits(0.4)  # but not beyond 0.3 + 0.4 m for a vehicle that strays 0.4 m


def test_a_wait_that_ends_says_where_the_mover_was_and_how_it_moved():
    """"passed: continuing" names the track's last sighting and velocity, so that a give-way
    decision can be judged afterwards from the report."""
    from mapping.sensor_wire import Detection

    f, _ = make_flight()
    now = 10.0
    f.trajectory_t0 = now
    for k in range(5):  # a sphere well north of the path, going on north
        t = now - 0.4 + 0.1 * k
        f.tracker.update(t, [Detection(1, np.array([3.5, 4.0 + 0.8 * (t - now), 1.0]), 0.4)])
    f._waiting_since, f._waiting_for = now - 2.0, 1
    assert not f._give_way(now)
    passed = [e for e in f.log.events if "passed: continuing" in e]
    assert len(passed) == 1 and "last seen 0.0 s ago at [3.5, 4.0, 1.0]" in passed[0], passed
    assert "moving [0.0, 0.8, 0.0] m/s over 5 sightings" in passed[0], passed


def test_a_vehicle_that_would_stop_in_a_movers_way_side_steps_rather_than_waits():
    """Waiting brakes the vehicle along its path: if where it stops is in the mover's way, it
    side-steps, though where it is now stays clear."""
    from mapping.sensor_wire import Detection

    def decision(speed_m_s):
        f, link = make_flight()
        now = 10.0
        link.position_m = np.array([3.0, 1.0, 1.0])
        link.velocity_m_s = np.array([speed_m_s, 0.0, 0.0])
        f.trajectory = time_parametrise(np.array([[3.0, 1.0, 1.0], [9.0, 1.0, 1.0]]), speed_m_s=1.0,
                                        start_speed_m_s=speed_m_s)
        f.trajectory_t0 = now
        reach = f.config.robot_radius_m + 0.4 + f._moving_margin(now)
        lane_x = 3.0 + reach + 0.15  # clear of where the vehicle is by 0.15 m, not of where it stops
        arrives_s = 1.5
        for k in range(5):
            t = now - 0.4 + 0.1 * k
            f.tracker.update(t, [Detection(1, np.array([lane_x, 1.0 - 0.8 * (now + arrives_s - t), 1.0]), 0.4)])
        assert f._give_way(now)
        return f.log.events[-1]

    assert "side-stepping" in decision(0.9), "at 0.9 m/s it stops 0.55 m on, in the lane"
    assert "waiting" in decision(0.0), "at rest where it is stays clear: it waits"


def test_a_wait_whose_mover_is_no_longer_tracked_ends_with_an_event_not_an_error():
    """The track waited for may be dropped (not seen where the camera would have seen it):
    the wait ends with an event that says so, not with a lookup of the missing track."""
    from mapping.sensor_wire import Detection

    f, _ = make_flight()
    now = 10.0
    f.trajectory_t0 = now
    for k in range(5):
        t = now - 0.4 + 0.1 * k
        f.tracker.update(t, [Detection(1, np.array([3.5, 4.0 + 0.8 * (t - now), 1.0]), 0.4)])
    f._waiting_since, f._waiting_for = now - 2.0, 1
    f.tracker.update(now + 3.0, [])  # not seen for 3 s, with no camera model: dropped
    assert 1 not in f.tracker.tracks
    assert not f._give_way(now + 3.0)
    assert any("moving obstacle 1 is no longer tracked: continuing" in e for e in f.log.events), f.log.events


def test_a_vehicle_taken_out_of_offboard_ends_the_mission_without_more_commands():
    """Its own failsafe or an operator switched the autopilot out of the OFFBOARD that the
    companion held: the companion does not take it back; it ends the mission."""
    import time

    from mavsdk.asyncio.plugins.telemetry import FlightMode

    f, link = make_flight()
    frames_seen(f, 1e9)
    f.log.takeoff_time_s = 0.0
    link.offboard_held, link.flight_mode, link.flight_mode_since_wall = True, FlightMode.OFFBOARD, time.monotonic()
    asyncio.run(_decision_for(f, 0.3))
    assert not f._done.is_set() and not f.offboard_left  # in OFFBOARD: flying on
    link.flight_mode, link.flight_mode_since_wall = FlightMode.HOLD, time.monotonic() - 2.0
    asyncio.run(_decision_for(f, 5))
    assert f._done.is_set() and f.offboard_left
    assert any("left OFFBOARD (now HOLD)" in text for text in f.log.failsafes)
    # ... and the companion's own leaving (a landing, a hold it asked for) is not that.
    g, glink = make_flight()
    frames_seen(g, 1e9)
    glink.offboard_held, glink.flight_mode, glink.flight_mode_since_wall = False, FlightMode.LAND, 0.0
    asyncio.run(_decision_for(g, 0.3))
    assert not g.offboard_left


async def _decision_for(f, seconds):
    try:
        await asyncio.wait_for(f._decision_job(), seconds)
    except asyncio.TimeoutError:
        pass


def test_an_acknowledged_offboard_that_the_mode_never_shows_is_asked_again_then_refused(monkeypatch):
    import companion.vehicle_link as vl
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    monkeypatch.setattr(vl, "OFFBOARD_SHOWN_WITHIN_S", 0.1)
    link = vl.VehicleLink()
    asked = []

    class Offboard:
        async def start(self):
            asked.append(link.flight_mode)
            if len(asked) == 2 and shows:
                link.flight_mode = FlightMode.OFFBOARD  # the second switch takes

    link.offboard = Offboard()
    shows = True
    asyncio.run(link.start_offboard())
    assert len(asked) == 2 and link.offboard_held
    link.flight_mode, link.offboard_held, asked[:], shows = FlightMode.HOLD, False, [], False
    import time

    link.status_texts.append((time.monotonic(), "Switching to Offboard is currently not available"))
    with pytest.raises(vl.VehicleRefused, match="acknowledged OFFBOARD 3 times, but its mode stayed HOLD; the "
                                                "autopilot says: Switching to Offboard is currently not available"):
        asyncio.run(link.start_offboard())
    assert len(asked) == vl.OFFBOARD_TRIES and not link.offboard_held


def test_a_vehicle_held_within_the_goal_tolerance_has_reached_the_waypoint():
    """Near the goal a plan may fail at every margin (an obstacle close to the waypoint): the
    vehicle holding there, within the tolerance, has arrived; one flying, paused by the
    operator or held further off has not."""
    f, link = make_flight()
    near = f.goal + np.array([0.15, 0.1, 0.05])  # 0.19 m off, within the 0.3 m tolerance
    link.position_m = near.copy()
    f.trajectory, f.hold_point = None, near.copy()
    assert f._held_at_goal(link.position_m)
    f.paused = True
    assert not f._held_at_goal(link.position_m)
    f.paused = False
    f.hold_point = f.goal + np.array([0.5, 0.0, 0.0])
    assert not f._held_at_goal(link.position_m)  # held further off (it is on its way there)
    f.hold_point = near.copy()
    link.position_m = f.goal + np.array([0.0, 0.6, 0.0])
    assert not f._held_at_goal(link.position_m)  # not there yet
    f.trajectory = time_parametrise(np.array([near, f.goal]), speed_m_s=1.0)
    link.position_m = near.copy()
    assert not f._held_at_goal(link.position_m)  # flying a trajectory: its end decides
