"""One sweep cell (a world x a planner, N seeded runs) in its own process.

`python -m companion.evaluation.worker SPEC_JSON` prints one JSON list of run records.
The sweep starts one such process per cell, so a crash or a hang in a planner is that
cell's failure, not the sweep's, and each cell's peak memory is its own.
"""

from __future__ import annotations

import json
import resource
import sys
import time

import numpy as np


def densify(path: np.ndarray, step_m: float) -> np.ndarray:
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step_m)), 1)
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.vstack(out)


def collision_free(world, path: np.ndarray) -> bool:
    """The independent check: every point of the path (every 2 cm) farther than the robot
    radius from the world's real obstacle geometry, and inside its bounds."""
    dense = densify(np.asarray(path, dtype=float), 0.02)
    return bool(world.in_bounds(dense).all() and (world.clearance(dense) > world.robot_radius_m).all())


def run_cell(spec: dict) -> list[dict]:
    import psutil

    from companion.evaluation.unknown import fly_unknown
    from companion.planning import problem_from_world
    from mapping import resolve_world
    from planners import PlanningError, create

    world = resolve_world(spec["world"])
    planner, params = spec["planner"], spec.get("params", {})
    unknown = spec.get("mode", "known") == "unknown"
    limit, risk = float(spec.get("time_limit_s", 10.0)), float(spec.get("risk_zone_m", 0.0))
    try:  # load compiled kernels before anything is timed
        create(planner, **params).plan(problem_from_world(world, seed=10_000, time_limit_s=limit, risk_zone_m=risk))
    except PlanningError:
        pass
    process = psutil.Process()
    rows = []
    for run in range(int(spec["runs"])):
        seed = int(spec.get("seed0", 0)) + run
        process.cpu_percent(None)
        cpu0, t0 = time.process_time(), time.perf_counter()
        row = dict(world=world.name, planner=planner, mode="unknown" if unknown else "known", run=run, seed=seed)
        path = None
        try:
            if unknown:
                result = fly_unknown(world, planner, seed=seed, time_limit_s=limit, risk_zone_m=risk,
                                     planner_params=params)
                row.update(status=result.status, plan_time_s=result.plan_time_s, plans=result.plans,
                           raw_collided=result.raw_collided)
                path = result.flown_m if result.status == "ok" else None
            else:
                problem = problem_from_world(world, seed=seed, time_limit_s=limit, risk_zone_m=risk)
                result = create(planner, **params).plan(problem)
                row.update(status="ok", plan_time_s=result.plan_time_s, plans=1,
                           raw_collided=bool(result.info.get("raw_optimum_collided", False)))
                path = result.path
        except PlanningError as exc:
            row.update(status=exc.status.value, plan_time_s=time.perf_counter() - t0, plans=1,
                       raw_collided=exc.raw_collided, error=str(exc)[:200])
        row.update(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - cpu0,
                   cpu_percent=process.cpu_percent(None))
        if path is not None:
            row.update(length_m=float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()),
                       collision_free=collision_free(world, path), path=np.round(path, 3).tolist())
        else:
            row.update(length_m=None, collision_free=None, path=None)
        rows.append(row)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    for row in rows:
        row["peak_rss_mb"] = round(peak, 1)
    return rows


def main(argv: list[str]) -> int:
    spec = json.loads(argv[0])
    print(json.dumps(run_cell(spec)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
