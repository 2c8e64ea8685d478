"""`evtjax` command line: one subcommand per job, all in the object frame, mm and degrees.

Each subcommand has an `_add_<name>` function that declares its flags and a `_run_<name>`
function that does the work; heavy imports happen inside `_run_*` so `evtjax --help` is quick.
A user's mistake (EvtjaxError) prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from evtjax.errors import EvtjaxError


def parse_point_mm(text: str) -> tuple[float, float]:
    """'X,Y' in mm → (x, y) in metres."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in mm (e.g. 10,-5), got {text!r}") from None
    return x * 1e-3, y * 1e-3


def print_json(payload: dict) -> None:
    print(json.dumps(payload, indent=2, allow_nan=False))


# ---------------------------------------------------------------------------------------------
# objects


def _add_objects(sub) -> None:
    p = sub.add_parser("objects", help="list the object library; --plot DIR draws it")
    p.add_argument("--plot", type=Path, metavar="DIR", help="write one PNG per object into DIR")
    p.add_argument("--json", action="store_true", help="print the list as JSON")
    p.set_defaults(run=_run_objects)


def _run_objects(args) -> None:
    from evtjax.objects import load_library

    library = load_library()
    rows = []
    for spec in library.values():
        rows.append(
            {
                "name": spec.name,
                "category": spec.category,
                "size_mm": round(spec.size * 1e3, 1),
                "thickness_mm": round(spec.thickness * 1e3, 1),
                "shell_mass_g": round(spec.shell_mass * 1e3, 1),
                "mass_g": round(spec.mass_properties("A" if "A" in spec.configs else None).mass * 1e3, 1),
                "edges": len(spec.edges),
                "curved_edges": sum(not e.straight for e in spec.edges),
                "cells": len(spec.cells),
                "configs": sorted(spec.configs),
            }
        )
    if args.json:
        print_json({"objects": rows})
    else:
        header = f"{'name':<14}{'category':<20}{'size mm':>8}{'mass g':>8}{'edges':>7}{'cells':>7}"
        print(header)
        for r in rows:
            print(
                f"{r['name']:<14}{r['category']:<20}{r['size_mm']:>8.1f}"
                f"{r['mass_g']:>8.1f}{r['edges']:>7}{r['cells']:>7}"
            )
        print("mass: shell plus the lead blocks of configuration A, where the object has blocks")
    if args.plot is not None:
        from evtjax.report import plot_object

        args.plot.mkdir(parents=True, exist_ok=True)
        for spec in library.values():
            out = args.plot / f"{spec.name}.png"
            plot_object(spec, out)
            print(f"wrote {out}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# bench


def _add_bench(sub) -> None:
    import importlib

    from evtjax.bench import targets

    p = sub.add_parser("bench", help="benchmarks against a reference in the same run")
    by_target = p.add_subparsers(dest="target", required=True, metavar="TARGET")
    for target in targets():
        module = importlib.import_module(f"evtjax.bench.{target}")
        t = by_target.add_parser(target, help=module.__doc__.splitlines()[0])
        t.add_argument("--json", action="store_true", help="print one JSON object")
        module.add_arguments(t)
        t.set_defaults(run=module.run)


# ---------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="evtjax",
        description="How often do the Extended Voting Theorems and the modified ZMTEP hold?",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_objects(sub)
    _add_bench(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.run(args)
    except EvtjaxError as err:
        print(f"evtjax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"evtjax {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
