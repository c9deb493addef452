"""From run records to the report: statistics per cell, the dissertation's tables beside
Trilha's, and figures. Everything here reads only `runs.csv` and `paths.jsonl`, so
`trilha bench report DIR` remakes the report and every figure from them.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

CSV_FIELDS = ["world", "planner", "mode", "run", "seed", "status", "plan_time_s", "plans", "length_m",
              "collision_free", "raw_collided", "wall_s", "cpu_s", "cpu_percent", "peak_rss_mb", "error"]
DISSERTATION = Path(__file__).with_name("dissertation.json")
#: which dissertation tables compare with which sweep cells: (tables, world, mode)
COMPARISONS = [(["6.1"], "small-simple-2d", "unknown"), (["6.2"], "small-unstructured-2d", "unknown"),
               (["6.3"], "large-simple-2d", "unknown"), (["6.4"], "large-unstructured-2d-1", "unknown"),
               (["6.5"], "large-unstructured-2d-2", "unknown"), (["6.6", "6.7"], "indoor-simple-3d", "known"),
               (["6.9", "6.10"], "indoor-unstructured-3d", "known")]


def write_runs(rows: list[dict], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "runs.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_FIELDS})
    with open(out / "paths.jsonl", "w") as fh:  # the first found path of each cell: what the figures draw
        seen = set()
        for row in rows:
            key = (row["world"], row["planner"], row["mode"])
            if row.get("path") is not None and key not in seen:
                seen.add(key)
                fh.write(json.dumps({k: row[k] for k in ("world", "planner", "mode", "run", "path")}) + "\n")


def read_runs(out: Path) -> list[dict]:
    def value(v: str):
        if v == "":
            return None
        if v in ("True", "False"):
            return v == "True"
        try:
            return int(v)
        except ValueError:
            try:
                return float(v)
            except ValueError:
                return v

    with open(out / "runs.csv", newline="") as fh:
        return [{k: value(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def read_paths(out: Path) -> list[dict]:
    p = out / "paths.jsonl"
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()] if p.exists() else []


def cell_stats(rows: list[dict]) -> dict:
    """Per (world, planner, mode): completeness, collision prevention, time and length statistics."""
    cells: dict = {}
    for row in rows:
        cells.setdefault((row["world"], row["planner"], row["mode"]), []).append(row)
    out = {}
    for key, cell in cells.items():
        found = [r for r in cell if r["status"] == "ok"]
        times = np.array([r["plan_time_s"] for r in found], dtype=float)
        lengths = np.array([r["length_m"] for r in found], dtype=float)
        free = [r for r in found if r["collision_free"]]
        failures: dict = {}
        for r in cell:
            if r["status"] != "ok":
                failures[r["status"]] = failures.get(r["status"], 0) + 1
        out[key] = dict(
            runs=len(cell), found=len(found),
            completeness_pct=100.0 * len(found) / len(cell),
            collision_prevention_pct=100.0 * len(free) / len(found) if found else None,
            raw_collided=sum(bool(r["raw_collided"]) for r in cell),
            time_best_s=_stat(times, np.min), time_worst_s=_stat(times, np.max), time_mean_s=_stat(times, np.mean),
            time_var_s2=_stat(times, np.var), time_std_s=_stat(times, np.std), time_median_s=_stat(times, np.median),
            length_median_m=_stat(lengths, np.median),
            length_mean_m=_stat(lengths, np.mean), length_std_m=_stat(lengths, np.std),
            cpu_s_mean=_stat(np.array([r["cpu_s"] for r in cell if r["cpu_s"] is not None]), np.mean),
            cpu_percent_mean=_stat(np.array([r["cpu_percent"] for r in cell if r["cpu_percent"] is not None]), np.mean),
            peak_rss_mb=max((r["peak_rss_mb"] for r in cell if r["peak_rss_mb"] is not None), default=None),
            plans_mean=_stat(np.array([r["plans"] for r in found], dtype=float), np.mean),
            failures=failures,
        )
    return out


def _stat(values: np.ndarray, fn) -> float | None:
    return float(fn(values)) if len(values) else None


def _f(value, spec=".2f") -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def _ratio(ours, theirs) -> str:
    if ours is None or theirs in (None, 0):
        return "-"
    return f"{ours / theirs:.3g}"


def markdown(stats: dict, header: str = "") -> str:
    diss = json.loads(DISSERTATION.read_text())["tables"] if DISSERTATION.exists() else {}
    lines = [header, ""] if header else []
    lines += ["## Every cell", "",
              "found = runs that returned a path (completeness); collision-free = share of returned paths the "
              "independent check (2 cm samples against the world's real geometry) passes; raw collided = runs whose "
              "planner's own answer crossed an obstacle (rejected, or replaced by a verified candidate); failures "
              "count every other outcome (timeouts, crashes, hangs).", "",
              "| world | planner | mode | found | collision-free % | raw collided | median ms | "
              "time best / mean / worst s | std s | length mean m (std) | vs A* | plans | CPU s | CPU % | "
              "peak RSS MB | failures |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (world, planner, mode), s in sorted(stats.items()):
        astar = stats.get((world, "astar", mode), {}).get("length_median_m")
        median_ms = s["time_median_s"] * 1000 if s["time_median_s"] is not None else None
        lines.append(
            f"| {world} | {planner} | {mode} | {s['found']}/{s['runs']} | {_f(s['collision_prevention_pct'], '.0f')} | "
            f"{s['raw_collided']} | {_f(median_ms, '.1f')} | {_f(s['time_best_s'], '.3f')} / "
            f"{_f(s['time_mean_s'], '.3f')} / {_f(s['time_worst_s'], '.3f')} | {_f(s['time_std_s'], '.3f')} | "
            f"{_f(s['length_mean_m'])} ({_f(s['length_std_m'])}) | {_ratio(s['length_median_m'], astar)} | "
            f"{_f(s['plans_mean'], '.1f')} | {_f(s['cpu_s_mean'], '.3f')} | "
            f"{_f(s['cpu_percent_mean'], '.0f')} | {_f(s['peak_rss_mb'], '.0f')} | "
            f"{', '.join(f'{k} {v}' for k, v in sorted(s['failures'].items())) or '-'} |")
    for tables, world, mode in COMPARISONS:
        if not all(t in diss for t in tables):
            continue
        theirs: dict = {}
        for t in tables:  # the dissertation splits one experiment over two tables
            for planner, values in diss[t]["rows"].items():
                theirs.setdefault(planner, {}).update(values)
        ours = {p: s for (w, p, m), s in stats.items() if w == world and m == mode}
        if not ours:
            continue
        first = diss[tables[0]]
        lines += ["", f"## Table {' + '.join(tables)}: {first.get('caption_en', world)} ({world}, {mode} map)", "",
                  f"Dissertation: {first.get('stage', '')}. Trilha: this sweep. Ratio = Trilha / dissertation; "
                  "a null dissertation time means it never finished.", "",
                  "| planner | mean time s: Trilha | dissertation | ratio | length m: Trilha | dissertation | "
                  "ratio | completeness %: Trilha | dissertation | collision prevention %: Trilha | dissertation |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for planner in sorted(set(ours) | set(theirs)):
            o, t = ours.get(planner, {}), theirs.get(planner, {})
            t_time = t.get("time_mean_s")
            t_len = t.get("length_m", t.get("length_mean_m"))
            never = planner in theirs and t_time is None
            lines.append(
                f"| {planner} | {_f(o.get('time_mean_s'), '.3f')} | {'never finished' if never else _f(t_time, '.3g')} | "
                f"{_ratio(o.get('time_mean_s'), t_time)} | {_f(o.get('length_mean_m'))} | {_f(t_len)} | "
                f"{_ratio(o.get('length_mean_m'), t_len)} | {_f(o.get('completeness_pct'), '.0f')} | "
                f"{_f(t.get('completeness_pct'), '.0f')} | {_f(o.get('collision_prevention_pct'), '.0f')} | "
                f"{_f(t.get('collision_prevention_pct'), '.0f')} |")
    return "\n".join(lines) + "\n"


def figures(rows: list[dict], paths: list[dict], out: Path) -> list[Path]:
    """Per world: the first found path of each planner on the map (top and side views in
    3D), and the distributions of planning time and length per planner."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mapping import resolve_world
    from mapping.plot import plot_world

    written = []
    for world_name in sorted({r["world"] for r in rows}):
        world = resolve_world(world_name)
        for mode in sorted({r["mode"] for r in rows if r["world"] == world_name}):
            first: dict = {}
            for p in paths:
                if p["world"] == world_name and p["mode"] == mode and p["planner"] not in first:
                    first[p["planner"]] = np.array(p["path"])
            if first:
                target = out / f"{world_name}-{mode}-paths.png"
                plot_world(world, first, target, title=f"{world_name} ({mode} map): first found path per planner")
                written.append(target)
            cell = [r for r in rows if r["world"] == world_name and r["mode"] == mode and r["status"] == "ok"]
            planners = sorted({r["planner"] for r in cell})
            if not planners:
                continue
            fig, (ax_t, ax_l) = plt.subplots(1, 2, figsize=(12, 4.5))
            ax_t.boxplot([[r["plan_time_s"] for r in cell if r["planner"] == p] for p in planners], tick_labels=planners)
            ax_t.set_yscale("log")
            ax_t.set_ylabel("planning time [s]")
            ax_l.boxplot([[r["length_m"] for r in cell if r["planner"] == p] for p in planners], tick_labels=planners)
            ax_l.set_ylabel("path length [m]")
            for ax in (ax_t, ax_l):
                ax.tick_params(axis="x", rotation=45)
                ax.grid(alpha=0.3)
            fig.suptitle(f"{world_name} ({mode} map): runs that found a path")
            fig.tight_layout()
            target = out / f"{world_name}-{mode}-distributions.png"
            fig.savefig(target, dpi=90)
            plt.close(fig)
            written.append(target)
    return written


def make_report(out: Path, header: str = "", with_figures: bool = True) -> Path:
    """summary.md (and figures) from the run records in `out`."""
    rows = read_runs(out)
    text = markdown(cell_stats(rows), header)
    if with_figures:
        figs = figures(rows, read_paths(out), out)
        text += "\n## Figures\n\n" + "\n".join(f"![{f.stem}]({f.name})" for f in figs) + "\n"
    (out / "summary.md").write_text(text)
    return out / "summary.md"
