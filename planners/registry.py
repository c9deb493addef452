"""One registry of planners by name: `available()`, `create(name, **params)`."""

from __future__ import annotations

import inspect
from collections.abc import Callable

from planners.base import Planner

#: Parameters every planner takes: post-processing on/off and the corner rounding radius.
COMMON_PARAMS = ("smooth", "corner_radius_m")

_FACTORIES: dict[str, Callable[..., Planner]] = {}
_DESCRIPTIONS: dict[str, str] = {}


def register(name: str, description: str = ""):
    """Class or factory decorator adding a planner under `name`."""

    def wrap(factory):
        if name in _FACTORIES:
            raise ValueError(f"planner {name!r} is registered twice")
        _FACTORIES[name] = factory
        _DESCRIPTIONS[name] = description or (inspect.getdoc(factory) or "").split("\n")[0]
        return factory

    return wrap


def _load_builtin() -> None:
    # Importing the modules registers their planners.
    from planners import apf, astar, qlearning, sampling, swarm  # noqa: F401


def available() -> list[str]:
    """Registered planner names, in registration order."""
    _load_builtin()
    return list(_FACTORIES)


def describe() -> dict[str, str]:
    _load_builtin()
    return dict(_DESCRIPTIONS)


def parameters(name: str) -> list[str]:
    """The keyword parameters planner `name` takes (its own, then the common ones)."""
    _load_builtin()
    if name not in _FACTORIES:
        raise ValueError(f"unknown planner {name!r}; available: {', '.join(_FACTORIES)}")
    own = [p for p in inspect.signature(_FACTORIES[name]).parameters if p not in ("self", "args", "kwargs")]
    return own + list(COMMON_PARAMS)


def create(name: str, **params) -> Planner:
    """A new planner instance. Unknown names and parameters raise ValueError listing what exists."""
    _load_builtin()
    if name not in _FACTORIES:
        raise ValueError(f"unknown planner {name!r}; available: {', '.join(_FACTORIES)}")
    factory = _FACTORIES[name]
    common = {key: params.pop(key) for key in COMMON_PARAMS if key in params}
    try:
        inspect.signature(factory).bind(**params)
    except TypeError:
        accepted = [p for p in inspect.signature(factory).parameters if p not in ("self", "args", "kwargs")]
        raise ValueError(
            f"planner {name!r} does not take {sorted(params)}; it takes {accepted + list(COMMON_PARAMS)}"
        ) from None
    planner = factory(**params)
    for key, value in common.items():
        setattr(planner, key, value)
    return planner
