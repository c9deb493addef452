"""Scan-to-map alignment: a frame placed by a wandering estimate is laid back onto the map,
along the directions the scene pins down and no others."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.alignment import align_translation, frame_points_and_normals, ground_height_shift
from mapping.depth import Intrinsics, look_at, render_depth
from mapping.voxel_map import VoxelMap
from mapping.world import parse_world

K = Intrinsics.from_fov(160, 120, 87.0)


def _world(obstacles):
    return parse_world({"format": "trilha-world/1", "name": "t", "dims": 3,
                        "bounds": {"min": [0, 0, 0], "max": [12, 10, 5]}, "resolution": 0.1, "robot_radius": 0.3,
                        "start": [1, 5, 1.5], "goal": [11, 5, 1.5], "obstacles": obstacles})


CLUTTER = [{"type": "box", "min": [6.0, 2.0, 0.0], "max": [6.5, 4.5, 3.0]},
           {"type": "cylinder", "center": [5.0, 6.5], "radius": 0.4, "z": [0.0, 3.0]},
           {"type": "box", "min": [8.0, 5.0, 0.0], "max": [8.4, 8.0, 2.0]},
           {"type": "box", "min": [3.5, 7.0, 0.0], "max": [7.0, 7.4, 3.0]}]  # a wall along the way, facing south
# Voxel centres stand up to half a voxel (0.05 m) off the surfaces they hold: the tolerance.
VOXEL_BIAS_M = 0.06


def _mapped(world, eyes):
    vmap = VoxelMap(world.bounds_min, world.bounds_max, 0.1)
    for eye in eyes:
        T = look_at(eye, np.asarray(eye) + [1.0, 0.0, -0.35])
        vmap.insert_depth(render_depth(world, K, T, 160, 120), K, T)
    return vmap


def _frame_off_by(world, eye, off):
    """A frame seen from `eye` and placed as though the camera were at `eye + off`."""
    T = look_at(eye, np.asarray(eye) + [1.0, 0.1, -0.35])
    depth = render_depth(world, K, T, 160, 120)
    placed = T.copy()
    placed[:3, 3] += off
    return frame_points_and_normals(depth, K, placed)


def test_a_frame_placed_off_by_the_estimates_wander_is_laid_back_on_the_map():
    world = _world(CLUTTER)
    vmap = _mapped(world, [[1.0, 5.0, 1.5], [1.5, 4.5, 1.5], [2.0, 5.5, 1.6]])
    off = np.array([0.25, -0.2, 0.15])
    points, normals = _frame_off_by(world, [2.5, 5.0, 1.5], off)
    found = align_translation(points, normals, vmap.occupied_centres_near([6, 5, 1.5], 6.0), ground_z_m=0.0)
    assert found is not None and len(found.constrained_axes) == 3  # the ground, faces west and south: all pinned
    np.testing.assert_allclose(found.shift_m, -off, atol=VOXEL_BIAS_M)
    assert found.residual_m < 0.06 and found.matched_share > 0.5


def test_a_frame_where_it_should_be_is_left_where_it_is():
    world = _world(CLUTTER)
    vmap = _mapped(world, [[1.0, 5.0, 1.5], [1.5, 4.5, 1.5]])
    points, normals = _frame_off_by(world, [2.5, 5.0, 1.5], np.zeros(3))
    found = align_translation(points, normals, vmap.occupied_centres_near([6, 5, 1.5], 6.0), ground_z_m=0.0)
    assert np.linalg.norm(found.shift_m) < VOXEL_BIAS_M


def test_a_scene_of_one_wall_and_the_ground_corrects_only_across_them():
    world = _world([{"type": "box", "min": [6.0, 0.0, 0.0], "max": [6.5, 10.0, 5.0]}])  # a wall facing west
    vmap = _mapped(world, [[1.0, 5.0, 1.5], [1.5, 5.0, 1.5]])
    off = np.array([0.2, 0.3, -0.1])  # 0.3 m along the wall: nothing in view can tell that
    points, normals = _frame_off_by(world, [2.0, 5.0, 1.5], off)
    found = align_translation(points, normals, vmap.occupied_centres_near([5, 5, 1.5], 6.0), ground_z_m=0.0)
    assert found is not None and len(found.constrained_axes) == 2
    assert found.shift_m[0] == pytest.approx(-0.2, abs=VOXEL_BIAS_M)
    assert found.shift_m[2] == pytest.approx(0.1, abs=VOXEL_BIAS_M)
    assert abs(found.shift_m[1]) < 0.03  # not guessed


def test_nothing_to_match_is_no_alignment():
    world = _world(CLUTTER)
    points, normals = _frame_off_by(world, [2.5, 5.0, 1.5], np.zeros(3))
    assert align_translation(points, normals, np.zeros((0, 3))) is None
    assert align_translation(points, normals, np.array([[100.0, 100.0, 100.0]])) is None


def test_the_ground_is_the_lowest_level_layer_not_the_biggest():
    rng = np.random.default_rng(3)
    up = np.tile([0.0, 0.0, 1.0], (600, 1))
    ground = np.c_[rng.uniform(0, 5, (200, 2)), 0.4 + rng.normal(0, 0.01, 200)]  # placed 0.4 m high
    box_top = np.c_[rng.uniform(0, 5, (400, 2)), 0.9 + rng.normal(0, 0.01, 400)]  # more of the view
    fit = ground_height_shift(np.r_[ground, box_top], up, ground_z_m=0.0, window_m=1.0)
    assert abs(fit.shift_z_m + 0.4) < 0.01 and fit.points >= 190
    walls = np.c_[rng.uniform(0, 5, (600, 2)), rng.uniform(-0.5, 0.5, 600)]
    assert ground_height_shift(walls, np.tile([1.0, 0.0, 0.0], (600, 1)), ground_z_m=0.0) is None  # nothing level
    assert ground_height_shift(box_top, up[:400], ground_z_m=0.0, window_m=0.35) is None  # out of the window
