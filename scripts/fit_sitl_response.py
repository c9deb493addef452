#!/usr/bin/env python3
"""Fit Trilha's SITL response (`sitl.vehicle.PX4_SIH`) to PX4 SIH's, offline.

`trilha bench response` flies one fixed setpoint sequence through PX4 over MAVLink, in
real time (about 90 s a run). This replays the same sequence through the SITL's
autopilot model directly, with the companion's outer loop and velocity feed-forward as it
flies (`SetpointCorrector`, `VelocityBiasEstimator`), at a fixed step: a run takes under a
second, so a grid of parameters can be scored against recorded PX4 runs.

    .venv/bin/python scripts/fit_sitl_response.py                      # score the default
    .venv/bin/python scripts/fit_sitl_response.py --grid attitude_time_constant_s=0.12,0.2,0.3

PX4 runs: `docs/results/response-px4/{feed-forward,plain}-run*.json` (`trilha bench
response --gain 1.5 --integral-gain 0.6 [--bias-feed-forward]` at a70a558). The score is
the sum over phases of log(SITL p95 / PX4 p95)^2, both with and without the feed-forward.
It lives outside the packages because it joins the companion's loop to the SITL's model,
which the layering keeps apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion.response import SETPOINT_PERIOD_S, analyse, manoeuvres  # noqa: E402
from companion.tracking_error import SetpointCorrector, VelocityBiasEstimator  # noqa: E402
from sitl.autopilot import OFFBOARD, Autopilot  # noqa: E402
from sitl.vehicle import PX4_SIH, Setpoint, VehicleParams  # noqa: E402

MEASURES = ("settle", "cruise", "stop", "turn", "climb", "descent", "dead_stop_overshoot_m")
POSITION_SAMPLE_S = 0.02  # LOCAL_POSITION_NED at 50 Hz, as `fly_manoeuvres` asks for
PHYSICS_STEP_S = 0.004


def fly(params: VehicleParams, seed: int, gain: float, integral_gain: float, feed_forward: bool) -> dict:
    """`manoeuvres()` through `Autopilot(params)` as `companion.response.fly_manoeuvres`
    flies it: hover, then the sequence on the autopilot's clock; the analysis."""
    sequence = manoeuvres()
    autopilot = Autopilot(np.zeros(3), params, rng=np.random.default_rng(seed))
    corrector, bias = SetpointCorrector(gain, integral_gain), VelocityBiasEstimator()

    def send(p, v, a, with_feed_forward=True):
        autopilot.offboard_setpoint(Setpoint(position_m=p, velocity_m_s=v if with_feed_forward else None,
                                             acceleration_m_s2=a if with_feed_forward else None, yaw_rad=0.0))

    hover = sequence.position_m[0]
    send(np.zeros(3), np.zeros(3), np.zeros(3))
    autopilot.set_mode(OFFBOARD)
    autopilot.arm(True)
    t = next_send = next_sample = 0.0
    climb_until, seq_t0 = 8.0, None
    times, positions = [], []
    while True:
        if t >= next_sample:
            next_sample = t + POSITION_SAMPLE_S
            p = autopilot.state.position_m.copy()
            bias.add(t, p, autopilot.reported_velocity_m_s.copy())
            if seq_t0 is None:
                if t >= next_send:
                    send(hover, np.zeros(3), np.zeros(3))
                    next_send = t + SETPOINT_PERIOD_S
                if np.linalg.norm(p - hover) < 0.3:
                    climb_until = min(climb_until, t + 2.0)
                if t >= climb_until:
                    seq_t0 = t
            else:
                tau = t - seq_t0
                if tau > sequence.duration_s:
                    break
                times.append(tau)
                positions.append(p)
                if t >= next_send:
                    i = sequence.at(tau)
                    velocity = sequence.velocity_m_s[i] - (bias.bias_m_s(t) if feed_forward else 0.0)
                    send(corrector(tau, sequence.position_m[i], p, sequence.velocity_m_s[i]), velocity,
                         sequence.acceleration_m_s2[i], bool(sequence.feed_forward[i]))
                    next_send = t + SETPOINT_PERIOD_S
        autopilot.update(PHYSICS_STEP_S)
        t += PHYSICS_STEP_S
    return analyse(sequence, np.array(times), np.array(positions))


def measures(analysis: dict) -> dict[str, float]:
    return {m: float(analysis[m] if m.endswith("_m") else analysis[m]["p95_m"]) for m in MEASURES}


def mean_measures(analyses) -> dict[str, float]:
    rows = [measures(a) for a in analyses]
    return {m: float(np.mean([r[m] for r in rows])) for m in MEASURES}


def px4_reference(folder: Path) -> dict[str, dict[str, float]]:
    out = {}
    for kind in ("feed-forward", "plain"):
        runs = [a for f in sorted(folder.glob(f"{kind}-run*.json")) for a in json.loads(f.read_text())["px4"]]
        if not runs:
            raise SystemExit(f"no PX4 runs {folder}/{kind}-run*.json")
        out[kind] = mean_measures(runs)
    return out


def score(params: VehicleParams, reference, seeds: int, gain: float, integral_gain: float):
    sitl = {kind: mean_measures(fly(params, s, gain, integral_gain, kind == "feed-forward") for s in range(seeds))
            for kind in reference}
    total = sum(np.log(sitl[k][m] / reference[k][m]) ** 2 for k in reference for m in MEASURES)
    return float(total), sitl


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--px4", default=str(REPO / "docs/results/response-px4"), help="folder of PX4 runs")
    ap.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2",
                    help="a VehicleParams field and values to try (repeat for a product)")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--gain", type=float, default=1.5)
    ap.add_argument("--integral-gain", type=float, default=0.6)
    args = ap.parse_args(argv)
    reference = px4_reference(Path(args.px4))
    fields = {f.name for f in dataclasses.fields(VehicleParams)}
    axes = []
    for item in args.grid:
        name, _, values = item.partition("=")
        if name not in fields or not values:
            ap.error(f"--grid {item!r}: a VehicleParams field (one of {sorted(fields)}) = comma-separated values")
        axes.append([(name, float(v)) for v in values.split(",")])
    print("PX4 p95 m:", {k: {m: round(v, 3) for m, v in r.items()} for k, r in reference.items()})
    results = []
    for combo in itertools.product(*axes) if axes else [()]:
        params = dataclasses.replace(PX4_SIH, **dict(combo))
        total, sitl = score(params, reference, args.seeds, args.gain, args.integral_gain)
        results.append((total, dict(combo)))
        print(f"score {total:.3f} {dict(combo) or '(default)'}:",
              {k: {m: round(v, 3) for m, v in r.items()} for k, r in sitl.items()}, flush=True)
    best = min(results, key=lambda r: r[0])
    print(f"best: score {best[0]:.3f} {best[1] or '(default)'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
