#!/usr/bin/env python3
"""How late the companion's setpoints reach the autopilot's controller, from one flight's reports.

The companion's demo report logs every setpoint it sent (`setpoints`, and the outer loop's
offset in `sent`) on the vehicle's clock; the follower's referee report logs what the
autopilot's controller was flying to (`autopilot_targets`, POSITION_TARGET_LOCAL_NED at
10 Hz, on the autopilot's clock). The lag that best lines the two up, over the flight and
in 4 s windows where the target moved, is the setpoints' latency.

    .venv/bin/python scripts/setpoint_latency.py out/report.json   # beside out/report-referee.json

Measured at 8a46565 on PX4 SIH (2 CI-style flights of indoor-unstructured-3d): 0.00-0.05 s
in every window, the target within 0.013-0.015 m (median) of what was sent.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

LAGS_S = np.arange(-1.0, 6.0, 0.05)
WINDOW_S, STEP_S, MOVED_M = 4.0, 2.0, 0.3


def best_lag(t_sent, sent, t_target, target) -> tuple[float, float]:
    """(lag s, median distance m) of the lag that lines `sent` (delayed) up with `target`."""
    scores = []
    for lag in LAGS_S:
        moved = np.column_stack([np.interp(t_target - lag, t_sent, sent[:, k]) for k in range(3)])
        scores.append(float(np.median(np.linalg.norm(moved - target, axis=1))))
    i = int(np.argmin(scores))
    return float(LAGS_S[i]), scores[i]


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.split("\n\n")[2].strip())
        return 2
    report = Path(argv[0])
    referee = report.with_name(report.stem + "-referee.json")
    try:
        flight, judged = json.loads(report.read_text()), json.loads(referee.read_text())
    except (OSError, ValueError) as exc:
        print(f"cannot read the reports: {exc}")
        return 1
    targets = np.array(judged.get("autopilot_targets") or [], dtype=float).reshape(-1, 7)
    setpoints = np.array(flight.get("setpoints") or [], dtype=float)
    sent = np.array(flight.get("sent") or [], dtype=float)
    if not len(targets) or not len(setpoints) or len(sent) != len(setpoints):
        print(f"{referee} has no autopilot targets (a follower before 8a46565, or Trilha's own SITL), "
              f"or {report} no setpoints")
        return 1
    t_sent, position_sent = setpoints[:, 0], setpoints[:, 1:4] + sent[:, 0:3]
    inside = (targets[:, 0] > t_sent[0] + 1.0) & (targets[:, 0] < t_sent[-1] - 1.0)
    lag, fit = best_lag(t_sent, position_sent, targets[inside, 0], targets[inside, 1:4])
    print(f"over the flight: {lag:.2f} s late (the target {fit:.3f} m, median, from what was sent)")
    times = targets[inside, 0]
    for start in np.arange(times[0], times[-1] - WINDOW_S, STEP_S):
        window = inside & (targets[:, 0] >= start) & (targets[:, 0] < start + WINDOW_S)
        if window.sum() < 10 or np.ptp(targets[window, 1:4], axis=0).max() < MOVED_M:
            continue  # too few targets, or a hold: no motion to line up
        lag, fit = best_lag(t_sent, position_sent, targets[window, 0], targets[window, 1:4])
        print(f"  t {start:6.1f} s: {lag:.2f} s late ({fit:.3f} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
