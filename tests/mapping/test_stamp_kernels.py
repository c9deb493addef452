"""Stamping tall discs (moving obstacles) into a grid, against a brute-force reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.stamp_kernels import stamp_discs


def _reference(shape, origin, res, centres, radii, half_height, value, start):
    out = start.copy()
    idx = np.indices(shape).reshape(3, -1).T
    mid = origin + (idx + 0.5) * res
    for c, r in zip(centres, radii):
        across = (mid[:, 0] - c[0]) ** 2 + (mid[:, 1] - c[1]) ** 2 <= (r + res * math.sqrt(2) / 2) ** 2
        if math.isinf(half_height):
            up = np.ones(len(idx), bool)
        else:
            z0 = math.floor((c[2] - half_height - origin[2]) / res)
            z1 = math.ceil((c[2] + half_height - origin[2]) / res) + 1
            up = (idx[:, 2] >= z0) & (idx[:, 2] < z1)
        hit = (across & up).reshape(shape)
        out[hit] = value
    return out


@pytest.mark.parametrize("value", [True, False])
@pytest.mark.parametrize("half_height", [0.35, math.inf])
def test_discs_match_the_brute_force_cells(value, half_height):
    rng = np.random.default_rng(4)
    shape, origin, res = (30, 24, 12), np.array([-0.5, 0.2, 0.0]), 0.1
    start = rng.random(shape) < 0.4
    centres = rng.random((7, 3)) * [3.4, 2.8, 1.2] + [-0.7, 0.0, 0.0]  # some hang over the edges
    radii = 0.05 + rng.random(7) * 0.4
    grid = start.copy()
    stamp_discs(grid, origin, res, centres, radii, half_height, value)
    np.testing.assert_array_equal(grid, _reference(shape, origin, res, centres, radii, half_height, value, start))
    assert not np.array_equal(grid, start)


def test_no_discs_change_nothing():
    grid = np.ones((5, 5, 5), bool)
    stamp_discs(grid, np.zeros(3), 0.1, np.zeros((0, 3)), np.zeros(0), 1.0, False)
    assert grid.all()


def test_a_trail_clears_only_voxels_with_no_return_since():
    from mapping.stamp_kernels import clear_discs_not_hit_since

    grid = np.ones((10, 10, 3), bool)
    last_hit = np.zeros((10, 10, 3), np.int32)  # z = 0: no return ever (a prior map's voxel)
    last_hit[:, :, 1] = 5  # last return at frame 5
    last_hit[:, :, 2] = 9  # and at frame 9
    clear_discs_not_hit_since(grid, last_hit, np.zeros(3), 0.1, np.array([[0.5, 0.5, 0.0]]), np.array([0.2]),
                              np.array([7]), math.inf)
    inside, outside = (5, 5), (0, 0)
    assert grid[inside + (0,)] and grid[inside + (2,)]  # prior-only, and returned after frame 7: kept
    assert not grid[inside + (1,)]  # no return since frame 7: cleared
    assert grid[outside].all()
