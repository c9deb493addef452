"""The built-in worlds are byte-identical copies of ../shared/scenarios when it exists."""

from __future__ import annotations

import pytest

from mapping import scenarios
from tests.conftest import SHARED_SCENARIOS


@pytest.mark.skipif(not SHARED_SCENARIOS.is_dir(), reason="../shared/scenarios is not beside this checkout")
def test_shipped_worlds_match_shared():
    shared = sorted(p.stem for p in SHARED_SCENARIOS.glob("*.json"))
    assert shared == scenarios.names()
    for name in shared:
        assert scenarios.path_of(name).read_bytes() == (SHARED_SCENARIOS / f"{name}.json").read_bytes(), name


def test_builtin_names_resolve():
    assert "indoor-unstructured-3d" in scenarios.names()
    assert scenarios.path_of("indoor-unstructured-3d.json") == scenarios.path_of("indoor-unstructured-3d")
    with pytest.raises(KeyError):
        scenarios.path_of("nope")
