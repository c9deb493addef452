"""Connected free space: one answer for world generation and a flight's planning."""

import numpy as np
import pytest

from mapping.connectivity import descent, joined, nearest_free_cell, steps_from
from mapping.raster import OccupancyGrid, free_at_radii, inflate


def _two_rooms(door: bool) -> np.ndarray:
    free = np.ones((9, 9, 3), dtype=bool)
    free[4, :, :] = False  # a wall across x = 4
    free[4, 4, 1] = door
    return free


def test_a_wall_with_a_door_joins_the_rooms_and_one_without_does_not():
    assert joined(_two_rooms(door=True), (0, 0, 1), (8, 8, 1), diagonal=False)
    assert not joined(_two_rooms(door=False), (0, 0, 1), (8, 8, 1), diagonal=True)


def test_diagonal_squeezes_count_only_when_asked():
    free = np.zeros((3, 3), dtype=bool)
    free[0, 0] = free[1, 1] = free[2, 2] = True
    assert joined(free, (0, 0), (2, 2), diagonal=True)
    assert not joined(free, (0, 0), (2, 2), diagonal=False)


def test_a_covered_start_steps_to_its_nearest_free_cell_within_reach_only():
    free = np.ones((10, 10), dtype=bool)
    free[:4, :4] = False
    assert nearest_free_cell(free, (1, 1), 2) is None
    assert nearest_free_cell(free, (1, 1), 3) in {(1, 4), (4, 1)}
    assert not joined(free, (1, 1), (9, 9))
    assert joined(free, (1, 1), (9, 9), snap_a_cells=3)
    assert not joined(free, (9, 9), (1, 1), snap_a_cells=3)  # the goal never steps


def test_free_at_radii_matches_inflating_at_each_radius():
    rng = np.random.default_rng(1)
    occupied = rng.random((30, 20, 10)) < 0.02
    grid = OccupancyGrid(occupied, np.zeros(3), 0.1)
    radii = [0.35, 0.2, 0.5]
    for radius, free in zip(radii, free_at_radii(grid, radii)):
        assert np.array_equal(free, ~inflate(grid, radius).occupied)


@pytest.mark.parametrize("seed", range(3))
def test_joined_agrees_with_labelling_the_components(seed):
    """The greedy search answers as connected-component labelling does, over face and over
    all neighbours, in 3D and 2D, joined or not."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    answers = set()
    for trial in range(60):
        shape = (30, 24, 12) if trial % 3 else (40, 30)
        free = rng.random(shape) > rng.uniform(0.2, 0.6)
        cells = np.argwhere(free)
        a, b = (tuple(int(i) for i in cells[rng.integers(len(cells))]) for _ in range(2))
        for diagonal in (False, True):
            structure = np.ones((3,) * free.ndim, dtype=bool) if diagonal else \
                ndimage.generate_binary_structure(free.ndim, 1)
            labels, _ = ndimage.label(free, structure=structure)
            want = bool(labels[a] == labels[b])
            assert joined(free, a, b, diagonal=diagonal) == want, (trial, diagonal)
            answers.add(want)
    assert answers == {True, False}  # both kinds of answer were asked for


def test_steps_from_count_breadth_first_and_descent_walks_back_to_the_source():
    free = np.ones((12, 8, 1), dtype=bool)
    free[5, :7, 0] = False  # a wall with a gap at its far end (y = 7)
    steps = steps_from(free, (1, 1, 0))
    assert steps[1, 1, 0] == 0 and steps[5, 3, 0] == -1
    assert steps[5, 7, 0] == 6  # (1,1) to (5,7): six diagonal-or-straight steps
    way = descent(steps, (9, 1, 0), max_cells=100)
    assert tuple(way[0]) == (9, 1, 0) and tuple(way[-1]) == (1, 1, 0)
    assert len(way) == steps[9, 1, 0] + 1
    assert all(free[tuple(c)] for c in way) and any(tuple(c) == (5, 7, 0) for c in way)  # through the gap
    assert (np.abs(np.diff(way, axis=0)).max(axis=1) == 1).all()
    assert (steps_from(free, (5, 0, 0)) == -1).all()  # from a blocked cell: nothing reached


def test_the_widest_search_answers_every_rung_as_one_search_per_rung_does():
    """`widest_joined` over a ladder's levels gives the highest rung at which `joined` (face
    neighbours, the start snapped within a cube, the goal within a ball) finds a way."""
    from mapping.connectivity import nearest_free_cell, widest_joined
    from mapping.raster import OccupancyGrid, free_at_radii, free_levels

    rng = np.random.default_rng(0)
    seen = set()
    for trial in range(120):
        shape = (40, 30, 12)
        occupied = np.zeros(shape, dtype=bool)
        for _ in range(rng.integers(5, 40)):
            lo = rng.integers(0, np.array(shape) - 2)
            hi = np.minimum(lo + rng.integers(1, 10, size=3), shape)
            occupied[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
        grid = OccupancyGrid(occupied, np.zeros(3), 0.1)
        radii = [0.3, 0.1, 0.2]  # (in any order)
        frees = free_at_radii(grid, sorted(radii))
        candidates = np.argwhere(frees[0] | (rng.random(shape) < 0.02))
        a, b = (tuple(candidates[rng.integers(len(candidates))]) for _ in range(2))
        snap, ball = (0, 0) if trial % 2 else (2, 1)
        rung_by_rung = 0
        for k, free in enumerate(frees):
            end = nearest_free_cell(free, b, ball, ball=True)
            if end is not None and joined(free, a, end, diagonal=False, snap_a_cells=snap):
                rung_by_rung = k + 1
        widest = widest_joined(free_levels(grid, radii), a, b, snap_a_cells=snap, b_ball_cells=ball)
        assert widest == rung_by_rung, (trial, a, b)
        seen.add(widest)
    assert seen == {0, 1, 2, 3}, "every answer came up"


def test_a_slot_that_only_the_smaller_robots_pass_is_their_level():
    from mapping.connectivity import widest_joined
    from mapping.raster import OccupancyGrid, free_levels

    occupied = np.zeros((40, 20, 20), dtype=bool)
    occupied[20, :, :] = True
    occupied[20, 6:14, 6:14] = False  # a 0.8 m square hole: 0.3 m clear at its middle (a cell's lower bound)
    levels = free_levels(OccupancyGrid(occupied, np.zeros(3), 0.1), [0.05, 0.2, 0.35], walls=False)
    assert widest_joined(levels, (5, 10, 10), (35, 10, 10)) == 2
    assert widest_joined(levels, (5, 10, 10), (10, 10, 10)) == 3  # on this side, every rung
    occupied[20, 6:14, 6:14] = True
    levels = free_levels(OccupancyGrid(occupied, np.zeros(3), 0.1), [0.05, 0.2, 0.35], walls=False)
    assert widest_joined(levels, (5, 10, 10), (35, 10, 10)) == 0
