"""Plans keep further from what the camera saw long ago once the estimate is seen to wander
(`Flight._grown_for_wander`): the vehicle is placed by the estimate now, a voxel where the
estimate put it when it was last seen."""

from __future__ import annotations

import numpy as np

from companion.drift import DriftConfig, EstimateDrift
from mapping.stamp_kernels import grow_across
from planners.trajectory import time_parametrise
from tests.companion.test_failsafes import make_flight


def _pillar(x, y, z0=0.0, z1=3.0, res=0.1):
    zs = np.arange(z0 + res / 2, z1, res)
    return np.column_stack([np.full(zs.size, x), np.full(zs.size, y), zs])


def _seen(f, points, time_s):
    """Integrate `points` as one map frame taken at `time_s` (seen from 3 m south of them)."""
    origin = points.mean(axis=0) - [0.0, 3.0, 0.0]
    f.map.insert_points(points, origin)
    f._note_frame_time(f.map.frames_integrated, time_s)


def test_growth_across_marks_a_disc_in_the_cells_layer_only():
    grid = np.zeros((9, 9, 3), dtype=bool)
    grow_across(grid, [[4, 4, 1], [0, 0, 0]], [2, 0])
    assert grid[:, :, 1].sum() == 13  # cells within 2 of the centre: 1 + 4 + 4 + 4
    assert grid[4, 6, 1] and grid[2, 4, 1] and not grid[6, 6, 1]
    assert not grid[:, :, 2].any() and grid[:, :, 0].sum() == 1  # reach 0: the cell itself


def test_the_uncertainty_grows_with_age_only_once_the_wander_is_seen():
    drift = EstimateDrift(DriftConfig())
    assert not drift.across_uncertainty_m([0.0, 5.0, 60.0]).any()
    drift.wander_seen_s = 10.0
    u = drift.across_uncertainty_m([0.0, 1.0, 5.0, 60.0])
    assert u[0] == 0.0 and 0.2 < u[1] < u[2] and u[3] == drift.config.max_across_uncertainty_m


def test_a_pillar_seen_long_ago_grows_in_the_planning_grid_and_a_fresh_one_does_not():
    f, _ = make_flight(unseen_shadow_m=0.0)  # (shadows are their own test)
    old, fresh = _pillar(4.05, 2.05), _pillar(6.05, 2.05)
    _seen(f, old, 10.0)
    _seen(f, fresh, 15.0)
    start = np.array([5.0, 1.0, 1.0])
    assert np.array_equal(f._planning_grid(f.map, None, True, start).occupied, f.map.occupied_grid().occupied), \
        "nothing grows before the estimate is seen to wander"
    f.drift.wander_seen_s = 12.0
    f._shadowed_grid = None
    grid = f._planning_grid(f.map, None, True, start).occupied
    layer = int(1.05 / 0.1)
    (ox, oy), (fx, fy) = (int(4.05 / 0.1), int(2.05 / 0.1)), (int(6.05 / 0.1), int(2.05 / 0.1))
    reach = int(f.drift.config.max_across_uncertainty_m / 0.1 + 1e-9)  # 5 s old: at the cap
    assert grid[ox + reach, oy, layer] and grid[ox, oy - reach, layer] and not grid[ox + reach + 1, oy, layer]
    assert not grid[fx + 1, fy, layer], "a voxel seen in the latest frame is not grown"
    assert not f._planning_grid(f.map, None, False, start).occupied[ox + 1, oy, layer], \
        "the bare grid (the fallback rung) is the map as it is"


def test_a_plan_keeps_the_wander_from_a_pillar_seen_long_ago_and_the_path_is_not_flagged():
    f, _ = make_flight(unseen_shadow_m=0.0)
    f.goal = np.array([9.0, 2.05, 1.0])
    f._margin_m = 0.1
    _seen(f, _pillar(5.05, 2.05), 10.0)
    _seen(f, _pillar(9.55, 4.55), 15.0)  # a later frame saw only the far corner (the pillar is behind)
    start = np.array([2.5, 2.05, 1.0])  # (within `horizon_m` of the pillar)

    def least_clearance(path):
        dense = np.vstack([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
        return float(np.hypot(dense[:, 0] - 5.05, dense[:, 1] - 2.05).min()) - 0.05  # to the voxel's face

    near = least_clearance(f._plan_sync(start, "astar").path)
    f.drift.wander_seen_s = 12.0
    f._shadowed_grid = None
    planned = f._plan_sync(start, "astar")
    far = least_clearance(planned.path)
    need = f.config.robot_radius_m + f._margin_m
    cap = f.drift.config.max_across_uncertainty_m
    assert far >= need + cap - 0.05 and far >= near + cap - 0.1, (near, far)
    f.trajectory, f.trajectory_t0 = time_parametrise(planned.path, speed_m_s=1.0), 0.0
    assert f._blocked_ahead_m() is None, "the plan made with room is not flagged as blocked by the map as it is"
