"""The landing spot: a column clear down to the ground, near where the vehicle is."""

from __future__ import annotations

import numpy as np
import pytest

from companion.landing import choose_spot

RES = 0.1


def _block(lo, hi):
    """Voxel centres filling the box lo..hi."""
    axes = [np.arange(a + RES / 2, b, RES) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def test_open_ground_lands_where_it_is():
    spot = choose_spot([5.0, 5.0, 2.0], np.zeros((0, 3)), RES, 0.3, 0.5, [0, 0, 0], [10, 10, 4], handover_m=0.8)
    assert np.allclose(spot.point_m, [5.0, 5.0, 0.8]) and spot.moved_m == 0.0


def test_a_block_beside_the_goal_moves_the_spot_away_from_it():
    """The goal hovers 0.9 m beside a 2.2 m block: landing there would keep only 0.6 m of
    room from the block's face; the spot moves across until the column clears 0.3 + 0.8."""
    block = _block([6.0, 3.0, 0.0], [7.0, 7.0, 2.2])
    spot = choose_spot([7.9, 5.0, 3.0], block, RES, 0.3, 0.8, [0, 0, 0], [20, 10, 4], handover_m=0.8)
    assert spot.clearance_m >= 0.3 + 0.8 - 1e-9
    assert spot.point_m[0] >= 7.0 + 1.1 - 1e-9 and spot.moved_m <= 1.0
    assert spot.point_m[2] == 0.8


def test_the_floor_seen_by_the_camera_is_not_an_obstacle_but_a_side_of_the_area_is():
    floor_returns = _block([0.0, 0.0, 0.0], [10.0, 10.0, 0.1])
    spot = choose_spot([9.6, 5.0, 2.0], floor_returns, RES, 0.3, 0.5, [0, 0, 0], [10, 10, 4], handover_m=0.8)
    assert spot.point_m[0] <= 10.0 - 0.8 + 1e-9  # the east side pushes it in
    assert spot.clearance_m >= 0.8 - 1e-9


def test_a_spot_behind_a_wall_is_not_chosen_and_none_clear_gives_the_roomiest():
    """A narrow slot: a wall 0.5 m to the west, another 0.6 m to the east, floor to ceiling:
    no spot keeps 1.0 m, so the roomiest reachable one, between the walls, is taken."""
    walls = np.vstack([_block([4.0, 0.0, 0.0], [4.5, 10.0, 4.0]), _block([5.6, 0.0, 0.0], [6.1, 10.0, 4.0])])
    spot = choose_spot([5.0, 5.0, 2.0], walls, RES, 0.3, 1.0, [0, 0, 0], [10, 10, 4], handover_m=0.8)
    assert 4.5 < spot.point_m[0] < 5.6  # not on the far side of a wall
    assert abs(spot.point_m[0] - 5.05) <= 0.15 and spot.clearance_m < 1.3


def test_no_long_way_across_for_a_little_more_room():
    """Between two long walls 1.3 m apart (0.35 m of room each side beyond the robot), no
    spot keeps the wanted 0.6 m: it lands where it is, not metres along for the same room;
    nor 2 m along a corridor for 0.1 m more."""
    walls = np.vstack([_block([4.0, 0.0, 0.0], [4.5, 10.0, 4.0]), _block([5.8, 0.0, 0.0], [6.3, 10.0, 4.0])])
    spot = choose_spot([5.15, 5.0, 2.0], walls, RES, 0.3, 0.6, [0, 0, 0], [10, 10, 4], handover_m=0.8)
    assert spot.moved_m <= 0.25 + 1e-9
    # a corridor that widens 2 m on (0.6 m of room here, 0.7 m there): not worth the way
    corridor = np.vstack([_block([4.0, 0.0, 0.0], [4.5, 10.0, 4.0]), _block([5.7, 3.5, 0.0], [6.2, 6.5, 4.0]),
                          _block([5.9, 6.5, 0.0], [6.4, 10.0, 4.0])])
    spot = choose_spot([5.1, 5.0, 2.0], corridor, RES, 0.3, 0.6, [0, 0, 0], [10, 10, 4], handover_m=0.8)
    assert spot.moved_m < 1.0


def test_the_way_across_keeps_a_margin_beyond_the_robot():
    """In a corridor, over a low block: the nearest clear column (east) is reached only
    through a 0.8 m gap between two pillars, about 0.1 m beyond the robot radius, not the 0.2 m
    the way across keeps; the one further west, over the block, is taken instead."""
    scene = np.vstack([
        _block([0.0, 3.0, 0.0], [10.0, 3.5, 4.0]), _block([0.0, 6.5, 0.0], [10.0, 7.0, 4.0]),  # the corridor
        _block([4.0, 4.2, 0.0], [5.4, 5.8, 1.0]),  # a low block under the vehicle
        _block([5.6, 3.5, 0.0], [5.8, 4.55, 4.0]), _block([5.6, 5.45, 0.0], [5.8, 6.5, 4.0]),  # the pillars
    ])
    spot = choose_spot([5.0, 5.0, 2.0], scene, RES, 0.3, 0.4, [0, 0, 0], [10, 10, 4], handover_m=0.8)
    assert spot.point_m[0] < 4.0 and spot.clearance_m >= 0.7 - 1e-9


def test_a_spot_that_only_just_has_the_room_wanted_gives_way_to_a_roomier_one_a_step_away():
    """The vehicle hovers exactly the wanted 0.3 + 0.5 m from a tall block's face: a step
    further out has 0.25 m more, and the want is only a guess at how far a landing drifts."""
    block = _block([4.0, 3.0, 0.0], [6.0, 7.0, 3.0])
    spot = choose_spot([6.8, 5.0, 2.0], block, RES, 0.3, 0.5, [0, 0, 0], [20, 10, 4], handover_m=0.8)
    assert spot.point_m[0] > 6.9 and spot.moved_m <= 0.25 + 1e-9
    assert spot.clearance_m >= 0.3 + 0.5 + 0.1 - 1e-9


class _Stream:
    """The setpoint stream as the touchdown uses it: what was published, at the vehicle time."""

    period_s = 0.05

    def __init__(self, clock):
        self.clock, self.published = clock, []

    def publish(self, reference):
        self.published.append((self.clock.now(), reference))


def _touch_down(on_ground_after_s: float | None, height_m=lambda t: max(0.45 - 0.3 * t, 0.0)):
    """A touchdown from 0.45 m over the floor; the vehicle's height follows `height_m(t)` and
    the land detector says "on the ground" after `on_ground_after_s` (never: None)."""
    import asyncio

    from tests.companion.test_failsafes import make_flight

    f, link = make_flight()
    f._stream = _Stream(f.clock)
    spot = np.array([4.0, 2.0, 0.45])
    start = f.clock.now()

    async def run():
        async def vehicle():
            while True:
                t = f.clock.now() - start
                link.position_m = np.array([4.0, 2.0, height_m(t)])
                link.on_ground = on_ground_after_s is not None and t >= on_ground_after_s
                await asyncio.sleep(0)

        watcher = asyncio.create_task(vehicle())
        await f._touch_down(spot, 0.0)
        watcher.cancel()

    asyncio.run(run())
    return f


def test_the_touchdown_goes_on_down_past_the_floor_until_the_autopilot_says_it_is_on_the_ground():
    """The last of the landing stays under the companion's setpoints (PX4's own landing holds
    its point through a biased velocity estimate and settles 0.4 m off it): straight down
    from the spot at the last speed, past the floor (which is only where the estimate says),
    until the land detector says it is down, or the vehicle comes no lower while asked."""
    from companion.flight import LANDING_LAST_SPEED_M_S, TOUCHDOWN_BELOW_M, TOUCHDOWN_STILL_S

    f = _touch_down(on_ground_after_s=1.8, height_m=lambda t: 0.45 - 0.3 * t)  # (the estimate reads on down)
    assert any("on the ground under the companion's setpoints after 1.8 s" in e for e in f.log.events), f.log.events
    t_last, reference = f._stream.published[-1]
    assert 1.7 <= t_last <= 1.9  # stopped streaming the descent when the autopilot said so
    trajectory = reference.trajectory
    end = trajectory.sample(trajectory.duration_s).position_m
    np.testing.assert_allclose(end[:2], [4.0, 2.0])  # straight down ...
    assert end[2] < -TOUCHDOWN_BELOW_M  # ... past the floor, and on: still a descent where it gives up
    for t in (1.5, (0.45 + TOUCHDOWN_BELOW_M) / LANDING_LAST_SPEED_M_S + 3.0):
        sample = trajectory.sample(t)
        np.testing.assert_allclose(sample.position_m[:2], [4.0, 2.0])
        assert -sample.velocity_m_s[2] == pytest.approx(LANDING_LAST_SPEED_M_S)
    # on the ground at 1.5 s, and the land detector silent: down once no lower for 1.5 s
    # while asked at least 0.4 m lower
    f = _touch_down(on_ground_after_s=None)
    said = [e for e in f.log.events if "landing:" in e]
    assert len(said) == 1 and "no lower for 1.5 s" in said[0], f.log.events
    assert 1.5 + TOUCHDOWN_STILL_S - 0.2 <= f._stream.published[-1][0] <= 1.5 + TOUCHDOWN_STILL_S + 0.2
    # not yet following in its first second, then down: not taken for the ground
    f = _touch_down(on_ground_after_s=2.9, height_m=lambda t: 0.45 if t < 1.2 else max(0.45 - 0.3 * (t - 1.2), 0.0))
    assert any("on the ground under the companion's setpoints after 2.9 s" in e for e in f.log.events), f.log.events
    # on the ground at 1.5 s, the land detector silent and the estimate sinking on at 0.2 m/s
    # (PX4 SIH): down once the map has it 0.2 m under the floor
    f = _touch_down(on_ground_after_s=None, height_m=lambda t: 0.45 - 0.3 * t if t < 1.5 else -0.2 * (t - 1.5))
    said = [e for e in f.log.events if "landing:" in e]
    assert len(said) == 1 and "under the floor" in said[0], f.log.events
    assert 2.4 <= f._stream.published[-1][0] <= 2.6
    # still coming down (slowly) when the time is up: the autopilot lands it, and it is said
    f = _touch_down(on_ground_after_s=None, height_m=lambda t: 0.45 - 0.06 * t)
    assert any("no ground detected" in e for e in f.log.events), f.log.events
    assert f._stream.published[-1][0] < (0.45 + TOUCHDOWN_BELOW_M) / LANDING_LAST_SPEED_M_S + 5.0


def test_the_touchdown_asks_for_its_descent_whatever_the_vertical_bias_measured():
    """The velocity bias the outer loop takes out stays out across, but not in height while
    touching down: PX4's land detector waits for a descent asked for."""
    from tests.companion.test_failsafes import make_flight

    f, link = make_flight(velocity_bias_feed_forward=True)
    f._velocity_bias.bias_m_s = lambda now: np.array([0.1, 0.2, -0.4])
    f._send_setpoint(np.array([4.0, 2.0, 0.3]), np.array([0.0, 0.0, -0.3]), 0.0)
    np.testing.assert_allclose(link.sent[-1][1], [-0.1, -0.2, 0.1])  # in the air: all of it out (here: up)
    f._touching_down = True
    f._send_setpoint(np.array([4.0, 2.0, 0.3]), np.array([0.0, 0.0, -0.3]), 0.0)
    np.testing.assert_allclose(link.sent[-1][1], [-0.1, -0.2, -0.3])


def test_over_a_wide_low_block_the_search_widens_to_a_clear_column():
    """Flying 3 m up over the middle of a 7 x 7 m block 2 m high, no column within 3 m reaches
    the ground; the search doubles until one does, rather than landing onto the block."""
    block = _block([1.5, 1.5, 0.0], [8.5, 8.5, 2.0])
    narrow = choose_spot([5.0, 5.0, 3.0], block, RES, 0.3, 0.6, [0, 0, 0], [14, 14, 4], handover_m=0.45)
    assert narrow.clearance_m < 0.3, "within 3 m every column meets the block"
    spot = choose_spot([5.0, 5.0, 3.0], block, RES, 0.3, 0.6, [0, 0, 0], [14, 14, 4], handover_m=0.45,
                       widen_to_m=6.0)
    assert spot.clearance_m >= 0.3 + 0.2 - 1e-9 and 3.0 < spot.moved_m <= 6.0
    x, y = spot.point_m[:2]
    assert not (1.5 - 0.3 < x < 8.5 + 0.3 and 1.5 - 0.3 < y < 8.5 + 0.3), "beside the block, not on it"
    same = choose_spot([5.0, 5.0, 3.0], np.zeros((0, 3)), RES, 0.3, 0.6, [0, 0, 0], [14, 14, 4], handover_m=0.45,
                       widen_to_m=6.0)
    assert same.moved_m == 0.0, "open ground: the search is not widened"


def test_the_sides_count_nearer_by_the_estimates_error():
    """Holding 0.8 m from the north side (the estimate's error 0.9 m): the spot moves in until
    the side, taken 0.9 m nearer, leaves the column its room; without that, a step suffices."""
    here = [10.0, 9.2, 2.0]
    bare = choose_spot(here, np.zeros((0, 3)), RES, 0.3, 0.6, [0, 0, 0], [20, 10, 4], handover_m=0.45)
    kept = choose_spot(here, np.zeros((0, 3)), RES, 0.3, 0.6, [0, 0, 0], [20, 10, 4], handover_m=0.45,
                       side_room_m=0.9)
    assert bare.point_m[1] >= 8.9 - 1e-9
    assert kept.point_m[1] <= 10.0 - 0.9 - (0.3 + 0.6) + 1e-9 and kept.clearance_m >= 0.3 + 0.6 - 1e-9
    assert kept.moved_m <= 1.5
