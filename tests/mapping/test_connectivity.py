"""Connected free space: one answer for world generation and a flight's planning."""

import numpy as np

from mapping.connectivity import joined, nearest_free_cell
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
