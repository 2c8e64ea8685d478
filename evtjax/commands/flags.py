"""What every subcommand shares: the checked converters of its flags (finite, in the range the
README documents, the flag's name and unit in the message), the quantities' flags, JSON printing, and
the true-CoM choice from --com-mm / --blocks. The file checks live in commands.files (named here
too), the engine flags and those of one simulated trial in commands.trial_flags."""

from __future__ import annotations

import argparse
import json
import math
from typing import TYPE_CHECKING

from evtjax import quantities
from evtjax.commands.files import (  # noqa: F401  (the commands import them from here)
    FIGURE_SUFFIXES,
    existing_dirs,
    output_file,
    png_path,
    readable_file,
)

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy as np

# Ranges of the command line's numbers that no study field shares (those are evtjax.quantities).
FRICTION_RANGE = (quantities.MU_P.lo, quantities.MU_P.hi)
POINT_LIMIT_MM = 1000.0  # |x|, |y| of a point in O
TARGET_LIMIT_MM = 2000.0  # length of a translation target
ANGLE_LIMIT_DEG = 360.0
SEED_RANGE = (0, 2**32 - 1)


def _fail(expected: str, text: str):
    return argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")


def _interval(lo: float, hi: float, lo_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"


def number(
    what: str, lo: float, hi: float, unit: str = "", lo_open: bool = False
) -> Callable[[str], float]:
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
    convert.bounds = (lo, hi, lo_open, unit)  # tests/test_quantities.py reads them
    return convert


def count(what: str, lo: int, hi: int) -> Callable[[str], int]:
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
    convert.bounds = (lo, hi, False, "")
    return convert


def count_list(what: str, lo: int, hi: int) -> Callable[[str], list[int]]:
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


def point_mm(
    limit_mm: float = POINT_LIMIT_MM, length: bool = False
) -> Callable[[str], tuple[float, float]]:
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


def quantity_type(q: quantities.Quantity) -> Callable[[str], float]:
    """The converter of a quantity's flag: its range and unit, in the message too."""
    if q.integer:
        return count(q.what, int(q.lo), int(q.hi))
    return number(q.what, q.lo, q.hi, unit=q.unit, lo_open=q.lo_open)


def quantity_flag(p, q: quantities.Quantity, help: str, default_text: str = "", **kwargs) -> None:
    """The flag of a quantity (evtjax.quantities): its converter and default, its range and
    default at the end of the help (default_text: what a default of None means); kwargs go to
    add_argument (metavar, or a default of the command's own where one says why)."""
    default = kwargs.pop("default", q.default)
    shown = default_text or ("" if default is None else f"default {default:g}")
    p.add_argument(
        q.flag,
        type=quantity_type(q),
        default=default,
        help=f"{help}, {q.range_text}" + (f" ({shown})" if shown else ""),
        **kwargs,
    )


friction = quantity_type(quantities.MU_P)
speed_mm_s = quantity_type(quantities.SPEED)
distance_mm = quantity_type(quantities.DISTANCE)
angle_deg = number("an angle", -ANGLE_LIMIT_DEG, ANGLE_LIMIT_DEG, unit="deg")
seed = count("a seed", *SEED_RANGE)
d_e_mm = quantity_type(quantities.D_E)
theta_e_deg = quantity_type(quantities.THETA_E)
delta_deg = quantity_type(quantities.DELTA)
px_per_mm = quantity_type(quantities.PX_PER_MM)


def print_json(payload: dict) -> None:
    print(json.dumps(payload, indent=2, allow_nan=False))


def true_com(
    spec, com_mm, blocks: str | None, flag: str = "--blocks", default: str | None = "A"
) -> tuple[np.ndarray, str | None]:
    """evtjax.objects.true_com from --com-mm (m, as the flag converts it) or the configuration
    named by `flag`, its messages naming the flags: the true CoM of `estimate`, `translate`
    and `push`, checked before any work starts."""
    from evtjax.objects import true_com as choose

    return choose(
        spec, com_mm, blocks, default=default, source="command line", fields=("--com-mm", flag)
    )


def add_asynchrony_flag(p, when: str = "") -> None:
    """--asynchrony-mm of the two-finger pushes (`translate`, `push --jaw-contact-mm`)."""
    quantity_flag(
        p, quantities.ASYNCHRONY, f"{when}finger 1 touches this much finger travel after finger 0"
    )
