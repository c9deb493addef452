"""Find a world by file path or by built-in name."""

from __future__ import annotations

from pathlib import Path

from mapping import scenarios
from mapping.world import World, WorldError, load_world


def resolve_world(spec: str) -> World:
    """Load `spec` as a file if it exists (or looks like a path), else as a built-in world name."""
    path = Path(spec)
    if path.exists() or spec.endswith(".json") and ("/" in spec or "\\" in spec):
        return load_world(path)
    try:
        return load_world(scenarios.path_of(spec))
    except KeyError as exc:
        raise WorldError(spec, "", f"is neither a file nor a built-in world ({exc.args[0].split('; ', 1)[1]})") from None
