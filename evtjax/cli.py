"""`evtjax` command line: one subcommand per job, all in the object frame, mm and degrees.

Each subcommand has an `_add_<name>` function that declares its flags and a `_run_<name>`
function that does the work; heavy imports happen inside `_run_*` so `evtjax --help` is quick.
Every number is checked where it is parsed (finite, in the range the README documents, the flag's
own name and unit in the message) and every path before any work starts, so a user's mistake
prints one line and exits with status 2, before anything is simulated or compiled.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from evtjax.errors import EvtjaxError

# Ranges of the command line's numbers (README, "Commands"); the studies' fields use the same.
FRICTION_RANGE = (0.0, 5.0)  # (lo, hi]: a friction coefficient
SPEED_RANGE_MM_S = (1.0, 1000.0)
DISTANCE_RANGE_MM = (0.0, 1000.0)  # (lo, hi]: push lengths up to 1 m
POINT_LIMIT_MM = 1000.0  # |x|, |y| of a point in O
TARGET_LIMIT_MM = 2000.0  # length of a translation target
ANGLE_LIMIT_DEG = 360.0
SEED_RANGE = (0, 2**32 - 1)


class CommandLineError(Exception):
    """A flag argparse refused; the message is the whole line to print."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the usage is one `--help` away) raised, not exited, so
    `main` returns 2 for them like for every other mistake."""

    def error(self, message):
        raise CommandLineError(f"{self.prog}: error: {message} (see {self.prog} --help)")


def _fail(expected: str, text: str):
    return argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")


def _interval(lo: float, hi: float, lo_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"


def number(what: str, lo: float, hi: float, unit: str = "", lo_open: bool = False):
    """A converter for a finite number in [lo, hi] ((lo, hi] with lo_open); `what` and `unit`
    make the message, e.g. 'expected a push distance in (0, 1000] mm, got '1e7''."""
    expected = f"{what} in {_interval(lo, hi, lo_open)}{' ' + unit if unit else ''}"

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise _fail(expected, text) from None
        if not (math.isfinite(value) and (lo < value if lo_open else lo <= value) and value <= hi):
            raise _fail(expected, text)
        return value

    convert.__name__ = what  # argparse names the type in some messages
    return convert


def count(what: str, lo: int, hi: int):
    """A converter for a whole number in [lo, hi]."""
    expected = f"at least {lo} and at most {hi:,} ({what}, a whole number)"

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise _fail(expected, text) from None
        if not lo <= value <= hi:
            raise _fail(expected, text)
        return value

    convert.__name__ = what
    return convert


def count_list(what: str, lo: int, hi: int):
    """A converter for 'N,N,...' of whole numbers in [lo, hi] (e.g. `--mjx-batches`)."""
    one = count(what, lo, hi)
    expected = f"a comma-separated list of whole numbers from {lo} to {hi:,} ({what})"

    def convert(text: str) -> list[int]:
        items = [t.strip() for t in text.split(",")]
        if not items or not all(items):
            raise _fail(expected, text)
        try:
            return [one(t) for t in items]
        except argparse.ArgumentTypeError:
            raise _fail(expected, text) from None

    convert.__name__ = what
    return convert


def point_mm(limit_mm: float = POINT_LIMIT_MM, length: bool = False):
    """A converter for 'X,Y' in mm → (x, y) in metres; finite, each coordinate (or, with
    `length`, the vector's length) at most limit_mm."""
    bound = f"of length at most {limit_mm:g} mm" if length else f"with |X|, |Y| <= {limit_mm:g}"
    expected = f"X,Y in mm (e.g. 10,-5) {bound}"

    def convert(text: str) -> tuple[float, float]:
        try:
            x, y = (float(v) for v in text.split(","))
        except ValueError:
            raise _fail(expected, text) from None
        ok = math.isfinite(x) and math.isfinite(y)
        ok = ok and (math.hypot(x, y) <= limit_mm if length else max(abs(x), abs(y)) <= limit_mm)
        if not ok:
            raise _fail(expected, text)
        return x * 1e-3, y * 1e-3

    convert.__name__ = "X,Y"
    return convert


parse_point_mm = point_mm()  # 'X,Y' in mm → (x, y) in metres

friction = number("a friction coefficient", *FRICTION_RANGE, lo_open=True)
speed_mm_s = number("a speed", *SPEED_RANGE_MM_S, unit="mm/s")
distance_mm = number("a push distance", *DISTANCE_RANGE_MM, unit="mm", lo_open=True)
angle_deg = number("an angle", -ANGLE_LIMIT_DEG, ANGLE_LIMIT_DEG, unit="deg")
seed = count("a seed", *SEED_RANGE)
d_e_mm = number("a contact error bound", 0.0, 50.0, unit="mm")
theta_e_deg = number("a direction error bound", 0.0, 45.0, unit="deg")
delta_deg = number("a normal error bound", 0.0, 45.0, unit="deg")
px_per_mm = number("a camera scale", 0.25, 20.0, unit="px/mm")


# A negative first coordinate ("-60,0") or a number argparse does not take for one ("-1e3") reads
# as an option to argparse; joined to its flag ("--contact-mm=-60,0") it is a value.
_NEGATIVE_VALUE = re.compile(r"-(\d|\.\d|inf|nan)", re.IGNORECASE)


def join_negative_values(argv: list[str]) -> list[str]:
    """`--flag -60,0` → `--flag=-60,0` for every `--flag` (values only: never after `--`)."""
    out: list[str] = []
    for i, token in enumerate(argv):
        if token == "--":
            return out + argv[i:]
        previous = out[-1] if out else ""
        if _NEGATIVE_VALUE.match(token) and previous.startswith("--") and "=" not in previous:
            out[-1] = f"{previous}={token}"
        else:
            out.append(token)
    return out


# ---------------------------------------------------------------------------------------------
# Paths: checked before any work, each problem one line naming the path


def readable_file(path: Path, what: str = "file") -> Path:
    """An existing, readable regular file; EvtjaxError naming it otherwise."""
    try:
        with open(path, "rb") as f:
            f.read(1)
    except FileNotFoundError:
        raise EvtjaxError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise EvtjaxError(f"{path}: is a directory, expected a {what}") from None
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read the {what} ({err.strerror or err})") from None
    if not path.is_file():
        raise EvtjaxError(f"{path}: not a regular file, expected a {what}")
    return path


def png_path(path: Path, flag: str) -> Path:
    """Where a --plot PNG goes: FILE.png as given, FILE without a suffix gets .png; its folder is
    created and must be writable. The caller prints the returned path, the one written."""
    from evtjax.study import check_writable, ensure_dir

    if path.suffix == "":
        path = path.with_name(path.name + ".png")
    elif path.suffix.lower() != ".png":
        raise EvtjaxError(f"{flag}: expected a .png file name, got {str(path)!r}")
    if path.is_dir():
        raise EvtjaxError(f"{path}: is a directory, expected a PNG file name ({flag})")
    folder = ensure_dir(path.parent if str(path.parent) else Path("."), "directory")
    check_writable(folder)
    return path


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

    if args.plot is not None:
        from evtjax.study import check_writable, ensure_dir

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
        print("mass: shell plus the lead blocks of configuration A, where the object has blocks")
    if args.plot is not None:
        from evtjax.report import plot_object

        for spec in library.values():
            out = args.plot / f"{spec.name}.png"
            plot_object(spec, out)
            print(f"wrote {out}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# estimate


def positive_float(text: str) -> float:
    """A finite number > 0 (kept for flags without a documented range of their own)."""
    return number("a positive number", 0.0, math.inf, lo_open=True)(text)


def non_negative_float(text: str) -> float:
    return number("a number >= 0", 0.0, math.inf)(text)


METHODS = ("evt", "evt1", "qp-uniform", "qp-evt")


def add_estimate_flags(p) -> None:
    """The flags of `evtjax estimate` (also taken by `evtjax translate` for its estimation)."""
    p.add_argument("--object", required=True, help="object name (see `evtjax objects`)")
    com = p.add_mutually_exclusive_group(required=False)
    com.add_argument("--com-mm", type=point_mm(), metavar="X,Y", help="true CoM in O, mm")
    com.add_argument(
        "--blocks", choices=("A", "B", "C"), help="lead-block configuration (true CoM, mass)"
    )
    p.add_argument(
        "--method",
        choices=METHODS,
        default="evt",
        help="evt: Algorithm 1 with +C_n; evt1: with C_p",
    )
    p.add_argument("--mu-p", type=friction, default=0.8, help="true pusher-object friction, (0, 5]")
    p.add_argument("--mu-g", type=friction, default=0.4, help="true object-ground friction, (0, 5]")
    p.add_argument(
        "--d-e-mm", type=d_e_mm, default=2.0, help="assumed contact error bound, [0, 50] mm"
    )
    p.add_argument(
        "--theta-e-deg",
        type=theta_e_deg,
        default=3.0,
        help="assumed direction error bound, [0, 45] deg",
    )
    p.add_argument(
        "--pushes", type=count("pushes", 1, 64), default=8, help="most pushes (T of Alg. 1), 1-64"
    )
    p.add_argument("--seed", type=seed, default=0, help="PRNG seed, 0 to 2^32-1")
    p.add_argument(
        "--engine",
        choices=("mujoco", "mjx", "mvt"),
        default=None,
        help="push outcomes: native MuJoCo, MJX, or the MVT itself (no simulation); "
        "default: the fastest simulator on this machine",
    )
    p.add_argument(
        "--pressure", choices=("pads", "corners"), default="pads", help="ground pressure model"
    )
    p.add_argument("--speed-mm-s", type=speed_mm_s, default=50.0, help="push speed, [1, 1000] mm/s")
    p.add_argument(
        "--px-per-mm", type=px_per_mm, default=2.0, help="camera scale for perception, [0.25, 20]"
    )
    p.add_argument(
        "--exact-normals",
        action="store_true",
        help="skip perception: candidates on the true outline with exact normals",
    )


def _add_estimate(sub) -> None:
    p = sub.add_parser("estimate", help="estimate one object's CoM by pushing (Algorithm 1)")
    add_estimate_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, metavar="FILE", help="draw the regions and pushes (PNG)")
    p.set_defaults(run=_run_estimate)


def _run_estimate(args) -> None:
    from evtjax.estimate import run_single_estimate
    from evtjax.objects import get_object

    get_object(args.object)  # a typo in the name is refused before perception starts
    plot = None if args.plot is None else png_path(args.plot, "--plot")
    result = run_single_estimate(args)
    if plot is not None:
        from evtjax.report import plot_estimate

        plot_estimate(result, plot)
        print(f"wrote {plot}", file=sys.stderr)
    summary = result.summary()
    if args.json:
        print_json(summary)
        return
    print(
        f"{args.object}: {args.method}, true CoM ({summary['true_com_mm'][0]:.1f}, "
        f"{summary['true_com_mm'][1]:.1f}) mm, mu_p {args.mu_p:g}"
    )
    print(
        f"{'push':>4} {'contact mm':>16} {'dir deg':>8} {'dtheta deg':>10} {'area mm2':>9} "
        f"{'error mm':>8} contained"
    )
    for i, rec in enumerate(summary["pushes"], 1):
        x, y = rec["contact_mm"]
        dth = "—" if rec["dtheta_deg"] is None else f"{rec['dtheta_deg']:.2f}"
        print(
            f"{i:>4} ({x:7.1f},{y:7.1f}) {rec['direction_deg']:8.1f} {dth:>10} "
            f"{rec['area_mm2']:9.1f} {rec['error_mm']:8.2f} {rec['contained']}"
        )
    ex, ey = summary["estimate_mm"]
    print(
        f"estimate ({ex:.1f}, {ey:.1f}) mm, error {summary['error_mm']:.2f} mm, "
        f"contained {summary['contained']}"
    )


# ---------------------------------------------------------------------------------------------
# run, report, merge


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run a study (TOML) into a results directory, then report")
    p.add_argument("study", type=Path, help="the study file, e.g. studies/quick.toml")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="results directory; an existing one is resumed from its finished chunks",
    )
    p.add_argument(
        "--chunks", metavar="A:B", help="run only chunks A..B-1 (half-open, like a slice)"
    )
    p.add_argument("--no-report", action="store_true", help="skip the report at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_run)


def _run_run(args) -> None:
    from evtjax.report import write_report
    from evtjax.study import (
        check_run_dir,
        is_complete,
        load_studies,
        locked,
        parse_chunks,
        run_study,
    )

    studies = load_studies(args.study)  # the whole file is validated before anything is written
    suite = studies[0].part
    if suite and args.chunks is not None:
        raise EvtjaxError(
            f"{args.study}: --chunks applies to single studies, not to a file of parts"
        )
    ranges = [parse_chunks(args.chunks, study.n_chunks) for study in studies]
    complete = True
    fresh = []
    # The lock also proves --out writable before the first chunk is computed.
    with locked(args.out):
        for study in studies:
            check_run_dir(study, args.out / study.name if suite else args.out)
        if suite:
            from evtjax.study import write_suite_index

            write_suite_index(args.out, studies)
        for study, chunks in zip(studies, ranges, strict=True):
            out = args.out / study.name if suite else args.out
            clipped = (
                f" (chunk_size {study.chunk_size_requested} clipped to the trials)"
                if study.chunk_size_requested not in (None, study.chunk_size)
                else ""
            )
            print(
                f"study {study.name}: {study.experiment}, {len(study.objects)} objects x "
                f"{study.trials} trials, {study.n_chunks} chunks of {study.chunk_size}{clipped}",
                file=sys.stderr,
            )
            manifest = run_study(
                study,
                out,
                chunks=chunks,
                progress=not args.quiet,
                on_repair=lambda line: print(line, file=sys.stderr),
            )
            done = len(manifest["chunks_done"])
            complete &= is_complete(manifest)
            print(f"{done}/{study.n_chunks} chunks done in {out}", file=sys.stderr)
            if suite and not args.no_report and done:
                write_report(out)
                fresh.append(out)
        if not args.no_report:
            path = write_report(args.out, fresh_parts=tuple(fresh))
            note = "" if complete else " (partial: not every chunk is done)"
            print(f"wrote {path}{note}", file=sys.stderr)


def _add_report(sub) -> None:
    p = sub.add_parser(
        "report", help="write DIR/report.md and its figures from a results directory"
    )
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
    rows = sum(manifest["chunks"][str(c)]["rows"] for c in manifest["chunks_done"])
    print(
        f"{out}: {len(manifest['chunks_done'])}/{manifest['n_chunks']} chunks, {rows} trials",
        file=sys.stderr,
    )


# ---------------------------------------------------------------------------------------------
# replay


def _add_replay(sub) -> None:
    p = sub.add_parser(
        "replay", help="real MIT pushes through the MVT vote and the CoM-region update (issue 7)"
    )
    p.add_argument(
        "paths",
        type=Path,
        nargs="+",
        metavar="PATH",
        help="raw recordings (motion_surface=...json) and real_push_endpoints_*.json",
    )
    p.add_argument(
        "--mu-p",
        type=number("an assumed friction coefficient mu_p", *FRICTION_RANGE, lo_open=True),
        default=0.25,
        help="assumed pusher-object friction for the vote, (0, 5] (default 0.25)",
    )
    p.add_argument(
        "--d-e-mm", type=d_e_mm, default=2.0, help="contact bound d_e, [0, 50] mm (default 2)"
    )
    p.add_argument(
        "--theta-e-deg",
        type=theta_e_deg,
        default=3.0,
        help="push-direction bound theta_e, [0, 45] deg (default 3)",
    )
    p.add_argument(
        "--delta-deg",
        type=delta_deg,
        default=1.0,
        help="assumed normal error delta, [0, 45] deg (default 1)",
    )
    p.add_argument(
        "--sim-sample",
        type=count("pushes per file", 0, 100_000),
        default=100,
        metavar="N",
        help="simulate up to N non-corner pushes per file on a grid of pressure models "
        "and frictions (default 100; 0 skips the simulation)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_run_replay)


def _run_replay(args) -> None:
    import math

    from evtjax.replay import format_report, replay_report, unique_paths

    for path in args.paths:
        readable_file(path, "replay file")
    # replay_report leaves repeats out too, and lists them in its JSON.
    _, duplicates = unique_paths(args.paths)
    if duplicates:
        print(
            f"evtjax replay: {len(duplicates)} duplicate path(s) read once: "
            + ", ".join(str(d) for d in duplicates),
            file=sys.stderr,
        )
    report = replay_report(
        args.paths,
        mu_p=args.mu_p,
        d_e=args.d_e_mm * 1e-3,
        theta_e=math.radians(args.theta_e_deg),
        delta=math.radians(args.delta_deg),
    )
    if args.sim_sample:
        from evtjax.replay import sim_to_real_report

        report["sim_to_real"] = sim_to_real_report(args.paths, n_per_file=args.sim_sample)
    if args.json:
        print_json(report)
    else:
        print(format_report(report))
        if args.sim_sample:
            from evtjax.replay import format_sim_report

            print(format_sim_report(report["sim_to_real"]))


# ---------------------------------------------------------------------------------------------
# push


def _add_push(sub) -> None:
    p = sub.add_parser("push", help="simulate one straight-line push, all in the object frame")
    p.add_argument("--object", required=True, help="object name (see `evtjax objects`)")
    p.add_argument(
        "--contact-mm",
        type=point_mm(),
        required=True,
        metavar="X,Y",
        help="contact point; projected onto the outline (at most 5 mm away)",
    )
    p.add_argument(
        "--direction-deg",
        type=angle_deg,
        help="push direction from +x, counter-clockwise, [-360, 360] (default: inward normal)",
    )
    p.add_argument(
        "--com-mm",
        type=point_mm(),
        metavar="X,Y",
        help="true CoM (default: the outline centroid)",
    )
    p.add_argument(
        "--config", help="lead-block configuration for mass and inertia (default: the shell alone)"
    )
    p.add_argument(
        "--mu-p", type=friction, default=0.4, help="pusher-object friction, (0, 5] (0.4)"
    )
    p.add_argument(
        "--mu-g", type=friction, default=0.4, help="object-ground friction, (0, 5] (0.4)"
    )
    p.add_argument(
        "--speed-mm-s", type=speed_mm_s, default=50.0, help="finger speed, [1, 1000] mm/s (50)"
    )
    p.add_argument(
        "--distance-mm", type=distance_mm, default=50.0, help="push distance, (0, 1000] mm (50)"
    )
    p.add_argument(
        "--pressure",
        choices=("corners", "pads"),
        default="pads",
        help="ground pressure model (default pads)",
    )
    p.add_argument(
        "--engine",
        choices=("mjx", "mujoco"),
        help="physics engine (default: mujoco on CPU, mjx on an accelerator)",
    )
    p.add_argument("--json", action="store_true", help="print the outcome as JSON")
    p.set_defaults(run=_run_push)


def _run_push(args) -> None:
    import numpy as np
    from shapely.geometry import Point

    from evtjax import physics
    from evtjax.errors import input_error
    from evtjax.objects import get_object
    from evtjax.scene import SceneConfig, build_scene

    spec = get_object(args.object)
    if args.config is not None and args.config not in spec.configs:
        raise input_error(
            "command line",
            "--config",
            f"a lead-block configuration of {spec.name} ({', '.join(sorted(spec.configs)) or 'none'})",
            args.config,
        )
    scene = build_scene(spec, SceneConfig(pressure=args.pressure))
    contact, normal = physics.snap_to_outline(scene, args.contact_mm)
    if args.direction_deg is None:
        direction = normal
    else:
        a = math.radians(args.direction_deg)
        direction = np.array([math.cos(a), math.sin(a)])
    com = np.zeros(2) if args.com_mm is None else np.asarray(args.com_mm)
    if not spec.polygon.convex_hull.buffer(1e-9).contains(Point(com)):
        raise input_error(
            "command line",
            "--com-mm",
            "a CoM inside the object's convex hull",
            f"{com[0] * 1e3:g},{com[1] * 1e3:g}",
        )
    params = physics.make_params(
        spec,
        1,
        config=args.config,
        com=com,
        mu_p=args.mu_p,
        mu_g=args.mu_g,
        speed=args.speed_mm_s * 1e-3,
    )
    pushes = physics.finger_pushes(contact[None], direction[None], distance=args.distance_mm * 1e-3)
    engine = args.engine or physics.default_engine()
    out = physics.push(scene, params, pushes, engine=engine)
    row = {
        "object": spec.name,
        "engine": engine,
        "pressure": args.pressure,
        "contact_mm": [round(float(v) * 1e3, 3) for v in np.asarray(out.contact)[0]],
        "direction_deg": round(math.degrees(math.atan2(*np.asarray(out.direction)[0][::-1])), 3),
        "com_mm": [round(float(v) * 1e3, 3) for v in com],
        "dtheta_deg": round(math.degrees(float(out.dtheta[0])), 3),
        "dx_mm": round(float(out.displacement[0, 0]) * 1e3, 3),
        "dy_mm": round(float(out.displacement[0, 1]) * 1e3, 3),
        "initial_sense": int(out.initial_sense[0]),
        "slid_mm": round(float(out.slid[0]) * 1e3, 3),
        "touched": bool(out.touched[0]),
        "contact_lost": bool(out.contact_lost[0]),
        "max_penetration_mm": round(float(out.max_penetration[0]) * 1e3, 4),
        "broken": bool(out.broken[0]),
        "at_rest": bool(out.at_rest[0]),
    }
    if args.json:
        print_json(row)
        return
    print(
        f"{spec.name}: push at ({row['contact_mm'][0]:.1f}, {row['contact_mm'][1]:.1f}) mm, "
        f"{row['direction_deg']:.1f} deg, {args.speed_mm_s:g} mm/s, {engine}, {args.pressure}"
    )
    print(
        f"  dtheta {row['dtheta_deg']:+.2f} deg, displacement ({row['dx_mm']:+.2f}, "
        f"{row['dy_mm']:+.2f}) mm, initial sense {row['initial_sense']:+d}, "
        f"slid {row['slid_mm']:+.2f} mm"
    )
    print(
        f"  contact lost {row['contact_lost']}, max penetration "
        f"{row['max_penetration_mm']:.3f} mm, broken {row['broken']}"
    )


# ---------------------------------------------------------------------------------------------
# translate


def _add_translate(sub) -> None:
    p = sub.add_parser(
        "translate",
        help="estimate the CoM region (or read one), plan pure translations with the modified "
        "ZMTEP and execute them with the two-finger pusher",
        description="Estimates the CoM region with `evtjax estimate`'s flags (unless "
        "--region-from gives one), plans one or two two-finger pushes to --target-mm, and "
        "executes them in simulation (--engine mvt: estimate with the MVT, execute with the "
        "default simulator). --speed-mm-s and --mu-p apply to both stages.",
    )
    add_estimate_flags(p)
    p.add_argument(
        "--target-mm",
        type=point_mm(TARGET_LIMIT_MM, length=True),
        required=True,
        metavar="DX,DY",
        help="target displacement of the object, in O at its canonical pose",
    )
    p.add_argument(
        "--region-from",
        type=Path,
        metavar="FILE",
        help="take the CoM region from this JSON's region_mm (e.g. `evtjax estimate --json`) "
        "instead of estimating it",
    )
    p.add_argument(
        "--asynchrony-mm",
        type=number("a finger asynchrony", -20.0, 20.0, unit="mm"),
        default=0.0,
        help="finger 1 touches this much finger travel after finger 0, [-20, 20] (default 0)",
    )
    p.add_argument(
        "--max-stroke-mm",
        type=number("a jaw opening", 10.0, 500.0, unit="mm"),
        default=85.0,
        help="widest jaw opening, [10, 500] mm (default 85)",
    )
    p.add_argument(
        "--cosine-threshold",
        type=number("a cosine threshold (1 - cos)", 0.0, 1.0),
        default=0.005,
        help="one push when a stable direction is this close to the target (1 - cos), [0, 1]",
    )
    p.add_argument(
        "--pairs",
        type=count("contact pairs", 1, 1 << 16),
        default=4096,
        help="contact pairs to evaluate, 1-65536",
    )
    p.add_argument(
        "--limits",
        choices=("normal", "friction"),
        default="normal",
        help="force limits: the normal bounds (paper) or the friction cone narrowed by delta",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, metavar="FILE", help="draw the directions and plan (PNG)")
    p.set_defaults(run=_run_translate)


def _run_translate(args) -> None:
    from evtjax.objects import get_object
    from evtjax.translate import plot_translation, run_cli

    get_object(args.object)
    if args.region_from is not None:
        readable_file(args.region_from, "region file (--region-from)")
    plot = None if args.plot is None else png_path(args.plot, "--plot")
    summary, spec, stable, plan = run_cli(args)
    if plot is not None:
        plot_translation(spec, stable, plan, plot)
        print(f"wrote {plot}", file=sys.stderr)
    if args.json:
        print_json(summary)
        return
    print(
        f"{spec.name}: target ({summary['target_mm'][0]:.1f}, {summary['target_mm'][1]:.1f}) mm, "
        f"{summary['n_configurations']} stable configurations, {summary['n_directions']} "
        f"directions, spans R^2: {summary['spans_plane']}"
    )
    for i, push in enumerate(summary["plan"]):
        print(
            f"  push {i + 1}: {push['direction_deg']:7.1f} deg, {push['distance_mm']:6.1f} mm, "
            f"stroke {push['width_mm']:.1f} mm, Eq. 5 {push['friction_condition_ok']}; relative "
            f"to the pusher {summary['relative_translation_mm'][i]:.2f} mm, "
            f"{summary['relative_rotation_deg'][i]:+.2f} deg"
        )
    print(
        f"  against the target: {summary['translation_error_mm']:.2f} mm, "
        f"{summary['rotation_error_deg']:+.2f} deg"
    )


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
    parser = Parser(
        prog="evtjax",
        description="How often do the Extended Voting Theorems and the modified ZMTEP hold?",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_objects(sub)
    _add_estimate(sub)
    _add_run(sub)
    _add_report(sub)
    _add_merge(sub)
    _add_replay(sub)
    _add_push(sub)
    _add_translate(sub)
    _add_bench(sub)
    return parser


def _os_error_line(err: OSError) -> str:
    """An OSError no check caught (a disk filling up, a file vanishing): still one line that
    names the path."""
    where = err.filename if err.filename is not None else "file system"
    return f"{where}: {err.strerror or err}"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(join_negative_values(argv))
    except CommandLineError as err:
        print(err, file=sys.stderr)
        return 2
    try:
        args.run(args)
    except EvtjaxError as err:
        print(f"evtjax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"evtjax {args.command}: error: {_os_error_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"evtjax {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
