"""The voxel map: states, clearing, outliers, bad input, clouds, and planning on it."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from mapping import (FREE, OCCUPIED, UNKNOWN, Intrinsics, VoxelMap, VoxelMapParams, load_cloud, look_at,
                     parse_world, render_depth, statistical_inliers)

W, H = 160, 120
K = Intrinsics.from_fov(W, H, 90.0)


def box_world(y0: float = 4.6, with_box: bool = True):
    obstacles = [{"type": "box", "min": [8, 0, 0], "max": [8.3, 10, 4]}]
    if with_box:
        obstacles.append({"type": "box", "min": [4.5, y0, 0.5], "max": [5.3, y0 + 0.8, 2.0]})
    return parse_world({
        "format": "trilha-world/1", "name": "wall-and-box", "dims": 3,
        "bounds": {"min": [0, 0, 0], "max": [10, 10, 4]}, "resolution": 0.1, "robot_radius": 0.3,
        "start": [1, 5, 1.5], "goal": [9.5, 5, 1.5], "obstacles": obstacles,
    }, "wall-and-box")


CAMERA = look_at([1.0, 5.0, 1.5], [8.0, 5.0, 1.2])


def new_map(world, **params):
    return VoxelMap(world.bounds_min, world.bounds_max, 0.1, VoxelMapParams(**params) if params else None)


def test_render_depth_is_exact_on_a_wall():
    w = box_world(with_box=False)
    T = look_at([1.0, 5.0, 1.5], [8.0, 5.0, 1.5])
    depth = render_depth(w, K, T, W, H, max_range_m=20.0)
    assert depth[H // 2, W // 2] == pytest.approx(7.0, abs=1e-6)  # the wall's face at x = 8
    assert depth[0, 0] == 0  # over the 4 m wall: nothing within range
    v = (H - 1 - K.cy) / K.fy  # the bottom row looks down at the ground, 1.5 m below
    assert depth[H - 1, W // 2] == pytest.approx(1.5 / v, rel=1e-6)


def test_states_after_one_frame():
    w = box_world()
    vmap = new_map(w)
    depth = render_depth(w, K, CAMERA, W, H, max_range_m=10.0)
    stats = vmap.insert_depth(depth, K, CAMERA, max_range_m=10.0)
    assert stats.hit_voxels_kept > 100 and stats.rays > 100
    probes = np.array([
        [4.55, 5.0, 1.5],   # the box face (x = 4.5) lies in the voxel 4.5..4.6
        [3.0, 5.0, 1.5],    # between camera and box: free
        [6.5, 5.0, 1.2],    # behind the box: shadowed, unknown
        [8.05, 3.0, 1.5],   # the wall's face, beside the box: occupied
        [9.5, 5.0, 1.5],    # behind the wall: unknown
        [20.0, 5.0, 1.5],   # outside the map: unknown
    ])
    assert vmap.state(probes).tolist() == [OCCUPIED, FREE, UNKNOWN, OCCUPIED, UNKNOWN, UNKNOWN]
    grid = vmap.occupied_grid()
    assert grid.occupied.shape == vmap.shape == (100, 100, 40)
    np.testing.assert_allclose(grid.origin_m, [0, 0, 0])
    known = vmap.known_grid()
    assert known.sum() > grid.occupied.sum() > 0


def test_a_box_that_moves_away_is_cleared_within_three_frames():
    before, after = box_world(4.6), box_world(7.6)
    vmap = new_map(before)
    for _ in range(5):
        vmap.insert_depth(render_depth(before, K, CAMERA, W, H, 10.0), K, CAMERA, 10.0)
    grid = vmap.occupied_grid()
    centres = grid.origin_m + (np.argwhere(grid.occupied) + 0.5) * grid.resolution_m
    old = centres[(before.clearance(centres) <= 0.1) & (after.clearance(centres) > 0.3) & (centres[:, 0] < 7.5)]
    assert len(old) > 50
    assert (vmap.state(old) == OCCUPIED).all()
    for frame in range(3):
        vmap.insert_depth(render_depth(after, K, CAMERA, W, H, 10.0), K, CAMERA, 10.0)
    assert not (vmap.state(old) == OCCUPIED).any()
    # and the box is now seen where it went
    assert vmap.state(np.array([[4.55, 8.0, 1.2]]))[0] == OCCUPIED


def test_random_outlier_pixels_do_not_become_obstacles():
    w = box_world()
    rng = np.random.default_rng(3)
    vmap = new_map(w)
    clean = render_depth(w, K, CAMERA, W, H, 10.0)
    outlier_points = []
    for _ in range(4):
        noisy = clean * (1 + 0.01 * rng.standard_normal(clean.shape))
        mask = rng.random(clean.shape) < 0.01
        noisy[mask] = rng.uniform(0.5, 9.0, mask.sum())
        rays = K.rays(W, H)[mask] * noisy[mask][:, None]
        outlier_points.append(rays @ CAMERA[:3, :3].T + CAMERA[:3, 3])
        vmap.insert_depth(noisy.astype(np.float32), K, CAMERA, 10.0)
    pts = np.vstack(outlier_points)
    far_from_solids = pts[(w.clearance(pts) > 0.3) & (pts[:, 2] > 0.3)]
    assert len(far_from_solids) > 100
    occupied_share = (vmap.state(far_from_solids) == OCCUPIED).mean()
    assert occupied_share < 0.05


def test_lone_false_returns_beyond_range_do_not_clear_through_a_wall():
    """A speckle return beyond range (a depth camera's outlier) must not clear a ray to the
    range limit through the wall in front of it: the space behind stays unknown."""
    w = box_world(with_box=False)
    camera = look_at([5.0, 5.0, 1.5], [8.0, 5.0, 1.5])  # 3 m from the wall's face
    depth = render_depth(w, K, camera, W, H, 10.0).astype(np.float32)
    rng = np.random.default_rng(3)
    vmap = new_map(w)
    for _ in range(20):
        frame = depth.copy()
        rows, cols = rng.integers(20, H - 20, 300), rng.integers(20, W - 20, 300)
        frame[rows, cols] = rng.uniform(6.0, 7.5, 300)  # beyond the 5 m range, behind the wall
        stats = vmap.insert_depth(frame, K, camera, max_range_m=5.0)
    assert stats.dropped_speckle > 100  # the outliers, beyond range as they are, were speckle
    behind = np.array([[x, y, z] for x in (8.6, 9.0, 9.5) for y in np.linspace(3.5, 6.5, 7) for z in (1.0, 1.5, 2.0)])
    assert (vmap.state(behind) == UNKNOWN).all()
    face = np.array([[8.05, y, z] for y in np.linspace(3.5, 6.5, 7) for z in (1.0, 1.5, 2.0)])
    assert (vmap.state(face) == OCCUPIED).all()


def test_insert_points_hits_clears_and_counts():
    w = box_world(with_box=False)
    vmap = new_map(w)
    origin = np.array([1.0, 5.0, 1.5])
    ys, zs = np.meshgrid(np.linspace(3, 7, 60), np.linspace(0.5, 3, 40))
    wall = np.column_stack([np.full(ys.size, 8.02), ys.ravel(), zs.ravel()])
    extra = np.array([[np.nan, 1, 1], [30.0, 5.0, 1.5], [5.0, 5.0, 1.5]])
    stats = vmap.insert_points(np.vstack([wall, extra]), origin, max_range_m=6.0)
    assert stats.non_finite == 1
    assert stats.beyond_range == len(wall) + 1  # the wall is 7 m away, the 30 m point too
    assert vmap.state([[5.0, 5.0, 1.5]])[0] == OCCUPIED  # the one return in range
    assert vmap.state([[3.0, 5.0, 1.5]])[0] == FREE      # on the way to it
    assert vmap.state([[6.9, 5.0, 1.5]])[0] == FREE      # cleared up to the 6 m range limit
    stats = vmap.insert_points(wall, origin)
    assert stats.outside_bounds == 0 and vmap.state([[8.05, 5.0, 1.5]])[0] == OCCUPIED
    stats = vmap.insert_points(np.array([[12.0, 5.0, 1.5]]), origin)
    assert stats.outside_bounds == 1


def _snapshot(vmap):
    return vmap._logodds.copy(), vmap._stamp.copy()


@pytest.mark.parametrize(
    "call,words",
    [
        (lambda m, d: m.insert_depth(d[0], K, CAMERA), "(H, W)"),
        (lambda m, d: m.insert_depth(d.astype(np.int32), K, CAMERA), "floats"),
        (lambda m, d: m.insert_depth(np.full_like(d, np.inf), K, CAMERA), "+inf"),
        (lambda m, d: m.insert_depth(d, (0, 100, 80, 60), CAMERA), "focal lengths must be positive"),
        (lambda m, d: m.insert_depth(d, (100, 100, np.nan, 60), CAMERA), "finite"),
        (lambda m, d: m.insert_depth(d, (100, 100), CAMERA), "(fx, fy, cx, cy)"),
        (lambda m, d: m.insert_depth(d, K, CAMERA[:3]), "4x4"),
        (lambda m, d: m.insert_depth(d, K, np.diag([2.0, 1, 1, 1])), "not a rotation"),
        (lambda m, d: m.insert_depth(d, K, np.where(np.eye(4) > 0, np.nan, 0)), "non-finite"),
        (lambda m, d: m.insert_depth(d, K, CAMERA, max_range_m=-1), "max_range_m"),
        (lambda m, d: m.insert_points(np.zeros((5, 2)), [1, 1, 1]), "(N, 3)"),
        (lambda m, d: m.insert_points(np.zeros((5, 3)), [1, np.nan, 1]), "origin_world"),
        (lambda m, d: m.state(np.zeros((3, 2))), "(N, 3)"),
    ],
)
def test_bad_input_is_refused_and_leaves_the_map_intact(call, words):
    w = box_world()
    vmap = new_map(w)
    depth = render_depth(w, K, CAMERA, W, H, 10.0).astype(np.float32)
    vmap.insert_depth(depth, K, CAMERA)
    before = _snapshot(vmap)
    with pytest.raises(ValueError) as info:
        call(vmap, depth)
    assert words in str(info.value)
    after = _snapshot(vmap)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)


def test_nan_and_zero_depth_mean_no_return():
    w = box_world()
    vmap = new_map(w)
    depth = render_depth(w, K, CAMERA, W, H, 10.0).astype(np.float32)
    depth[:, : W // 2] = np.nan
    depth[: H // 2, :] = 0
    expected = int((~(depth > 0)).sum())  # the ones set here, and the sky over the wall
    assert expected > W * H // 2
    stats = vmap.insert_depth(depth, K, CAMERA)
    assert stats.no_return == expected
    assert stats.hit_voxels_kept > 0


def test_bad_map_settings():
    with pytest.raises(ValueError, match="below bounds_max"):
        VoxelMap([0, 0, 0], [0, 1, 1], 0.1)
    with pytest.raises(ValueError, match="resolution_m"):
        VoxelMap([0, 0, 0], [1, 1, 1], 0)
    with pytest.raises(ValueError, match="prob"):
        VoxelMapParams(prob_hit=0.3)


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_load_recorded_clouds(tmp_path, suffix):
    pts = np.random.default_rng(0).random((500, 3)) * 5
    path = tmp_path / f"cloud{suffix}"
    assert o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    np.testing.assert_allclose(load_cloud(path), pts, atol=1e-5)
    bad = tmp_path / f"bad{suffix}"
    bad.write_text("not a cloud")
    with pytest.raises(ValueError, match="no points could be read"):
        load_cloud(bad)
    with pytest.raises(ValueError, match="no such file"):
        load_cloud(tmp_path / f"absent{suffix}")
    with pytest.raises(ValueError, match=".pcd or .ply"):
        load_cloud(tmp_path / "cloud.xyz")


def test_plan_around_what_the_map_has_seen():
    from companion.planning import problem_from_grid
    from planners import create

    w = box_world()
    vmap = new_map(w)
    for yaw_target in ([8, 5, 1.2], [8, 3, 1.2], [8, 7, 1.2]):
        T = look_at([1.0, 5.0, 1.5], yaw_target)
        vmap.insert_depth(render_depth(w, K, T, W, H, 10.0), K, T, 10.0)
    problem = problem_from_grid(vmap.occupied_grid(), [1.0, 5.0, 1.5], [7.0, 5.0, 1.5], w.robot_radius_m)
    result = create("astar").plan(problem)
    dense = np.vstack([np.linspace(a, b, 50) for a, b in zip(result.path[:-1], result.path[1:])])
    # Unknown space counts as free (the box's unseen sides and back), but the face the
    # camera saw (x = 4.5, y 4.6..5.4, z 0.5..2) is not crossed: the path goes round it.
    crossing = dense[np.argmin(np.abs(dense[:, 0] - 4.5))]
    assert abs(crossing[1] - 5.0) > 0.4 + w.robot_radius_m or crossing[2] > 2.0 + w.robot_radius_m
    assert (vmap.state(dense) != 1).all()


def test_the_outlier_filter_is_pluggable_and_the_default_is_open3d():
    """The companion runs the filter elsewhere; whatever runs it decides which hit voxels stay."""
    w = box_world(with_box=False)
    depth = render_depth(w, K, CAMERA, W, H)
    seen = []

    def keep_none(points, neighbors, std_ratio):
        seen.append((len(points), neighbors, std_ratio))
        return np.zeros(0, dtype=np.int64)

    blind = VoxelMap(w.bounds_min, w.bounds_max, 0.1, outlier_filter=keep_none)
    stats = blind.insert_depth(depth, K, CAMERA)
    assert seen and seen[0][0] == stats.hit_voxels_in and seen[0][1:] == (6, 3.0)
    assert stats.hit_voxels_kept == 0 and not blind.occupied_grid().occupied.any()

    normal = new_map(w)
    normal.insert_depth(depth, K, CAMERA)
    assert normal.state([[8.05, 5.0, 1.2]])[0] == OCCUPIED
    rng = np.random.default_rng(1)
    cloud = np.vstack([rng.normal(0, 0.05, (500, 3)), [[3.0, 3.0, 3.0]]])
    kept = statistical_inliers(cloud, 6, 3.0)
    assert kept.dtype == np.int64 and 500 not in kept and len(kept) > 450


def test_last_hit_frames_record_returns_only():
    vmap = VoxelMap([0, 0, 0], [4, 2, 2], 0.1)
    vmap.add_prior([[3.05, 0.55, 1.05]])
    patch = np.stack(np.meshgrid(np.arange(2.0, 2.09, 0.02), np.arange(0.8, 1.21, 0.05), np.arange(0.8, 1.21, 0.05),
                                 indexing="ij"), axis=-1).reshape(-1, 3)
    vmap.insert_points(patch, [0.5, 1.0, 1.0])  # frame 1: a surface at x = 2
    vmap.insert_points(patch + [1.0, 0.0, 0.0], [0.5, 1.0, 1.0])  # frame 2: it is gone; one at x = 3 instead
    last = vmap.last_hit_frames()
    assert vmap.frames_integrated == 2
    assert last[20, 10, 10] == 1  # returned in frame 1 only (frame 2's rays pass through it)
    assert last[30, 10, 10] == 2
    assert last[30, 5, 10] == 0  # the prior map's voxel: no return from the camera
    assert last[10, 10, 10] == 0  # free space
    with pytest.raises(ValueError):
        last[0, 0, 0] = 1  # read-only: the map owns it
