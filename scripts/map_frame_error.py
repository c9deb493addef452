"""How far the map's frame stood off the truth over a flight judged at the truth, and what
the vehicle was doing at each collision.

A flight report (`trilha bench flights ... --judge truth`, `reports/NAME.json`) logs the
vehicle in the map's frame (`track`) and the drift correction (`frame_offsets`); its referee
(`NAME-referee.json`) logs the truth and the autopilot's estimate (`truth_track`) on its own
clock. The clocks are matched by the estimate (the map's frame less the correction), and
then the map's frame less the truth is the error that turns into lost clearance: an obstacle
mapped at one moment and passed at another is off by that error's change in between.

With several flights it also pools, per window, the p95 change of the map's frame against
that of the estimate's own error (the frame without the correction across).

Usage: .venv/bin/python scripts/map_frame_error.py REPORTS_DIR/NAME [NAME ...] [--origin X,Y,Z]
(`--origin`: the world's point that is the flight's local origin; by default the start's x
and y on the ground, as Trilha's benchmark flies its worlds.)
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def _offset_at(offsets: np.ndarray, t: float) -> np.ndarray:
    if not len(offsets):
        return np.zeros(3)
    i = int(np.searchsorted(offsets[:, 0], t)) - 1
    return offsets[i, 1:4] if i >= 0 else np.zeros(3)


def _interp(track: np.ndarray, t: np.ndarray, first_column: int) -> np.ndarray:
    return np.column_stack([np.interp(t, track[:, 0], track[:, first_column + k]) for k in range(3)])


WINDOWS_S = (2.0, 5.0, 10.0, 20.0)


def analyse(stem: str, origin: np.ndarray | None) -> dict:
    """Print the flight's map-frame error and collisions; return, per window (s), the p95
    change across of the map's frame and of the estimate's own error."""
    report = json.load(open(stem + ".json"))
    referee = json.load(open(stem + "-referee.json"))
    track = np.array(report["track"], dtype=float)  # t, map-frame x y z
    offsets = np.array(report.get("frame_offsets") or np.zeros((0, 4)), dtype=float).reshape(-1, 4)
    truth = np.array(referee["truth_track"], dtype=float)  # t, truth xyz, estimate xyz, ...
    estimate = track[:, 1:4] - np.array([_offset_at(offsets, t) for t in track[:, 0]])
    if origin is None:  # Trilha's benchmark flights put the local origin at the start's x and y, on the ground
        from mapping.resolve import resolve_world

        start = resolve_world(report["world"]).start
        origin = np.array([start[0], start[1], 0.0])
    best_shift, best_fit = 0.0, np.inf
    for shift in np.arange(-30.0, 30.0, 0.05):  # companion clock = referee clock + shift
        fit = float(np.nanmedian(np.linalg.norm(_interp(truth, track[:, 0] - shift, 4) - origin - estimate, axis=1)))
        if fit < best_fit:
            best_shift, best_fit = shift, fit
    at_truth = _interp(truth, track[:, 0] - best_shift, 1) - origin
    error = track[:, 1:4] - at_truth
    across = np.linalg.norm(error[:, :2], axis=1)
    print(f"{stem}: clocks {best_shift:+.2f} s apart (estimate matched within {best_fit:.3f} m); map frame - truth: "
          f"across p50 {np.median(across):.2f} p95 {np.percentile(across, 95):.2f} m, "
          f"height p95 {np.percentile(np.abs(error[:, 2]), 95):.2f} m")
    # The estimate's own error at the same moments: the map's frame without the correction
    # across (what `horizontal_correction = "none"` would have had; the estimate is the
    # autopilot's, whatever the companion does with it).
    raw = _interp(truth, track[:, 0] - best_shift, 4) - origin - at_truth
    airborne = at_truth[:, 2] > 0.3
    changes = {}
    for window_s in WINDOWS_S:
        later = np.searchsorted(track[:, 0], track[:, 0] + window_s)
        ok = (later < len(track)) & airborne
        ok[ok] &= airborne[later[ok]]
        change = np.linalg.norm(error[later[ok], :2] - error[ok, :2], axis=1)
        uncorrected = np.linalg.norm(raw[later[ok], :2] - raw[ok, :2], axis=1)
        if len(change):
            changes[window_s] = (float(np.percentile(change, 95)), float(np.percentile(uncorrected, 95)))
            print(f"  its change across within {window_s:.0f} s: p50 {np.median(change):.2f} p95 {changes[window_s][0]:.2f} m "
                  f"(the estimate's own: p50 {np.median(uncorrected):.2f} p95 {changes[window_s][1]:.2f} m)")
    events = report.get("events", []) + report.get("failsafes", [])
    for hit in referee.get("collisions", []):
        t = float(hit["t_s"]) + best_shift
        i = int(np.argmin(np.abs(track[:, 0] - t)))
        before = int(np.searchsorted(track[:, 0], t - 5.0))
        print(f"  collision ({hit.get('with')}) at companion t {t:.1f} s: map frame - truth {np.round(error[i], 2).tolist()}, "
              f"5 s before {np.round(error[min(before, len(error) - 1)], 2).tolist()}")
        near = [e for e in events if e.startswith("t=") and "s" in e and
                t - 8.0 <= _event_time(e) <= t + 0.5]
        for e in near[-8:]:
            print(f"    {e[:160]}")
    return changes


def _event_time(event: str) -> float:
    try:
        return float(event[2:event.index("s")])
    except ValueError:
        return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stems", nargs="+", help="report paths without .json")
    ap.add_argument("--origin", default=None, help="X,Y,Z: the world point that is the flight's local origin")
    args = ap.parse_args()
    origin = None if args.origin is None else np.array([float(v) for v in args.origin.split(",")])
    pooled = [analyse(stem.removesuffix(".json"), origin) for stem in args.stems]
    if len(pooled) > 1:
        print(f"{len(pooled)} flights, the mean of their p95 change across (map's frame / the estimate's own):")
        for window_s in WINDOWS_S:
            pairs = np.array([p[window_s] for p in pooled if window_s in p])
            if len(pairs):
                print(f"  within {window_s:.0f} s: {pairs[:, 0].mean():.2f} / {pairs[:, 1].mean():.2f} m "
                      f"(the map's frame the steadier in {int((pairs[:, 0] < pairs[:, 1]).sum())} of {len(pairs)})")


if __name__ == "__main__":
    main()
