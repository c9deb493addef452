"""Replay a flight's truth track through the map and the estimate-drift correction, open loop.

A follower or SITL report judged at the truth (`truth_track`: truth and estimate, 10-25 Hz)
gives where the vehicle was and what its estimate said. Depth frames are rendered at the
truth and placed by the estimate, as in flight, then integrated with each `DriftConfig`
variant given (or without the correction). What it prints is the map-frame error: where the
map's frame has the vehicle, less the truth, its spread per axis and its change over 5 s
(p95), which is what turns into lost clearance between seeing a wall and passing it.

Usage: .venv/bin/python scripts/drift_replay.py REPORT-referee.json WORLD [--seconds S]
       [--variant NAME=JSON ...]   (e.g. --variant xyz='{"axes": "xyz"}'; "none" = no correction)
       [--exact]   (the estimate set to the truth: what a correction takes is then all false)
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from companion.drift import DriftConfig, EstimateDrift
from mapping.resolve import resolve_world
from mapping.voxel_map import VoxelMap
from sitl.camera import DepthCamera
from sitl.truth import capture_at_estimate
from sitl.vehicle import VehicleState

RATE_HZ = 15.0


def replay(report: dict, world, config: DriftConfig | None, seconds: float | None = None) -> dict:
    track = np.array(report["truth_track"], dtype=float)
    t, truth_xyz, estimate_xyz, truth_v = track[:, 0], track[:, 1:4], track[:, 4:7], track[:, 7:10]
    camera = DepthCamera(world, rng=np.random.default_rng(0))
    vmap = VoxelMap(world.bounds_min, world.bounds_max, 0.1)
    drift = EstimateDrift(config or DriftConfig())
    yaw, rows = 0.0, []
    end = t[-1] if seconds is None else min(t[-1], t[0] + seconds)
    for ft in np.arange(t[0], end, 1.0 / RATE_HZ):
        i = min(int(np.searchsorted(t, ft)), len(t) - 1)
        p = np.array([np.interp(ft, t, truth_xyz[:, k]) for k in range(3)])
        e = np.array([np.interp(ft, t, estimate_xyz[:, k]) for k in range(3)]) - p
        if np.hypot(*truth_v[i, :2]) > 0.3:  # the track has no attitude: face where it flies
            yaw = float(np.arctan2(truth_v[i, 1], truth_v[i, 0]))
        if p[2] < 0.3:
            continue  # on the ground
        truth = VehicleState(position_m=p, yaw_rad=yaw, on_ground=False)
        estimate = VehicleState(position_m=p + e, yaw_rad=yaw, on_ground=False)
        frame, _ = capture_at_estimate(camera, truth, estimate, ft)
        if config is None:
            frame = drift.in_map(frame)
        else:
            frame = drift.placed(frame, vmap, ground_z_m=float(world.bounds_min[2]))
        vmap.insert_depth(frame.depth_m, frame.intrinsics, frame.T_world_camera, frame.max_range_m)
        rows.append(e + drift.offset_m)
    err = np.array(rows)
    k = int(5 * RATE_HZ)
    change = err[k:] - err[:-k]
    return {"std_m": err.std(axis=0).round(3).tolist(),
            "change_5s_p95_m": round(float(np.percentile(np.linalg.norm(change, axis=1), 95)), 3),
            "z_change_5s_p95_m": round(float(np.percentile(np.abs(change[:, 2]), 95)), 3),
            "xy_change_5s_p95_m": round(float(np.percentile(np.linalg.norm(change[:, :2], axis=1), 95)), 3),
            "drift": drift.summary() if config is not None else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report")
    ap.add_argument("world")
    ap.add_argument("--seconds", type=float, default=None)
    ap.add_argument("--exact", action="store_true",
                    help="replay with the estimate set to the truth: any offset taken is a false correction")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=JSON")
    args = ap.parse_args()
    report = json.load(open(args.report))
    if args.exact:
        track = np.array(report["truth_track"], dtype=float)
        track[:, 4:7] = track[:, 1:4]
        report = dict(report, truth_track=track.tolist())
    world = resolve_world(args.world)
    variants = {"none": None, "default": {}}
    for item in args.variant:
        name, _, text = item.partition("=")
        variants[name] = json.loads(text) if text else {}
    for name, overrides in variants.items():
        config = None if overrides is None else replace(DriftConfig(), **overrides)
        print(name, json.dumps(replay(report, world, config, args.seconds)), flush=True)


if __name__ == "__main__":
    main()
