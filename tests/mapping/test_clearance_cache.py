"""The clearance cache gives exactly what a whole-grid computation gives, after any change."""

import numpy as np
import pytest

from mapping.clearance_cache import ClearanceCache
from mapping.raster import clearance_lower_bound

RES = 0.1


def _random_surfaces(rng, shape, n_boxes=12):
    occupied = np.zeros(shape, dtype=bool)
    for _ in range(n_boxes):
        lo = rng.integers(0, np.array(shape) - 2)
        hi = np.minimum(lo + rng.integers(1, 12, size=3), shape)
        occupied[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    return occupied


def _assert_same(cache, occupied, max_m):
    want = clearance_lower_bound(occupied, RES, max_m=max_m)
    got = cache.clearance(occupied, RES, max_m)
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    finite = np.isfinite(want)
    np.testing.assert_allclose(got[finite], want[finite], rtol=0, atol=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_it_matches_a_whole_grid_computation_after_additions_and_removals(seed):
    rng = np.random.default_rng(seed)
    shape = (160, 100, 40)
    occupied = _random_surfaces(rng, shape)
    cache = ClearanceCache()
    _assert_same(cache, occupied, 0.8)
    for step in range(6):
        occupied = occupied.copy()
        # remove a box of cells (a map clearing, a mover leaving) and add a few others
        lo = rng.integers(0, np.array(shape) - 5)
        occupied[lo[0]:lo[0] + rng.integers(1, 8), lo[1]:lo[1] + 4, lo[2]:lo[2] + 5] = False
        for _ in range(rng.integers(0, 40)):
            occupied[tuple(rng.integers(0, shape))] = True
        # and a solid box, whose added interior cells the update does not stamp
        lo = rng.integers(0, np.array(shape) - 10)
        occupied[lo[0]:lo[0] + rng.integers(3, 10), lo[1]:lo[1] + rng.integers(3, 10), lo[2]:lo[2] + 6] = True
        _assert_same(cache, occupied, 0.8)
    assert cache.stats.incremental >= 3, cache.stats


def test_cells_that_only_a_removed_interior_cell_was_nearest_are_recomputed():
    """A solid block hollowed out from inside (the map's voxels inside a grown obstacle
    cleared, the growth kept): no removed cell was on the surface, yet the hollow's cells
    are now clear of what is left by up to half its width."""
    occupied = np.zeros((40, 40, 30), dtype=bool)
    occupied[5:35, 5:35, 5:25] = True
    cache = ClearanceCache()
    _assert_same(cache, occupied, 0.8)
    hollowed = occupied.copy()
    hollowed[9:31, 9:31, 9:21] = False
    _assert_same(cache, hollowed, 0.8)
    assert cache.stats.incremental == 1 and cache.clearance(hollowed, RES, 0.8)[20, 20, 15] > 0.3


@pytest.mark.parametrize("seed", range(3))
def test_it_matches_when_growth_comes_and_goes_all_over_the_grid(seed):
    """As plans see it in flight: each update removes a tenth of the cells scattered over
    the grid (growth round what the camera saw again) and grows others."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    shape = (80, 60, 30)
    core = _random_surfaces(rng, shape, n_boxes=20)
    cache = ClearanceCache()
    occupied = core.copy()
    _assert_same(cache, occupied, 0.6)
    for _ in range(4):
        grown = ndimage.binary_dilation(core, iterations=int(rng.integers(1, 4)))
        occupied = core | (grown & (rng.random(shape) < 0.9))
        _assert_same(cache, occupied, 0.6)
    assert cache.stats.incremental >= 2, cache.stats


def test_a_smaller_radius_is_served_from_a_larger_one_with_the_same_cut_off():
    rng = np.random.default_rng(7)
    occupied = _random_surfaces(rng, (50, 40, 20))
    cache = ClearanceCache()
    _assert_same(cache, occupied, 0.8)
    _assert_same(cache, occupied, 0.45)
    assert cache.stats.full == 1 and cache.stats.unchanged == 1
    _assert_same(cache, occupied, 1.0)  # larger than any entry: a new one
    assert cache.stats.full == 2


def test_a_new_geometry_is_a_new_entry():
    rng = np.random.default_rng(3)
    a = _random_surfaces(rng, (40, 40, 20))
    cache = ClearanceCache()
    _assert_same(cache, a, 0.5)
    b = _random_surfaces(rng, (41, 40, 20))
    _assert_same(cache, b, 0.5)
    got = cache.clearance(a, RES, 0.5, origin_m=(1.0, 0.0, 0.0))  # same shape, elsewhere
    np.testing.assert_array_equal(got, clearance_lower_bound(a, RES, max_m=0.5))
    assert cache.stats.full == 3


def test_a_big_change_falls_back_to_a_whole_grid_computation():
    rng = np.random.default_rng(5)
    occupied = _random_surfaces(rng, (60, 60, 20), n_boxes=30)
    cache = ClearanceCache()
    _assert_same(cache, occupied, 0.5)
    _assert_same(cache, np.zeros_like(occupied) | (rng.random(occupied.shape) < 0.001), 0.5)
    assert cache.stats.full == 2 and cache.stats.incremental == 0


def test_the_returned_array_is_the_callers_own():
    occupied = np.zeros((20, 20, 10), dtype=bool)
    occupied[10, 10, 5] = True
    cache = ClearanceCache()
    first = cache.clearance(occupied, RES, 0.5)
    first[:] = 0.0  # `with_walls` lowers it in place
    np.testing.assert_array_equal(cache.clearance(occupied, RES, 0.5), clearance_lower_bound(occupied, RES, max_m=0.5))


def test_a_2d_grid_keeps_its_shape():
    occupied = np.zeros((30, 30), dtype=bool)
    occupied[5:9, 12] = True
    cache = ClearanceCache()
    got = cache.clearance(occupied, RES, 0.4)
    assert got.shape == (30, 30)
    np.testing.assert_array_equal(got, clearance_lower_bound(occupied, RES, max_m=0.4))


def test_it_matches_along_a_mapped_flight():
    """Frames of a real voxel map (clearing, outlier removal): the kept clearance stays
    exact replan after replan, and is updated, not recomputed."""
    from companion.bench_inflation import inflation_run
    from mapping import resolve_world

    r = inflation_run(resolve_world("indoor-simple-3d"), every_m=2.0, radius_m=0.8, seed=0)
    assert r["plans"] >= 5
    assert r["mismatched"] == 0
    assert r["stats"].incremental + r["stats"].unchanged >= r["plans"] - 2, r["stats"]
