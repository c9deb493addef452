"""`trilha map` as a user runs it."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from tests.companion.test_plan_cli import trilha


def test_map_a_recorded_cloud(tmp_path):
    ys, zs = np.meshgrid(np.linspace(-2, 2, 80), np.linspace(0, 2, 40))
    wall = np.column_stack([np.full(ys.size, 5.0), ys.ravel(), zs.ravel()])
    cloud = tmp_path / "wall.ply"
    o3d.io.write_point_cloud(str(cloud), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(wall)))
    png = tmp_path / "map.png"
    out = trilha("map", "cloud", str(cloud), "--origin", "0,0,1", "--png", str(png))
    assert out.returncode == 0, out.stderr
    assert "3200 points" in out.stdout and "occupied" in out.stdout
    assert png.stat().st_size > 5000


def test_map_cloud_bad_input(tmp_path):
    out = trilha("map", "cloud", str(tmp_path / "absent.ply"), "--origin", "0,0,1")
    assert out.returncode == 2 and "no such file" in out.stderr and "Traceback" not in out.stderr
    out = trilha("map", "cloud", str(tmp_path / "absent.ply"), "--origin", "0,0")
    assert out.returncode == 2 and "--origin expects 3" in out.stderr


def test_map_a_simulated_flight(tmp_path):
    png = tmp_path / "fly.png"
    out = trilha("map", "fly", "--world", "indoor-simple-3d", "--spacing", "2.0", "--png", str(png))
    assert out.returncode == 0, out.stderr
    assert "occupied voxels" in out.stdout and png.exists()
