"""Rasterisation and inflation are conservative: a free cell is free in every point."""

from __future__ import annotations

import numpy as np
import pytest

from mapping import OccupancyGrid, inflate, parse_world, planning_layers, rasterise, risk_cost
from mapping.raster import free_at_radii, unseen_shadows
from tests.conftest import world


def _random_points_in_cells(grid, cells, rng, per_cell=8):
    offsets = rng.random((len(cells), per_cell, grid.dims))
    pts = grid.origin_m + (cells[:, None, :] + offsets) * grid.resolution_m
    return pts.reshape(-1, grid.dims)


@pytest.mark.parametrize("name", ["small-unstructured-2d", "indoor-unstructured-3d", "forest-3d"])
def test_free_cells_keep_the_robot_clear(name):
    w = world(name)
    grid = inflate(rasterise(w), w.robot_radius_m)
    rng = np.random.default_rng(0)
    free = np.argwhere(~grid.occupied)
    sample = free[rng.choice(len(free), size=min(4000, len(free)), replace=False)]
    pts = _random_points_in_cells(grid, sample, rng)
    assert (w.clearance(pts) > w.robot_radius_m).all()


@pytest.mark.parametrize("name", ["small-unstructured-2d", "indoor-unstructured-3d"])
def test_every_obstacle_point_is_occupied(name):
    w = world(name)
    grid = rasterise(w)
    rng = np.random.default_rng(1)
    lo, hi = w.bounds_min, w.bounds_max
    pts = lo + rng.random((200_000, w.dims)) * (hi - lo)
    inside = pts[w.clearance(pts) < 0]
    assert len(inside) > 100
    cells = grid.cell_of(inside)
    assert grid.occupied[tuple(cells.T)].all()


def test_grid_shape_and_origin_follow_bounds():
    w = world("indoor-simple-3d")
    grid = rasterise(w)
    assert grid.shape == (200, 100, 50)
    np.testing.assert_allclose(grid.origin_m, w.bounds_min)
    assert rasterise(w, 0.25).shape == (80, 40, 20)


def test_inflation_grows_by_the_radius():
    w = parse_world({
        "format": "trilha-world/1", "dims": 2, "bounds": {"min": [0, 0], "max": [10, 10]},
        "resolution": 0.1, "robot_radius": 0.5, "start": [1, 1], "goal": [9, 9],
        "obstacles": [{"type": "box", "min": [4, 4], "max": [6, 6]}],
    })
    grid = rasterise(w)
    blocked = inflate(grid, 0.5).occupied
    row = blocked[:, 50]  # y = 5.05
    xs = grid.origin_m[0] + (np.nonzero(row[10:90])[0] + 10 + 0.5) * grid.resolution_m
    # The box spans x 4..6; cells whose any point is within 0.5 m are blocked: x in (3.5, 6.5)
    assert xs.min() == pytest.approx(3.45) and xs.max() == pytest.approx(6.55)


def test_the_bounds_are_walls_inflated_like_obstacles():
    """The floor, ceiling and sides of the operating area block the robot's centre within
    its radius, as an occupied cell just outside them would: an empty 3D room included."""
    w = parse_world({
        "format": "trilha-world/1", "dims": 3, "bounds": {"min": [0, 0, 0], "max": [4, 3, 2]},
        "resolution": 0.1, "robot_radius": 0.3, "start": [1, 1, 1], "goal": [3, 2, 1], "obstacles": [],
    })
    grid = rasterise(w)
    blocked = inflate(grid, 0.3).occupied
    column = blocked[20, 15, :]  # x, y = 2.05, 1.55: a column from floor to ceiling
    zs = grid.origin_m[2] + (np.nonzero(~column)[0] + 0.5) * grid.resolution_m
    # free where every point of the cell is more than 0.3 m from the floor and the ceiling
    assert zs.min() == pytest.approx(0.45) and zs.max() == pytest.approx(1.55)
    row = blocked[:, 15, 10]
    xs = grid.origin_m[0] + (np.nonzero(~row)[0] + 0.5) * grid.resolution_m
    assert xs.min() == pytest.approx(0.45) and xs.max() == pytest.approx(3.55)
    assert not inflate(grid, 0.3, walls=False).occupied.any()
    layers = planning_layers(grid, 0.3, risk_zone_m=0.5)
    np.testing.assert_array_equal(layers.blocked.occupied, blocked)
    assert layers.risk_cost[20, 15, 5] > 0 and layers.risk_cost[20, 15, 10] == 0  # z 0.55 costs, z 1.05 not


def test_faces_set_inside_the_grid_block_as_far_in_as_they_are_set():
    grid = OccupancyGrid(np.zeros((40, 30, 20), dtype=bool), np.zeros(3), 0.1)
    plain = inflate(grid, 0.3).occupied
    # the low x face 0.25 m in, the high y face 0.4 m in; the rest are the grid's own
    inset = (np.array([0.25, 0.0, 0.0]), np.array([0.0, 0.4, 0.0]))
    moved = inflate(grid, 0.3, walls_inset_m=inset).occupied
    xs = (np.nonzero(~moved[:, 15, 10])[0] + 0.5) * 0.1
    ys = (np.nonzero(~moved[20, :, 10])[0] + 0.5) * 0.1
    # free where every point of the cell is more than 0.3 m from the face: a lower edge past 0.55 m
    assert xs.min() == pytest.approx(0.65) and xs.max() == pytest.approx(3.55)
    assert ys.min() == pytest.approx(0.45) and ys.max() == pytest.approx(3.0 - 0.4 - 0.45)
    assert (moved | ~plain).all() and moved.sum() > plain.sum()  # more is blocked, nothing less
    zero = (np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(inflate(grid, 0.3, walls_inset_m=zero).occupied, plain)
    free = free_at_radii(grid, [0.3], walls_inset_m=inset)[0]
    np.testing.assert_array_equal(free, ~moved)
    layers = planning_layers(grid, 0.3, walls_inset_m=inset)
    np.testing.assert_array_equal(layers.blocked.occupied, moved)


def test_risk_zone_costs_more_near_obstacles_and_nothing_far():
    w = world("small-simple-2d")
    grid = rasterise(w)
    layers = planning_layers(grid, w.robot_radius_m, risk_zone_m=2.0)
    cost = layers.risk_cost
    assert (cost[layers.blocked.occupied] == 0).all()
    zone = cost > 0
    assert zone.any()
    free_far = ~layers.blocked.occupied & ~zone
    assert free_far.any()
    np.testing.assert_array_equal(cost, risk_cost(grid, w.robot_radius_m, 2.0))
    assert (risk_cost(grid, w.robot_radius_m, 0.0) == 0).all()


@pytest.mark.parametrize("name", ["small-unstructured-2d", "indoor-unstructured-3d"])
def test_stamped_clearance_equals_the_distance_transform_within_its_reach(name):
    from mapping import clearance_lower_bound

    grid = rasterise(world(name))
    exact = clearance_lower_bound(grid.occupied, grid.resolution_m)
    reach = 1.3
    stamped = clearance_lower_bound(grid.occupied, grid.resolution_m, max_m=reach)
    near = exact <= reach
    np.testing.assert_allclose(stamped[near], exact[near], atol=1e-6)
    assert np.isinf(stamped[exact > reach + 1e-6]).all()


def test_unseen_shadows_grow_only_into_unobserved_cells():
    occupied = np.zeros((9, 9, 9), dtype=bool)
    occupied[4, 4, 4] = True
    known = np.zeros_like(occupied)
    known[:, :4, :] = True  # one side seen free
    shadows = unseen_shadows(occupied, known, reach_cells=2)
    assert not shadows[occupied].any() and not shadows[known].any()
    assert shadows[4, 6, 4] and shadows[6, 6, 6] and shadows[2, 4, 2]  # within 2 cells per axis, unseen
    assert not shadows[4, 7, 4] and not shadows[4, 4, 7]  # beyond the reach
    assert not unseen_shadows(occupied, known, reach_cells=0).any()
