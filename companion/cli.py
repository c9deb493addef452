"""The `trilha` command. Subcommands come from the packages that own them.

Each package declares its subcommands under the `trilha.commands` entry-point group
(see pyproject.toml); a provider is a `register(subparsers)` that adds a parser whose
`handler(args) -> int` does the work. Loading them by name keeps `companion` from
importing `sitl`, which it may reach only over the network.
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib.metadata import entry_points


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


def parse_numbers(text: str, option: str, counts: tuple[int, ...], meaning: str) -> list[float]:
    """Comma-separated finite numbers given to `option`, as many as one of `counts`; a
    UserError naming the option and what it expects (`meaning`, e.g. "X,Y,Z in metres")."""
    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError:
        values = []
    if len(values) not in counts or not all(abs(v) < float("inf") for v in values):
        raise UserError(f"{option} expects {meaning}, got {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="trilha",
        description="Plan and fly a quadrotor through unknown, cluttered 3D spaces over MAVLink.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for ep in sorted(entry_points(group="trilha.commands"), key=lambda e: e.name):
        ep.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        return int(args.handler(args) or 0)
    except UserError as exc:
        print(f"trilha {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"trilha {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug of ours: one line, the details on request
        if os.environ.get("TRILHA_DEBUG"):
            raise
        print(f"trilha {args.command}: internal error: {type(exc).__name__}: {exc} "
              f"(set TRILHA_DEBUG=1 for the traceback, and please report it)", file=sys.stderr)
        return 1
