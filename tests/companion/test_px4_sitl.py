"""`companion.px4_sitl`'s process handling, with a stand-in runner script (the real PX4
boots in `tests/integration`): the PID it prints is the process stopped, and a working
directory that `start` made is removed with it."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from companion import px4_sitl

RUNNER = """#!/bin/bash
# A stand-in for run-px4: start a long-lived process in the working directory, print its PID.
cd "$1" || exit 1
echo booted > px4-console.log
sleep 60 >/dev/null 2>&1 &
echo $!
"""


def _runner(tmp_path: Path, text: str = RUNNER) -> Path:
    path = tmp_path / "runner"
    path.write_text(text)
    return path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture
def temp_root(tmp_path, monkeypatch) -> Path:
    """A temporary-files root of this test's own, where `start` makes its directories."""
    root = tmp_path / "tmp"
    root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(root))
    return root


def test_a_temporary_working_directory_goes_with_the_process(tmp_path, temp_root):
    px4 = px4_sitl.start(runner=_runner(tmp_path))
    assert px4.temporary and px4.workdir.parent == temp_root and px4.workdir.is_dir() and _alive(px4.pid)
    assert "booted" in px4.console_tail()
    px4.stop(timeout_s=2.0)
    assert not _alive(px4.pid)
    assert not px4.workdir.exists() and not any(temp_root.iterdir())


def test_a_given_working_directory_is_kept(tmp_path):
    px4 = px4_sitl.start(workdir=tmp_path / "px4", runner=_runner(tmp_path))
    px4.stop(timeout_s=2.0)
    assert not px4.temporary and not _alive(px4.pid)
    assert (tmp_path / "px4" / "px4-console.log").is_file()


def test_a_runner_that_fails_leaves_no_directory(tmp_path, temp_root):
    with pytest.raises(RuntimeError, match="PX4 did not start"):
        px4_sitl.start(runner=_runner(tmp_path, "#!/bin/bash\necho no PX4 here >&2\nexit 3\n"))
    assert not any(temp_root.iterdir())
