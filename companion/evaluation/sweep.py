"""Run sweep cells in parallel worker processes, and keep going when one fails.

Each cell is `python -m companion.evaluation.worker SPEC` in a fresh process under a
timeout; a crash, a hang or unreadable output becomes failure records for that cell's
runs (status "crashed" or "hung"), and the sweep goes on. `workers` processes run at once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed


def cell_timeout_s(spec: dict) -> float:
    per_run = float(spec.get("time_limit_s", 10.0)) * (20 if spec.get("mode") == "unknown" else 1) + 10.0
    return 60.0 + per_run * int(spec["runs"])


def run_cell_process(spec: dict) -> list[dict]:
    """One cell in its own process; failure records if it crashes, hangs or prints garbage."""
    cmd = [sys.executable, "-m", "companion.evaluation.worker", json.dumps(spec)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=cell_timeout_s(spec),
                              env=dict(os.environ, PYTHONWARNINGS="ignore"))
    except subprocess.TimeoutExpired:
        return failed(spec, "hung", f"no answer within {cell_timeout_s(spec):.0f} s")
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
        return failed(spec, "crashed", tail[:200])
    try:
        rows = json.loads(proc.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        return failed(spec, "crashed", "unreadable worker output")
    return rows


def failed(spec: dict, status: str, why: str) -> list[dict]:
    return [dict(world=spec["world"], planner=spec["planner"], mode=spec.get("mode", "known"), run=r,
                 seed=int(spec.get("seed0", 0)) + r, status=status, error=why, plan_time_s=None, plans=0,
                 raw_collided=False, wall_s=None, cpu_s=None, cpu_percent=None, length_m=None,
                 collision_free=None, path=None, peak_rss_mb=None) for r in range(int(spec["runs"]))]


def sweep(specs: list[dict], workers: int = 2, progress: Callable[[int, int, str], None] | None = None,
          executor: str = "local", address: str | None = None) -> list[dict]:
    """Every cell's run records, in the order of `specs`."""
    if executor == "ray":
        return _sweep_ray(specs, address, progress)
    results: dict[int, list[dict]] = {}
    with ThreadPoolExecutor(max_workers=max(workers, 1)) as pool:
        futures = {pool.submit(run_cell_process, spec): i for i, spec in enumerate(specs)}
        for done, future in enumerate(as_completed(futures), start=1):
            i = futures[future]
            results[i] = future.result()
            if progress:
                progress(done, len(specs), f"{specs[i]['world']} {specs[i]['planner']}")
    return [row for i in range(len(specs)) for row in results[i]]


def _sweep_ray(specs: list[dict], address: str | None, progress) -> list[dict]:
    """The same cells as Ray tasks (each still starts its worker process, on whichever node)."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("--executor ray needs Ray: pip install 'ray[default]'") from None
    started_here = not ray.is_initialized()
    if address:  # an existing cluster: its nodes need Trilha installed, as this machine has
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    else:  # a local instance, for one machine (and for the tests)
        ray.init(ignore_reinit_error=True, log_to_driver=False, include_dashboard=False)
    try:
        return _ray_tasks(ray, specs, progress)
    finally:
        if started_here:
            ray.shutdown()


def _ray_tasks(ray, specs: list[dict], progress) -> list[dict]:
    task = ray.remote(num_cpus=1)(run_cell_process)
    pending = {task.remote(spec): i for i, spec in enumerate(specs)}
    results: dict[int, list[dict]] = {}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        i = pending.pop(ready[0])
        results[i] = ray.get(ready[0])
        if progress:
            progress(len(results), len(specs), f"{specs[i]['world']} {specs[i]['planner']}")
    return [row for i in range(len(specs)) for row in results[i]]
