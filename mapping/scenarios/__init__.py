"""The shared scenario worlds, shipped with the package so `--world NAME` works anywhere."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def names() -> list[str]:
    """Names of the built-in worlds, sorted."""
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".json"))


def path_of(name: str) -> Path:
    """Path of the built-in world called `name` (with or without `.json`)."""
    stem = name[:-5] if name.endswith(".json") else name
    candidate = resources.files(__name__) / f"{stem}.json"
    if not candidate.is_file():
        raise KeyError(f"no built-in world {name!r}; built-in worlds: {', '.join(names())}")
    return Path(str(candidate))
