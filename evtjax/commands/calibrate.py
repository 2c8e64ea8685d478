"""`evtjax calibrate`: binned failure counts and their upper bounds from finished runs."""

from __future__ import annotations

import sys
from pathlib import Path


def add(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="failure rates of each rule, binned by what the algorithm knows, from finished runs",
        description="Reads finished single_push, friction_condition and translation runs and "
        "writes the binned failure counts of each rule with one-sided 95% Clopper-Pearson upper "
        "bounds (monotone where the theory says the rate only grows), for `evtjax estimate "
        "--calibration` and `evtjax translate --calibration`.",
    )
    p.add_argument(
        "run_dirs",
        type=Path,
        nargs="+",
        metavar="RUN_DIR",
        help="finished `evtjax run` directories of single_push, friction_condition or "
        "translation studies (for example the parts of studies/calibration.toml)",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="CALIB.json",
        help="the calibration file to write (JSON), for --calibration of estimate and translate",
    )
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.commands.flags import existing_dirs

    existing_dirs(args.run_dirs)

    from evtjax.calibration import calibrate, write_calibration
    from evtjax.commands.flags import output_file

    output_file(args.out, "--out")
    calib = calibrate(args.run_dirs)
    write_calibration(args.out, calib)
    for rule, bins in calib["rules"].items():
        n = sum(b["n"] for b in bins)
        k = sum(b["failures"] for b in bins)
        filled = sum(b["n"] > 0 for b in bins)
        print(f"{rule}: {k}/{n} failures in {filled} bins with trials")
    print(f"wrote {args.out}", file=sys.stderr)
