"""`evtjax objects`: the object library as a table or JSON, and its drawings."""

from __future__ import annotations

import sys
from pathlib import Path

from evtjax.commands.flags import print_json


def add(sub) -> None:
    p = sub.add_parser("objects", help="list the object library; --plot DIR draws it")

    p.add_argument(
        "--plot",
        type=Path,
        metavar="DIR",
        help="write one PNG per object into DIR (outline, hull, edge ids, block cells, configs)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the list as JSON (size_mm: the largest distance across the outline)",
    )
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.objects import load_library

    if args.plot is not None:
        from evtjax.study.store import check_writable, ensure_dir

        check_writable(ensure_dir(args.plot, "directory for the plots (--plot)"))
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
                "mass_g": round(
                    spec.mass_properties("A" if "A" in spec.configs else None).mass * 1e3, 1
                ),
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
        print(
            "size: the largest distance across the outline (its diagonal, the hull's diameter); "
            "mass: shell plus the lead blocks of configuration A, where the object has blocks"
        )
    if args.plot is not None:
        from evtjax.report import plot_object

        for spec in library.values():
            out = args.plot / f"{spec.name}.png"
            plot_object(spec, out)
            print(f"wrote {out}", file=sys.stderr)
