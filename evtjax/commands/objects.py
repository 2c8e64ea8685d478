"""`evtjax objects`: the object library (with the user's own objects) as a table or JSON, its
drawings, and `evtjax objects add NAME` to import a polygon, a PNG mask or a mesh."""

from __future__ import annotations

import sys
from pathlib import Path

from evtjax.commands.flags import number, point_mm, print_json


def add(sub) -> None:
    p = sub.add_parser(
        "objects", help="list the object library; --plot DIR draws it; add NAME imports one"
    )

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
    # With a sub-command `objects` is no leaf, which alone get the cache flags (cli): the
    # listing compiles nothing, so it runs without them.
    p.set_defaults(run=run, no_cache=False, cache_stats=False)
    actions = p.add_subparsers(dest="action", metavar="add")
    _add_parser(actions)


def _add_parser(actions) -> None:
    a = actions.add_parser(
        "add",
        help="import your own object into the user object directory (EVTJAX_OBJECTS_PATH)",
        description="Import an object from a polygon, a binary PNG mask or a mesh into the "
        "user object directory ($EVTJAX_OBJECTS_PATH, default $XDG_DATA_HOME/evtjax/objects); "
        "every command and study then takes it by name.",
    )
    a.add_argument("name", metavar="NAME", help="the object's name (a-z, 0-9, - and _)")
    source = a.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--polygon",
        metavar="POINTS|FILE",
        help='vertices in mm, "x,y;x,y;...", or a CSV (x,y per line) or JSON ([[x, y], ...]) file',
    )
    source.add_argument("--mask", type=Path, metavar="PNG", help="a binary mask, object white")
    source.add_argument("--mesh", type=Path, metavar="FILE", help="an STL/OBJ/PLY mesh in mm")
    a.add_argument(
        "--px-per-mm",
        type=number("a mask scale", 0.0, 1000.0, unit="px/mm", lo_open=True),
        help="the mask's scale, (0, 1000] px/mm (required with --mask)",
    )
    a.add_argument(
        "--footprint",
        choices=("section", "projection", "hull"),
        default="section",
        help="a mesh's outline on the table: its section at mid-height (default), its full "
        "projection, or that projection's convex hull",
    )
    mass = a.add_mutually_exclusive_group()
    mass.add_argument(
        "--mass-g",
        type=number("a mass", 0.0, 100_000.0, unit="g", lo_open=True),
        help="the object's mass, (0, 100000] g",
    )
    mass.add_argument(
        "--density-g-cm3",
        type=number("a density", 0.0, 30.0, unit="g/cm^3", lo_open=True),
        help="density, (0, 30] g/cm^3: mass from the area x thickness (a mesh: its volume)",
    )
    a.add_argument(
        "--thickness-mm",
        type=number("a thickness", 0.0, 500.0, unit="mm", lo_open=True),
        help="height, (0, 500] mm (a mesh: its own by default)",
    )
    a.add_argument(
        "--com-mm",
        type=point_mm(),
        metavar="X,Y",
        help="the CoM in the input's frame, mm (default: the centroid; a mesh: its own)",
    )
    a.set_defaults(run=run_add)


def run_add(args) -> None:
    from evtjax.errors import input_error
    from evtjax.object_import import MassInput, add_object

    # --com-mm arrives in metres (point_mm); MassInput takes the input's mm.
    com = None if args.com_mm is None else tuple(v * 1e3 for v in args.com_mm)
    if args.mask is not None and args.px_per_mm is None:
        raise input_error("command line", "--px-per-mm", "the mask's scale with --mask", "none")
    source = args.polygon or args.mask or args.mesh
    mass = MassInput(args.mass_g, args.thickness_mm, com, args.density_g_cm3)
    done = add_object(args.name, source, mass, args.px_per_mm, args.footprint)
    for warning in done.warnings:
        print(f"evtjax: warning: {warning}", file=sys.stderr)
    spec = done.spec
    print(
        f"added {spec.name}: {spec.category}, {spec.size * 1e3:.1f} mm across, "
        f"{spec.shell_mass * 1e3:.1f} g, {len(spec.edges)} edges -> {done.path}"
    )
    # Points on the command line are in O, whose origin is the outline's area centroid, not the
    # input's: say where the outline lies there, so the first --contact-mm lands on it.
    (x0, y0), (x1, y1) = spec.outline.min(axis=0) * 1e3, spec.outline.max(axis=0) * 1e3
    print(
        f"  in O (origin at its area centroid, the frame of --contact-mm and --com-mm) it spans "
        f"x {x0:.1f} to {x1:.1f} mm, y {y0:.1f} to {y1:.1f} mm"
    )


def run(args) -> None:
    from evtjax.objects import load_library, user_objects_dir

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
                "user": spec.source.parent == user_objects_dir(),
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
                + ("  (yours)" if r["user"] else "")
            )
        print(
            "size: the largest distance across the outline (its diagonal, the hull's diameter); "
            "mass: shell plus the lead blocks of configuration A, where the object has blocks; "
            f"yours: from {user_objects_dir()} (evtjax objects add)"
        )
    if args.plot is not None:
        from evtjax.report import plot_object

        for spec in library.values():
            out = args.plot / f"{spec.name}.png"
            plot_object(spec, out)
            print(f"wrote {out}", file=sys.stderr)
