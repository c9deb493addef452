"""Scan-to-map alignment: how far a depth frame, placed by the vehicle's estimated pose, is off
the map that earlier frames built (pure).

An autopilot's position estimate wanders under the vehicle: PX4 SIH's moved 0.33 m (median)
and 0.77 m (p95) against the truth within 5 s of flight, measured. The camera sees from where
the vehicle really is, so every frame placed by the estimate lands that much off the frames
before it, and the map smears while the vehicle is placed wrongly in it: walls it saw a few
seconds ago are where it was, not where they are. Aligning each frame to the map measures
that wander, and the companion then keeps the map and the vehicle in one frame.

Translation only, point-to-plane, solved per direction: a scene pins down only the directions
its surfaces face (a single wall fixes one, a floor and a wall two), and a direction the scene
does not constrain is left alone rather than guessed. Written here because Open3D's ICP
(`registration_icp`) solves all six degrees of freedom and slides along such directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mapping.depth import Intrinsics


@dataclass(frozen=True)
class Alignment:
    shift_m: np.ndarray  # add to the frame's points to lay them on the map (world frame)
    matched: int  # frame points with a map voxel within the match distance, at the end
    matched_share: float  # ... of the frame's points
    residual_m: float  # RMS point-to-plane distance of the matched points, after the shift
    constrained_axes: np.ndarray  # (k, 3) unit directions the scene pins down; the shift lies in their span


def frame_points_and_normals(depth_m: np.ndarray, intrinsics, T_world_camera: np.ndarray, stride: int = 4,
                             max_range_m: float = 8.0, neighbour_px: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World points of every `stride`-th pixel of a depth image, with their surface normals
    from the pixels `neighbour_px` away (default `stride`; the image is organised: no
    neighbour search needed).
    Pixels at a depth edge (neighbours more than 10% of the depth apart) are left out; near
    neighbours keep the ground seen at a grazing angle from a low vehicle, whose depth grows
    fast from row to row (with 6 px, nothing beyond 1.1 m of it was left at 0.4 m up)."""
    K = Intrinsics.parse(intrinsics)
    depth = np.asarray(depth_m, dtype=float)
    h, w = depth.shape
    rays = K.rays(w, h)
    z = np.where(np.isfinite(depth) & (depth > 0) & (depth <= max_range_m), depth, np.nan)
    pts = rays * z[..., None]  # camera frame, NaN where there is no return
    s = stride if neighbour_px is None else max(1, min(neighbour_px, stride))
    vs, us = np.arange(stride, h - s, stride), np.arange(stride, w - s, stride)
    if not len(vs) or not len(us):
        return np.zeros((0, 3)), np.zeros((0, 3))
    c = pts[vs][:, us]
    right, left = pts[vs][:, us + s], pts[vs][:, us - s]
    down, up = pts[vs + s][:, us], pts[vs - s][:, us]
    n = np.cross(right - left, down - up)
    norm = np.linalg.norm(n, axis=-1)
    zc = c[..., 2]
    # NaN where a neighbour has no return: those pixels are left out with the edges.
    spread = np.max(np.abs(np.stack([right, left, down, up])[..., 2] - zc[None]), axis=0)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(norm) & (norm > 1e-12) & np.isfinite(spread) & (spread <= 0.1 * zc)
    c, n = c[ok], n[ok] / norm[ok][:, None]
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    return c @ R.T + o, n @ R.T


MIN_MATCHES = 20


def _matches(pts, nrm, shift, centres, tree, max_match_m: float, ground_z_m: float | None):
    """Per matched point: its normal and its point-to-plane residual, against the nearest
    voxel centre within `max_match_m`, or the ground plane where that is nearer (points on
    a level surface only)."""
    moved = pts + shift
    if tree is not None:
        d, idx = tree.query(moved, distance_upper_bound=max_match_m)
    else:
        d, idx = np.full(len(pts), np.inf), np.zeros(len(pts), dtype=int)
    on_voxel = np.isfinite(d)
    n = nrm.copy()
    r = np.zeros(len(pts))
    r[on_voxel] = np.einsum("ij,ij->i", nrm[on_voxel], centres[idx[on_voxel]] - moved[on_voxel])
    on_ground = np.zeros(len(pts), dtype=bool)
    if ground_z_m is not None:
        height = np.abs(moved[:, 2] - ground_z_m)
        on_ground = (np.abs(nrm[:, 2]) >= 0.9) & (height <= max_match_m) & (~on_voxel | (height < d))
        n[on_ground] = (0.0, 0.0, 1.0)
        r[on_ground] = ground_z_m - moved[on_ground, 2]
    ok = on_voxel | on_ground
    return n[ok], r[ok], ok


def align_translation(points_m: np.ndarray, normals: np.ndarray, map_centres_m: np.ndarray,
                      max_match_m: float = 0.3, iterations: int = 6, min_axis_share: float = 0.05,
                      ground_z_m: float | None = None, free_axes=(True, True, True)) -> Alignment | None:
    """The translation that lays `points_m` (with their unit `normals`) onto the voxel centres
    `map_centres_m` (and onto the ground plane z = `ground_z_m`, if given: the world's ground
    is known, and a map keeps no voxels below its floor), by point-to-plane least squares over
    nearest neighbours within `max_match_m`, along only the directions the normals constrain
    (an eigen-direction of sum(n n^T) holding at least `min_axis_share` of the matched
    points' weight), and only along the world axes `free_axes` lets move (the others stay 0).
    None when too little matches."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=float).reshape(-1, 3)
    centres = np.asarray(map_centres_m, dtype=float).reshape(-1, 3)
    if not len(pts) or (not len(centres) and ground_z_m is None):
        return None
    tree = cKDTree(centres) if len(centres) else None
    free = np.asarray(free_axes, dtype=float)
    shift = np.zeros(3)
    axes = np.zeros((0, 3))
    for _ in range(iterations):
        n, r, ok = _matches(pts, nrm, shift, centres, tree, max_match_m, ground_z_m)
        if ok.sum() < MIN_MATCHES:
            return None
        J = n * free  # how a shift along each free axis moves each point-to-plane residual
        A = J.T @ J
        b = J.T @ r
        eigval, eigvec = np.linalg.eigh(A)
        keep = eigval >= min_axis_share * len(n)
        axes = eigvec[:, keep].T
        step = sum(eigvec[:, i] * (eigvec[:, i] @ b) / eigval[i] for i in np.flatnonzero(keep)) if keep.any() \
            else np.zeros(3)
        shift = shift + step
        if float(np.linalg.norm(step)) < 1e-3:
            break
    n, r, ok = _matches(pts, nrm, shift, centres, tree, max_match_m, ground_z_m)
    if ok.sum() < MIN_MATCHES:
        return None
    return Alignment(shift, int(ok.sum()), float(ok.mean()), float(np.sqrt(np.mean(r * r))), axes)


@dataclass(frozen=True)
class GroundFit:
    shift_z_m: float  # add to the frame's heights to lay its ground on the known ground plane
    points: int  # frame points taken as ground
    spread_m: float  # RMS of their heights about the fitted plane, after the shift


def ground_height_shift(points_m: np.ndarray, normals: np.ndarray, ground_z_m: float, window_m: float = 1.0,
                        bin_m: float = 0.05, min_points: int = 30) -> GroundFit | None:
    """How far up or down a frame must move for its ground to lie on the known ground plane
    z = `ground_z_m`: from its level points (normals within 25 deg of vertical) within
    `window_m` of that plane, the lowest dense layer of heights (a histogram bin holding at
    least a third of the densest one's points: nothing level lies below the ground, while a
    box top or a step above it may hold more of the view), refined by the mean of the
    heights near it.

    Why not the voxel map: a frame laid onto floor voxels that an earlier, wandered estimate
    put there keeps that error for good (replayed: 0.7 m of height error took 10 s to leave);
    the ground itself does not move. None when the frame sees too little of it."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=float).reshape(-1, 3)
    if not len(pts):
        return None
    dz = ground_z_m - pts[:, 2]
    level = (np.abs(nrm[:, 2]) >= 0.9) & (np.abs(dz) <= window_m)
    if level.sum() < min_points:
        return None
    d = dz[level]
    edges = np.arange(-window_m, window_m + bin_m, bin_m)
    counts, edges = np.histogram(d, bins=edges)
    dense = np.flatnonzero(counts >= max(min_points, counts.max() / 3))
    if not len(dense):
        return None
    peak = int(dense[-1])  # the largest dz: the lowest layer
    centre = 0.5 * (edges[peak] + edges[peak + 1])
    near = d[np.abs(d - centre) <= 2 * bin_m]
    if len(near) < min_points:
        return None
    shift = float(np.mean(near))
    return GroundFit(shift, int(len(near)), float(np.sqrt(np.mean((near - shift) ** 2))))
