"""Shared fixtures: the built-in worlds and their planning problems, built once per session."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_SCENARIOS = REPO.parent / "shared" / "scenarios"


@lru_cache(maxsize=None)
def world(name: str):
    from mapping import resolve_world

    return resolve_world(name)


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
