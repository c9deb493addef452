"""The voxel walk against brute-force sampling, and the sub-segment property."""

from __future__ import annotations

import numpy as np
import pytest

from planners import kernels


def _dense_free(grid, a, b, n=4000):
    t = np.linspace(0, 1, n)[:, None]
    pts = a + (b - a) * t
    idx = np.floor(pts).astype(int)
    inside = np.all((idx >= 0) & (idx < np.array(grid.shape)), axis=1)
    if not inside.all():
        return False
    return not grid[tuple(idx.T)].any()


@pytest.mark.parametrize("seed", range(5))
def test_walk_never_misses_what_sampling_sees(seed):
    rng = np.random.default_rng(seed)
    grid = (rng.random((20, 20, 6)) < 0.08).astype(np.uint8)
    disagreements = 0
    for _ in range(400):
        a = rng.random(3) * grid.shape
        b = rng.random(3) * grid.shape
        walk = kernels.segment_free(grid, *a, *b)
        dense = _dense_free(grid, a, b)
        if walk:
            assert dense, (a, b)  # a free walk is free under sampling
        disagreements += walk != dense
    assert disagreements < 40  # the walk is not blanket-pessimistic either


def test_exact_diagonal_checks_side_cells_and_pieces_agree():
    grid = np.zeros((4, 4, 1), dtype=np.uint8)
    grid[1, 0, 0] = 1  # a side cell of the diagonal through the corner (1, 1)
    a, b = np.array([0.5, 0.5, 0.5]), np.array([2.5, 2.5, 0.5])
    assert not kernels.segment_free(grid, *a, *b)
    grid[1, 0, 0] = 0
    assert kernels.segment_free(grid, *a, *b)
    for t in np.linspace(0.05, 0.95, 19):
        mid = a + (b - a) * t
        assert kernels.segment_free(grid, *a, *mid) and kernels.segment_free(grid, *mid, *b)


def test_outside_the_grid_is_blocked():
    grid = np.zeros((3, 3, 1), dtype=np.uint8)
    assert not kernels.segment_free(grid, 0.5, 0.5, 0.5, 3.5, 0.5, 0.5)
    assert not kernels.segment_free(grid, -0.5, 0.5, 0.5, 1.5, 0.5, 0.5)
