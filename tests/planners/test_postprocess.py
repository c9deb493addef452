from __future__ import annotations

import numpy as np
import pytest

from planners import Problem, create, postprocess
from planners.trajectory import time_parametrise
from tests.conftest import problem


def _corridor() -> Problem:
    """A 2D L-shaped corridor one robot wide: smoothing must not cut the inside corner."""
    occ = np.ones((60, 60), dtype=bool)
    occ[5:8, 5:55] = False   # along y at x = 5..8
    occ[5:55, 52:55] = False  # along x at y = 52..55
    return Problem(occ, np.zeros(2), 0.1, start=[0.65, 0.6], goal=[5.4, 5.35])


def test_shortcut_keeps_only_needed_corners_and_stays_free():
    p = problem("indoor-unstructured-3d")
    raw = create("astar", smooth=False).plan(p).raw_path
    short = postprocess.shortcut(p, raw)
    assert 2 <= len(short) < len(raw) / 5
    assert p.path_free(short)


def _wall_room(risk=False) -> Problem:
    """A 3D room 6 m long with a 1.5 m wall across it at x = 3 m."""
    occ = np.zeros((60, 20, 50), dtype=bool)
    occ[29:31, :, :15] = True
    cost = None
    if risk:
        cost = np.zeros(occ.shape, dtype=np.float32)
        cost[26:34, :, 15:20] = 1.0  # a risk zone over the wall's top
    return Problem(occ, np.zeros(3), 0.1, start=[0.5, 1.0, 0.5], goal=[5.5, 1.0, 0.5], risk_cost=cost, seed=3)


_DETOUR = np.array([[0.5, 1.0, 0.5], [2.0, 1.0, 4.5], [4.0, 1.0, 4.5], [5.5, 1.0, 0.5]])  # climbs 3 m too high


def test_tightening_pulls_a_detour_down_to_the_obstacle_it_passes():
    p = _wall_room()
    assert p.path_free(postprocess.shortcut(p, _DETOUR))
    assert postprocess.shortcut(p, _DETOUR)[:, 2].max() == 4.5  # dropping vertices alone cannot help
    taut = postprocess.tighten(p, _DETOUR)
    assert p.path_free(taut)
    np.testing.assert_array_equal(taut[[0, -1]], _DETOUR[[0, -1]])
    length = lambda q: float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())  # noqa: E731
    assert length(taut) < 0.75 * length(_DETOUR)
    assert taut[:, 2].max() < 2.2  # over a 1.5 m wall, not at 4.5 m
    np.testing.assert_array_equal(taut, postprocess.tighten(p, _DETOUR))  # seeded: the same path again


def test_tightening_goes_no_deeper_into_the_risk_zone():
    p = _wall_room(risk=True)
    taut = postprocess.tighten(p, _DETOUR)
    assert p.path_free(taut)
    risks = [float(r) for r in _segment_risks(p, taut)]
    assert max(risks) == 0.0  # the detour never entered the zone, so the taut path does not
    assert taut[:, 2].max() >= 1.99  # it passes above the zone instead (z >= 2.0 m)


def _segment_risks(p: Problem, pts):
    from planners import kernels

    return kernels.segment_risks(p.grid3, p.risk3, p.has_risk, p.to_cells3(pts))


def test_smoothing_repairs_tight_corners():
    p = _corridor()
    result = create("astar").plan(p)
    assert p.path_free(result.path)
    assert result.length_m <= result.raw_length_m + 1e-9


def _flight_time_s(path) -> float:
    return time_parametrise(path, speed_m_s=1.0, accel_m_s2=1.5, lateral_accel_m_s2=1.5).duration_s


def _min_cruise_speed(path) -> float:
    v = np.linalg.norm(time_parametrise(path, 1.0, 1.5, 1.5).velocities_m_s, axis=1)
    return float(v[10:-10].min())


def _box() -> Problem:
    occ = np.zeros((100, 100), dtype=bool)
    occ[30:50, 30:50] = True  # a box at x, y 3-5 m
    return Problem(occ, np.zeros(2), 0.1, start=[5.05, 1.0], goal=[1.0, 9.0])


def test_a_corner_that_touches_an_obstacle_moves_out_and_is_flown_round_not_slowed_at():
    """Rounding a taut path's corner cuts into what it touches; the corner moves out of
    the turn by the cut instead of being tightened to sharp."""
    p = _box()
    taut = np.array([[5.05, 1.0], [5.05, 5.05], [5.05 - 4 * np.sin(np.pi / 4), 5.05 + 4 * np.cos(np.pi / 4)]])
    assert p.path_free(taut)  # north up the box's east side, then north-west past its corner
    kept, _ = postprocess._rounded_free(p, taut, 1.0, 0.05, move_corners=False)
    curve = postprocess.smooth(p, taut)
    assert p.path_free(curve) and p.path_free(kept)
    np.testing.assert_allclose(curve[[0, -1]], taut[[0, -1]])
    assert _min_cruise_speed(kept) < 0.55 < 0.75 < _min_cruise_speed(curve)
    assert _flight_time_s(curve) < _flight_time_s(kept)
    assert np.linalg.norm(curve - taut[1], axis=1).min() < 0.2  # it still turns at the corner


def test_a_run_of_short_legs_round_an_edge_becomes_one_corner():
    """Tightening leaves cell steps where a path bends round an edge; each caps its
    neighbours' rounding at a fraction of a cell (measured: such turns flown at 0.4 m/s)."""
    p = _box()
    steps = np.array([[5.05, 1.0], [5.05, 4.98], [5.03, 5.06], [4.98, 5.1], [1.0, 9.0]])  # two 7 cm legs
    assert p.path_free(steps)
    merged = postprocess._merge_short_legs(p, steps, 0.25)
    assert len(merged) == 3 and p.path_free(merged)
    kept, _ = postprocess._rounded_free(p, steps, 1.0, 0.05, move_corners=False)
    curve = postprocess.smooth(p, steps)
    assert p.path_free(curve)
    assert _min_cruise_speed(kept) < 0.45 and _min_cruise_speed(curve) > 0.7
    assert _flight_time_s(curve) < _flight_time_s(kept) - 0.1


def test_a_wider_turn_is_taken_only_when_it_is_quicker():
    """In a corridor one robot wide, moving the corner out lengthens the path more than the
    wider turn saves: the curve keeps to the taut path, no longer than A*'s own."""
    p = _corridor()
    raw = create("astar", smooth=False).plan(p).raw_path
    taut = postprocess.tighten(p, postprocess.shortcut(p, raw))
    curve = postprocess.smooth(p, taut)
    assert p.path_free(curve)
    assert np.linalg.norm(np.diff(curve, axis=0), axis=1).sum() <= np.linalg.norm(np.diff(raw, axis=0), axis=1).sum()


def test_smoothed_curve_is_free_and_continuous():
    p = problem("forest-3d")
    result = create("rrtconnect").plan(p)
    steps = np.linalg.norm(np.diff(result.path, axis=0), axis=1)
    assert steps.max() <= min(p.resolution_m / 2, 0.25) + 1e-6 or len(result.path) < 20
    assert p.path_free(result.path)


def test_no_smooth_returns_raw():
    p = problem("small-simple-2d")
    result = create("astar", smooth=False).plan(p)
    np.testing.assert_array_equal(result.path, result.raw_path)


@pytest.mark.parametrize("speed,accel", [(1.0, 0.5), (2.0, 1.0)])
def test_trajectory_respects_limits_and_rests_at_the_ends(speed, accel):
    p = problem("indoor-unstructured-3d")
    path = create("astar").plan(p).path
    traj = time_parametrise(path, speed_m_s=speed, accel_m_s2=accel)
    v = np.linalg.norm(traj.velocities_m_s, axis=1)
    assert v.max() <= speed + 1e-9
    assert v[0] == 0 and v[-1] == 0
    dv = np.abs(np.diff(v)) / np.diff(traj.times_s)
    assert dv.max() <= accel * 1.6  # discrete curvature limits; the bound is on v^2 per metre
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert traj.duration_s >= length / speed
    s0, s1 = traj.sample(0.0), traj.sample(traj.duration_s + 5)
    np.testing.assert_allclose(s0.position_m, path[0])
    np.testing.assert_allclose(s1.position_m, path[-1])
    mid = traj.sample(traj.duration_s / 2)
    assert np.linalg.norm(mid.velocity_m_s) > 0


def test_a_path_that_hooks_back_and_forth_is_flown_in_seconds_not_parked_on():
    """Two turn-backs in a row are two stops with nothing between them: the segment took
    1e8 s, and a vehicle on it hovered silently until the mission timed out."""
    hook = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.95, 0.0, 1.0], [2.0, 0.0, 1.0]])
    traj = time_parametrise(hook, speed_m_s=1.0, accel_m_s2=1.5, lateral_accel_m_s2=1.5)
    length = float(np.linalg.norm(np.diff(hook, axis=0), axis=1).sum())
    assert traj.duration_s < length / 1.0 + 6.0  # cruise plus stopping and starting three times
    b = int(np.argmin(np.linalg.norm(traj.positions_m - hook[1], axis=1)))
    assert np.allclose(traj.positions_m[b + 1], hook[2])
    between = traj.times_s[b + 1] - traj.times_s[b]  # the 5 cm between the two stops
    assert between == pytest.approx(2 * np.sqrt(0.05 / 1.5))  # accelerating and braking over it
    np.testing.assert_allclose(traj.sample(traj.duration_s).position_m, hook[-1])


def _open_room(wall=False) -> Problem:
    occ = np.zeros((80, 80), dtype=bool)
    if wall:
        occ[11:13, 20:60] = True  # a wall just east of the path, where the heading points
    return Problem(occ, np.zeros(2), 0.1, start=[1.0, 4.0], goal=[1.05, 7.5])


def _direction(a, b):
    d = np.asarray(b) - np.asarray(a)
    return d / np.linalg.norm(d)


def test_a_spliced_path_leaves_along_the_vehicles_heading_and_rejoins_tangentially():
    p = _open_room()
    path = postprocess.resample(np.array([[1.0, 4.0], [1.0, 7.5]]), 0.05)  # due north
    heading = np.array([1.0, 0.3, 0.0])  # the vehicle flies east-north-east (3D heading, 2D problem)
    blended = postprocess.blend_start(p, path, heading, blend_m=1.0)
    assert np.allclose(blended[0], path[0]) and np.allclose(blended[-1], path[-1])
    assert _direction(blended[0], blended[1]) @ _direction([0, 0], heading[:2]) > 0.99
    # beyond the blend the path is the old one, entered along it
    far = np.linalg.norm(blended - path[0], axis=1) > 1.2
    assert np.allclose(blended[far][:, 0], 1.0)
    k = np.argmax(far)
    assert _direction(blended[k - 2], blended[k - 1]) @ np.array([0.0, 1.0]) > 0.98
    assert p.path_free(blended)
    turn = np.diff(np.unwrap(np.arctan2(*np.diff(blended, axis=0).T[::-1])))
    assert np.abs(turn).max() < np.radians(15)  # no corner: the turn is spread out


@pytest.mark.parametrize("case", ["blocked", "u-turn", "short"])
def test_the_path_stays_as_planned_when_a_blend_would_not_do(case):
    p = _open_room(wall=(case == "blocked"))
    path = postprocess.resample(np.array([[1.0, 4.0], [1.0, 7.5]]), 0.05)
    heading = {"blocked": [1.0, 0.2], "u-turn": [0.0, -1.0], "short": [1.0, 0.2]}[case]
    if case == "short":
        path = path[:30]  # 1.45 m: shorter than twice the blend
    assert np.array_equal(postprocess.blend_start(p, path, heading, blend_m=1.0), path)


def test_a_path_that_turns_back_stops_at_the_turn():
    traj = time_parametrise(np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [1.0, 0.0, 1.0]]), speed_m_s=1.0,
                            accel_m_s2=1.5)
    at_turn = np.argmin(np.linalg.norm(traj.positions_m - [2.0, 0.0, 1.0], axis=1))
    assert np.linalg.norm(traj.velocities_m_s[at_turn]) == 0.0
    jumps = np.linalg.norm(np.diff(traj.velocities_m_s, axis=0), axis=1) / np.diff(traj.times_s)
    assert jumps.max() <= 1.5 + 1e-6


def test_the_acceleration_feed_forward_holds_a_turn():
    """On an arc of radius 1 m at 1 m/s the vehicle needs 1 m/s^2 towards the centre."""
    theta = np.linspace(0.0, np.pi, 80)
    arc = np.column_stack([np.cos(theta), np.sin(theta), np.ones_like(theta)])
    traj = time_parametrise(arc, speed_m_s=1.0, accel_m_s2=1.5, lateral_accel_m_s2=1.5)
    mid = traj.sample(traj.duration_s / 2)
    np.testing.assert_allclose(mid.velocity_m_s, [-1.0, 0.0, 0.0], atol=0.02)
    np.testing.assert_allclose(mid.acceleration_m_s2, [0.0, -1.0, 0.0], atol=0.05)
    assert np.allclose(traj.sample(traj.duration_s).acceleration_m_s2, 0.0)
    assert np.linalg.norm(traj.accelerations_m_s2, axis=1).max() <= np.hypot(1.5, 1.5) + 1e-9


def test_a_splice_follows_the_old_trajectory_until_the_new_one_starts():
    from planners.trajectory import splice

    old = time_parametrise(np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0]]), speed_m_s=1.0)
    start = old.sample(3.3)
    new = time_parametrise(np.array([start.position_m, start.position_m + [0.0, 5.0, 0.0]]), speed_m_s=1.0,
                           start_speed_m_s=1.0)
    joined = splice(old, 3.0, 3.3, new)
    for t in (0.0, 0.1, 0.29):  # still the old trajectory: no jump ahead to the new start
        np.testing.assert_allclose(joined.sample(t).position_m, old.sample(3.0 + t).position_m, atol=1e-9)
    for t in (0.0, 1.0, new.duration_s):
        np.testing.assert_allclose(joined.sample(0.3 + t).position_m, new.sample(t).position_m, atol=1e-9)
    assert np.all(np.diff(joined.times_s) >= 0) and joined.accelerations_m_s2.shape == joined.positions_m.shape
    assert splice(old, 3.0, 3.0, new) is new


def test_a_corner_tightened_to_sharp_is_flown_through_exactly_and_the_others_stay_round():
    """A sharp corner splits the curve, so no sample chord cuts across it; before, one
    corner that could not be rounded made the whole path the sharp polyline."""
    wps = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [8.0, 4.0]])
    curve = postprocess._rounded_curve(wps, np.array([1.0, 1.0, 0.0, 1.0]), 0.05)
    assert np.linalg.norm(curve - wps[2], axis=1).min() < 1e-12  # on the sharp corner
    assert np.linalg.norm(curve - wps[1], axis=1).min() > 0.1  # round the other
    np.testing.assert_allclose(curve[[0, -1]], wps[[0, -1]])
    assert np.linalg.norm(np.diff(curve, axis=0), axis=1).max() <= 0.05 + 1e-9


def test_a_smoothed_curve_that_is_not_free_falls_back_to_the_free_steps_before_it(monkeypatch):
    """Should smoothing ever hand back a curve the final check finds blocked, the plan
    flies the tightened polyline (free by construction) instead of failing."""
    p = _wall_room()
    through_the_wall = np.array([p.start, [3.0, 1.0, 0.5], p.goal])
    monkeypatch.setattr(postprocess, "refine", lambda problem, raw, corner: through_the_wall)
    result = create("astar").plan(p)
    assert p.path_free(result.path)
    assert result.info["smoothing_fell_back_to"] == "tightened" and not result.smoothed
    np.testing.assert_allclose(result.path[[0, -1]], [p.start, p.goal])
