"""Find and start PX4's own SITL (SIH physics) for tests and benchmarks.

The runner is a script that boots a fresh PX4 in the background, waits for "Ready for
takeoff!" and prints its PID (`shared/px4/run-px4` beside this repository). It is found
from `TRILHA_PX4_RUNNER`, else beside the repository. A bare PX4 binary is not enough:
PX4 needs its ROMFS and module links laid out around it, which the runner does.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ENV_RUNNER = "TRILHA_PX4_RUNNER"
GCS_URL = "udpin:127.0.0.1:14550"  # PX4 instance 0 sends its ground-station stream here
OFFBOARD_URL = "udpin://127.0.0.1:14540"  # ... and its onboard/offboard-API stream here (MAVSDK)
TRUTH_URL = "udpin:127.0.0.1:19410"  # ... and SIH its ground truth (HIL_STATE_QUATERNION, 25 Hz)
# EKF2 on external vision instead of GPS, as a vehicle flies indoors (the follower's
# `--vision-odometry` is its tracking camera): horizontal and vertical position and
# velocity from vision (yaw stays on the magnetometer, which agrees with north-aligned
# odometry), height referenced to vision, GPS not fused.
VISION_PARAMETERS = {"EKF2_EV_CTRL": 7, "EKF2_HGT_REF": 3, "EKF2_GPS_CTRL": 0}


def find_runner() -> Path | None:
    """The PX4 runner: `$TRILHA_PX4_RUNNER`, else `../shared/px4/run-px4` beside the repository."""
    named = os.environ.get(ENV_RUNNER)
    if named:
        path = Path(named).expanduser()
        return path if path.is_file() else None
    beside = Path(__file__).resolve().parents[2] / "shared" / "px4" / "run-px4"
    return beside if beside.is_file() else None


def how_to_enable() -> str:
    return (f"no PX4 SITL runner found: set {ENV_RUNNER} to a script that boots PX4 SITL with SIH and prints "
            f"its PID (such as shared/px4/run-px4 beside this repository)")


@dataclass
class Px4:
    pid: int
    workdir: Path
    temporary: bool = False  # `workdir` was made by `start`: `stop` removes it

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM, then SIGKILL if it has not gone after `timeout_s`; then remove a
        temporary working directory (its console log and PX4's .ulg go with it: pass
        `start(workdir=...)` to keep them)."""
        try:
            _end(self.pid, timeout_s)
        finally:
            if self.temporary:
                shutil.rmtree(self.workdir, ignore_errors=True)

    def console_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join((self.workdir / "px4-console.log").read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def _end(pid: int, timeout_s: float) -> None:
    """SIGTERM `pid`, then SIGKILL if it has not gone after `timeout_s`."""
    for sig, wait_s in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 2.0)):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.1)


def start(speed_factor: float = 1.0, workdir: str | Path | None = None, runner: Path | None = None,
          extra_env: dict | None = None, timeout_s: float = 90.0, vision: bool = False) -> Px4:
    """Boot a fresh PX4 SITL (instance 0) and return once it is ready for take-off; with
    `vision`, its EKF2 fuses external vision (`VISION_PARAMETERS`) instead of GPS."""
    runner = runner or find_runner()
    if runner is None:
        raise FileNotFoundError(how_to_enable())
    temporary = workdir is None
    workdir = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="trilha-px4-"))
    workdir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, **(extra_env or {}))
    if vision:
        env.update({f"PX4_PARAM_{name}": str(value) for name, value in VISION_PARAMETERS.items()})
    if speed_factor != 1.0:
        env["PX4_SIM_SPEED_FACTOR"] = f"{speed_factor:g}"
    try:
        proc = subprocess.run(["bash", str(runner), str(workdir)], capture_output=True, text=True, env=env,
                              timeout=timeout_s)
        pid_text = proc.stdout.strip().splitlines()[-1:] if proc.stdout.strip() else []
        if proc.returncode != 0 or not pid_text or not pid_text[0].isdigit():
            raise RuntimeError(f"PX4 did not start (runner {runner}, exit {proc.returncode}): "
                               f"{proc.stderr.strip()[-800:]}")
    except BaseException:
        if temporary:
            shutil.rmtree(workdir, ignore_errors=True)
        raise
    return Px4(int(pid_text[0]), workdir, temporary)
