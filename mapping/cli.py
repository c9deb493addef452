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
    from mapping.generate import FAMILIES

    gen = wsub.add_parser("generate", help="write a seeded world of a family (checked: free start and goal, and "
                                           "whether a route exists)",
                          description="families: " + "; ".join(f"{k}: {v.summary}" for k, v in FAMILIES.items()))
    gen.add_argument("family", choices=list(FAMILIES), metavar="FAMILY", help=", ".join(FAMILIES))
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--size", metavar="X,Y,Z", help="the area in metres (default: the family's)")
    gen.add_argument("--density", type=float, help="the family's density (see the list above; default: its own)")
    gen.add_argument("-o", "--out", required=True, metavar="FILE", help="the world file to write")
    gen.add_argument("--png", metavar="FILE", help="also draw it")
    gen.set_defaults(handler=_generate)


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


def _generate(args) -> int:
    import json
    from pathlib import Path

    from mapping.generate import FAMILIES, GenerateError, generate
    from mapping.world import parse_world

    size = None
    if args.size is not None:
        try:
            size = [float(v) for v in args.size.split(",")]
        except ValueError:
            size = []
        if len(size) != 3:
            print(f"trilha world generate: --size expects X,Y,Z in metres, got {args.size!r}", file=sys.stderr)
            return 2
    try:
        data = generate(args.family, args.seed, size, args.density)
    except GenerateError as exc:
        print(f"trilha world generate: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    except OSError as exc:
        print(f"trilha world generate: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    route = "a route exists" if FAMILIES[args.family].reachable else "no route (sealed)"
    print(f"{out}: {data['name']}, {len(data['obstacles'])} obstacles"
          f"{', %d moving' % len(data['dynamic_obstacles']) if data.get('dynamic_obstacles') else ''}; {route}")
    if args.png:
        from mapping.plot import plot_world

        plot_world(parse_world(data, str(out)), {}, args.png, title=data["name"])
        print(f"picture: {args.png}")
    return 0
