"""`trilha bench compare`: two flight benchmarks side by side, cell by cell.

What it is for: Trilha's SITL must predict PX4 (issue 17: the same flights within 10% of
PX4's cruise-time ratio and tracking error p95). Each benchmark writes a `runs.csv`; this
pairs the two on world x planner and says, per measure, how far the second is from the
first, and whether that is within the tolerance.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

MEASURES = (("cruise_time_ratio", "cruise-time ratio"), ("tracking_error_p95_m", "tracking error p95 m"))


def register_into(bsub) -> None:
    c = bsub.add_parser("compare", help="two `bench flights` results side by side (a reference, such as PX4, and "
                                        "another, such as Trilha's SITL): per world x planner, the mean cruise-time "
                                        "ratio and tracking error p95 of each and how far apart they are")
    c.add_argument("reference", metavar="REFERENCE_DIR", help="a `bench flights --out` directory (its runs.csv)")
    c.add_argument("other", metavar="OTHER_DIR")
    c.add_argument("--tolerance", type=float, default=0.10, help="relative difference that counts as agreeing")
    c.add_argument("--out", default=None, metavar="FILE", help="also write the table here (markdown)")
    c.set_defaults(handler=run_compare)


def read_runs(directory: Path) -> list[dict]:
    """The rows of `directory/runs.csv`; raises `ValueError` naming the file when it is missing or wrong."""
    path = Path(directory) / "runs.csv"
    if not path.is_file():
        raise ValueError(f"{path}: no such file (give a directory written by `trilha bench flights --out`)")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    missing = [k for k in ("world", "planner", *dict(MEASURES)) if rows and k not in rows[0]]
    if not rows or missing:
        raise ValueError(f"{path}: " + ("no runs" if not rows else f"no column {', '.join(missing)}"))
    return rows


def _mean(rows: list[dict], key: str) -> float | None:
    values = []
    for r in rows:
        try:
            v = float(r.get(key) or "nan")
        except ValueError:
            continue
        if np.isfinite(v):
            values.append(v)
    return float(np.mean(values)) if values else None


def compare(reference: list[dict], other: list[dict], tolerance: float) -> tuple[list[dict], str]:
    """Per world x planner in both: the means of each measure and their relative difference
    (other / reference - 1). Returns the cells and a markdown table."""
    def cells(rows):
        out: dict[tuple[str, str], list[dict]] = {}
        for r in rows:
            out.setdefault((r["world"], r["planner"]), []).append(r)
        return out

    ref, oth = cells(reference), cells(other)
    header = "| world | planner | runs | " + " | ".join(
        f"{label}: reference | other | difference" for _, label in MEASURES) + " |"
    lines = [header, "|---|---|---|" + "---|---|---|" * len(MEASURES)]
    result = []
    for key in sorted(set(ref) & set(oth)):
        cell = {"world": key[0], "planner": key[1], "runs": (len(ref[key]), len(oth[key]))}
        parts = []
        for measure, _ in MEASURES:
            a, b = _mean(ref[key], measure), _mean(oth[key], measure)
            diff = None if a in (None, 0.0) or b is None else b / a - 1.0
            cell[measure] = (a, b, diff)
            mark = "" if diff is None or abs(diff) <= tolerance else " **"
            parts.append(f"{'-' if a is None else f'{a:.3f}'} | {'-' if b is None else f'{b:.3f}'} | "
                         f"{'-' if diff is None else f'{diff:+.0%}'}{mark}")
        result.append(cell)
        lines.append(f"| {key[0]} | {key[1]} | {cell['runs'][0]}, {cell['runs'][1]} | " + " | ".join(parts) + " |")
    agree = [c for c in result if all(c[m][2] is not None and abs(c[m][2]) <= tolerance for m, _ in MEASURES)]
    lines.append("")
    lines.append(f"{len(agree)} of {len(result)} cells agree within {tolerance:.0%} on both measures "
                 f"(** marks a difference beyond it).")
    return result, "\n".join(lines)


def run_compare(args) -> int:
    from companion.cli import UserError

    try:
        reference, other = read_runs(Path(args.reference)), read_runs(Path(args.other))
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if not 0 < args.tolerance < 10:
        raise UserError(f"--tolerance must be a share such as 0.1 (got {args.tolerance})")
    cells, table = compare(reference, other, args.tolerance)
    if not cells:
        raise UserError("the two benchmarks share no world x planner")
    text = f"reference: {args.reference}; other: {args.other}\n\n{table}\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0
