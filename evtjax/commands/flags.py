"""What every subcommand shares: the checked converters of its flags (finite, in the range the
README documents, the flag's name and unit in the message), file and output checks, JSON
printing, and the true-CoM choice from --com-mm / --blocks."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from evtjax.errors import EvtjaxError, input_error
from evtjax.sim.config import (
    LIMIT_SURFACES,
    MU_G,
    MU_P,
    PRESSURE_MODELS,
    PushConfig,
    QuasistaticConfig,
)

# Ranges of the command line's numbers (README, "Commands"); the studies' fields use the same.
FRICTION_RANGE = (0.0, 5.0)  # (lo, hi]: a friction coefficient


SPEED_RANGE_MM_S = (1.0, 1000.0)


DISTANCE_RANGE_MM = (0.0, 1000.0)  # (lo, hi]: push lengths up to 1 m


POINT_LIMIT_MM = 1000.0  # |x|, |y| of a point in O


TARGET_LIMIT_MM = 2000.0  # length of a translation target


ANGLE_LIMIT_DEG = 360.0


SEED_RANGE = (0, 2**32 - 1)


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


def readable_file(path: Path, what: str = "file") -> Path:
    """An existing, readable regular file; EvtjaxError naming it otherwise. The kind is checked
    before the file is opened: opening a FIFO blocks until someone writes to it."""
    from evtjax.user_files import regular_file

    regular_file(path, what)
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read the {what} ({err.strerror or err})") from None
    return path


def existing_dirs(paths, what: str = "study directory") -> None:
    """Each path an existing directory (the store's own first check, made here before the store
    imports JAX, so a mistyped directory is one quick line)."""
    for path in paths:
        if not path.exists():
            raise EvtjaxError(f"{path}: not a {what} (no such directory)")
        if not path.is_dir():
            raise EvtjaxError(f"{path}: not a {what} (it is a file)")


FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def png_path(path: Path, flag: str) -> Path:
    """Where a --plot figure goes: FILE.png, FILE.svg or FILE.pdf as given (the suffix picks the
    format), FILE without a suffix gets .png; its folder is created and must be writable. The
    caller prints the returned path, the one written."""
    from evtjax.study.store import check_writable, ensure_dir

    expected = "a .png, .svg or .pdf file name"
    if path.name in ("", ".", ".."):  # "", "/", "dir/..": no file name to write
        raise EvtjaxError(f"{flag}: expected {expected}, got {str(path)!r}")
    if path.suffix == "":
        path = path.with_name(path.name + ".png")
    elif path.suffix.lower() not in FIGURE_SUFFIXES:
        raise EvtjaxError(f"{flag}: expected {expected}, got {str(path)!r}")
    if path.is_dir():
        raise EvtjaxError(f"{path}: is a directory, expected a figure file name ({flag})")
    folder = ensure_dir(path.parent if str(path.parent) else Path("."), "directory")
    check_writable(folder)
    return path


def output_file(path: Path, flag: str) -> Path:
    """A file a command will write: a name (not "", "/" or a directory) in a writable folder."""
    from evtjax.study.store import check_writable

    if path.name in ("", ".", "..") or path.is_dir():
        raise EvtjaxError(f"{flag}: expected a file name to write, got {str(path)!r}")
    check_writable(path.parent if str(path.parent) else Path("."))
    return path


def print_json(payload: dict) -> None:
    print(json.dumps(payload, indent=2, allow_nan=False))


def positive_float(text: str) -> float:
    """A finite number > 0 (kept for flags without a documented range of their own)."""
    return number("a positive number", 0.0, math.inf, lo_open=True)(text)


def non_negative_float(text: str) -> float:
    return number("a number >= 0", 0.0, math.inf)(text)


METHODS = ("evt", "evt1", "qp-uniform", "qp-evt", "pushnet")
REGIONLESS_METHODS = ("qp-uniform", "pushnet")  # they estimate a point, keep no CoM region


def add_estimate_flags(p, method_help: str = "") -> None:
    """The flags of `evtjax estimate` (also taken by `evtjax translate` for its estimation;
    method_help: where given, --method has no default and this ends its help)."""
    p.add_argument("--object", required=True, help="object name (see `evtjax objects`)")
    com = p.add_mutually_exclusive_group(required=False)
    com.add_argument("--com-mm", type=point_mm(), metavar="X,Y", help="true CoM in O, mm")
    com.add_argument(
        "--blocks", choices=("A", "B", "C"), help="lead-block configuration (true CoM, mass)"
    )
    p.add_argument(
        "--method",
        choices=METHODS,
        default=None if method_help else "evt",
        help="evt: Algorithm 1 with +C_n; evt1: with C_p; qp-uniform, qp-evt: the QP "
        "baselines; pushnet: the learned estimator (shipped checkpoint) on random pushes "
        + (method_help or "(default evt)"),
    )
    p.add_argument(
        "--mu-p",
        type=friction,
        default=MU_P,
        help=f"true pusher-object friction, (0, 5] ({MU_P:g})",
    )
    p.add_argument(
        "--mu-g",
        type=friction,
        default=MU_G,
        help=f"true object-ground friction, (0, 5] ({MU_G:g})",
    )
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
    add_engine_flags(p, ("mujoco", "mjx", "quasistatic", "mvt"))
    p.add_argument(
        "--pressure",
        choices=PRESSURE_MODELS,
        default="pads",
        help="ground pressure model ('uniform': the quasi-static engine only)",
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
    p.add_argument(
        "--calibration",
        type=Path,
        metavar="CALIB.json",
        help="failure rates from `evtjax calibrate`: with --target-containment, Algorithm 1 "
        "chooses each push's variant and band from them",
    )
    p.add_argument(
        "--target-containment",
        type=target_probability,
        metavar="P",
        help="with --calibration: keep the final region's containment at least P, in (0, 1), "
        "by the union bound of the per-push upper bounds",
    )


def target_probability(text: str) -> float:
    """A probability strictly between 0 and 1."""
    value = number("a probability in (0, 1)", 0.0, 1.0, lo_open=True)(text)
    if value >= 1.0:
        raise _fail("a probability in (0, 1)", text)
    return value


def calibration_flags(args, need_target: bool) -> None:
    """--calibration and --target-containment: the file readable, and (for estimate) both or
    neither; EvtjaxError naming the flag otherwise."""
    if args.target_containment is not None and args.calibration is None:
        raise EvtjaxError("--target-containment: needs --calibration CALIB.json")
    if args.calibration is None:
        return
    readable_file(args.calibration, "calibration file (--calibration)")
    if need_target and args.target_containment is None:
        raise EvtjaxError("--calibration: needs --target-containment P for estimate")
    from evtjax.calibrated import load_calibration

    load_calibration(args.calibration)  # another format or version: refused before any work
    if args.target_containment is not None and args.method in REGIONLESS_METHODS:
        raise EvtjaxError(f"--target-containment: {args.method} keeps no region (use evt or evt1)")


def true_com(spec, com_mm, blocks: str | None, flag: str = "--blocks", default: str | None = "A"):
    """The true CoM (2,) m and the lead-block configuration for mass and inertia (None: the
    shell alone), from --com-mm (a point inside the convex hull) or the configuration named by
    `flag` (`default` where the object has it; with neither, the shell's centroid). The one
    true-CoM choice of `estimate`, `translate` and `push`."""
    import numpy as np
    import shapely

    if blocks is not None and blocks not in spec.configs:
        raise EvtjaxError(
            f"command line: {flag}: {spec.name} has no lead-block configuration {blocks}; "
            f"expected one of {sorted(spec.configs) or 'none'}"
        )
    if com_mm is not None:
        com = np.asarray(com_mm, dtype=float)
        if not spec.polygon.convex_hull.buffer(1e-9).contains(shapely.Point(com)):
            raise input_error(
                "command line",
                "--com-mm",
                f"a point inside the convex hull of {spec.name}",
                f"{com[0] * 1e3:g},{com[1] * 1e3:g}",
            )
        return com, blocks
    name = blocks or (default if default in spec.configs else None)
    if name is None:
        return np.zeros(2), None
    return spec.mass_properties(name).com_xy, name


def add_engine_flags(p, engines: tuple[str, ...]) -> None:
    """--engine (the push outcomes' source) and --limit-surface (the quasi-static engine's)."""
    p.add_argument(
        "--engine",
        choices=engines,
        default=None,
        help="push outcomes: native MuJoCo, MJX, the quasi-static engine"
        + (", or the MVT itself (no simulation)" if "mvt" in engines else "")
        + "; default: the fastest simulator on this machine",
    )
    p.add_argument(
        "--limit-surface",
        choices=LIMIT_SURFACES,
        default="exact",
        help="the quasi-static engine's limit surface (default exact, from the supports)",
    )


def add_asynchrony_flag(p, when: str = "") -> None:
    """--asynchrony-mm of the two-finger pushes (`translate`, `push --jaw-contact-mm`)."""
    p.add_argument(
        "--asynchrony-mm",
        type=number("a finger asynchrony", -20.0, 20.0, unit="mm"),
        default=0.0,
        help=f"{when}finger 1 touches this much finger travel after finger 0, [-20, 20] "
        "(default 0)",
    )


def engine_push_config(args):
    """The sim.config.PushConfig the engine flags ask for."""
    return PushConfig(quasistatic=QuasistaticConfig(limit_surface=args.limit_surface))
