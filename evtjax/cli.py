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
# run, report, merge


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run a study (TOML) into a results directory, then report")
    p.add_argument("study", type=Path, help="the study file, e.g. studies/quick.toml")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="results directory; an existing one is resumed from its finished chunks")
    p.add_argument("--chunks", metavar="A:B", help="run only chunks A..B-1 (half-open, like a slice)")
    p.add_argument("--no-report", action="store_true", help="skip the report at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_run)


def _run_run(args) -> None:
    from evtjax.report import write_report
    from evtjax.study import is_complete, load_study, parse_chunks, run_study

    study = load_study(args.study)  # the whole file is validated before anything is written
    chunks = parse_chunks(args.chunks, study.n_chunks)
    print(f"study {study.name}: {study.experiment}, {len(study.objects)} objects x {study.trials} trials, "
          f"{study.n_chunks} chunks of {study.chunk_size}", file=sys.stderr)
    manifest = run_study(study, args.out, chunks=chunks, progress=not args.quiet)
    done = len(manifest["chunks_done"])
    print(f"{done}/{study.n_chunks} chunks done in {args.out}", file=sys.stderr)
    if not args.no_report and done:
        path = write_report(args.out)
        note = "" if is_complete(manifest) else " (partial: not every chunk is done)"
        print(f"wrote {path}{note}", file=sys.stderr)


def _add_report(sub) -> None:
    p = sub.add_parser("report", help="write DIR/report.md and its figures from a results directory")
    p.add_argument("dir", type=Path)
    p.set_defaults(run=_run_report)


def _run_report(args) -> None:
    from evtjax.report import write_report

    print(f"wrote {write_report(args.dir)}", file=sys.stderr)


def _add_merge(sub) -> None:
    p = sub.add_parser("merge", help="gather chunks of one study run in several directories")
    p.add_argument("dirs", type=Path, nargs="+", metavar="DIR")
    p.add_argument("--out", type=Path, help="target directory (default: the first DIR)")
    p.set_defaults(run=_run_merge)


def _run_merge(args) -> None:
    from evtjax.study import merge_runs

    out = args.out or args.dirs[0]
    manifest = merge_runs(args.dirs, out)
    print(f"{out}: {len(manifest['chunks_done'])}/{manifest['n_chunks']} chunks", file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# replay


def _add_replay(sub) -> None:
    p = sub.add_parser(
        "replay", help="real MIT pushes through the MVT vote and the CoM-region update (issue 7)"
    )
    p.add_argument("paths", type=Path, nargs="+", metavar="PATH",
                   help="raw recordings (motion_surface=...json) and real_push_endpoints_*.json")
    p.add_argument("--mu-p", type=float, default=0.25,
                   help="assumed pusher-object friction for the vote (default 0.25)")
    p.add_argument("--d-e-mm", type=float, default=2.0, help="contact bound d_e (default 2 mm)")
    p.add_argument("--theta-e-deg", type=float, default=3.0,
                   help="push-direction bound theta_e (default 3 deg)")
    p.add_argument("--delta-deg", type=float, default=1.0,
                   help="assumed normal error delta (default 1 deg)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_run_replay)


def _run_replay(args) -> None:
    import math

    from evtjax.replay import format_report, replay_report

    report = replay_report(
        args.paths,
        mu_p=args.mu_p,
        d_e=args.d_e_mm * 1e-3,
        theta_e=math.radians(args.theta_e_deg),
        delta=math.radians(args.delta_deg),
    )
    if args.json:
        print_json(report)
    else:
        print(format_report(report))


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
    _add_run(sub)
    _add_report(sub)
    _add_merge(sub)
    _add_replay(sub)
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
