"""`trilha planners`: list the registered planners."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("planners", help="list the registered planners")
    p.set_defaults(handler=run)


def run(args) -> int:
    from planners import describe

    for name, text in describe().items():
        print(f"{name:18s} {text}")
    return 0
