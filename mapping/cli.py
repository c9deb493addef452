"""`trilha world`: list, check and draw world files."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser("world", help="list, check or draw worlds")
    wsub = p.add_subparsers(dest="world_command", metavar="ACTION", required=True)
    wsub.add_parser("list", help="the built-in worlds").set_defaults(handler=_list)
    check = wsub.add_parser("check", help="validate a world file")
    check.add_argument("world", help="file or built-in name")
    check.set_defaults(handler=_check)
    draw = wsub.add_parser("draw", help="draw a world to a PNG")
    draw.add_argument("world", help="file or built-in name")
    draw.add_argument("--png", required=True, metavar="FILE")
    draw.set_defaults(handler=_draw)


def _resolve(spec):
    from mapping.resolve import resolve_world
    from mapping.world import WorldError

    try:
        return resolve_world(spec)
    except WorldError as exc:
        # mapping may not import companion (where UserError lives): exit the same way.
        print(f"trilha world: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def _list(args) -> int:
    from mapping import scenarios
    from mapping.resolve import resolve_world

    for name in scenarios.names():
        w = resolve_world(name)
        size = "x".join(f"{v:g}" for v in (w.bounds_max - w.bounds_min))
        print(f"{name:26s} {w.dims}D {size:>10s} m  {len(w.obstacles):3d} obstacles"
              f"{f', {len(w.dynamic_obstacles)} moving' if w.dynamic_obstacles else ''}")
    return 0


def _check(args) -> int:
    w = _resolve(args.world)
    print(f"{w.path}: ok ({w.dims}D, {len(w.obstacles)} obstacles, {len(w.dynamic_obstacles)} moving)")
    return 0


def _draw(args) -> int:
    from mapping.plot import plot_world

    w = _resolve(args.world)
    plot_world(w, {}, args.png, title=w.name)
    print(f"picture: {args.png}")
    return 0
