"""Shared fixtures: the built-in worlds and their planning problems, built once per session."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_SCENARIOS = REPO.parent / "shared" / "scenarios"


def scenario_names() -> list[str]:
    """The worlds to test on: ../shared/scenarios when it is beside the checkout (it may hold
    worlds the package does not ship), else the built-in copies."""
    from mapping import scenarios

    if SHARED_SCENARIOS.is_dir():
        return sorted(p.stem for p in SHARED_SCENARIOS.glob("*.json"))
    return scenarios.names()


@lru_cache(maxsize=None)
def world(name: str):
    from mapping import load_world, resolve_world

    shared = SHARED_SCENARIOS / f"{name}.json"
    return load_world(shared) if shared.is_file() else resolve_world(name)


@lru_cache(maxsize=None)
def problem(name: str, seed: int = 0, time_limit_s: float = 20.0, risk_zone_m: float = 0.0):
    from companion.planning import problem_from_world

    return problem_from_world(world(name), seed=seed, time_limit_s=time_limit_s, risk_zone_m=risk_zone_m)


@pytest.fixture
def tmp_world(tmp_path):
    """Write a world dict to a file and return its path."""
    import json

    def write(data, name="w.json"):
        path = tmp_path / name
        path.write_text(json.dumps(data) if not isinstance(data, str) else data)
        return path

    return write
