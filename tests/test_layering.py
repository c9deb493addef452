"""The package rules of docs/architecture.md, checked on the source."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
OURS = {"companion", "planners", "mapping", "sitl"}
ALLOWED = {
    "planners": set(),
    "mapping": set(),
    "sitl": {"mapping"},
    "companion": {"planners", "mapping"},
}
# Pure cores: no event loop, sockets or MAVLink in them.
IO_MODULES = {"asyncio", "socket", "pymavlink", "mavsdk", "selectors", "http", "urllib", "multiprocessing"}
PURE = ["planners", "mapping"]
# The SITL's physics, autopilot, camera and referee are pure too; its edges are not.
SITL_EDGES = {"server.py", "follow_server.py", "sensor_server.py", "cli.py", "mavlink_endpoint.py", "follower.py",
              "udp_link.py"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _sources(package: str):
    return sorted((REPO / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_what_it_may(package):
    for source in _sources(package):
        ours = (_imports(source) & OURS) - {package}
        forbidden = ours - ALLOWED[package]
        assert not forbidden, f"{source.relative_to(REPO)} imports {sorted(forbidden)}"


@pytest.mark.parametrize("package", PURE)
def test_pure_cores_do_no_io(package):
    for source in _sources(package):
        if source.name == "cli.py":  # command-line front ends may print and exit
            continue
        bad = _imports(source) & IO_MODULES
        assert not bad, f"{source.relative_to(REPO)} imports {sorted(bad)}"


def test_sitl_core_does_no_io():
    for source in _sources("sitl"):
        if source.name in SITL_EDGES:
            continue
        bad = _imports(source) & IO_MODULES
        assert not bad, f"{source.relative_to(REPO)} imports {sorted(bad)}"


@pytest.mark.parametrize("codec", ["mavlink_endpoint.py", "follower.py"])
def test_mavlink_codecs_have_no_sockets(codec):
    """The MAVLink codec edges use pymavlink, but the sockets live in server.py and follow_server.py."""
    bad = _imports(REPO / "sitl" / codec) & {"socket", "asyncio", "selectors"}
    assert not bad


def test_every_package_is_checked():
    assert {p.name for p in REPO.iterdir() if (p / "__init__.py").exists() and p.name != "tests"} == OURS
