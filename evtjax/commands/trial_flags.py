"""The flags of one simulated trial, shared by `evtjax estimate` and `evtjax translate` (the true
quantities, the engine, the estimator's assumptions, perception and calibration), their checks
before any work starts, and the typed settings of evtjax.pipeline they turn into; the engine
flags also serve `push` and `replay`."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from evtjax import quantities
from evtjax.commands.flags import (
    number,
    point_mm,
    quantity_flag,
    readable_file,
    seed,
)
from evtjax.errors import EvtjaxError
from evtjax.sim.config import (
    LIMIT_SURFACES,
    PRESSURE_MODELS,
    PUSH_SOURCES,
    PushConfig,
    QuasistaticConfig,
)

if TYPE_CHECKING:
    from evtjax.pipeline import EstimateSettings, TranslateSettings, Trial

METHODS = ("evt", "evt1", "qp-uniform", "qp-evt", "pushnet")
REGIONLESS_METHODS = ("qp-uniform", "pushnet")  # they estimate a point, keep no CoM region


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


def engine_push_config(args) -> PushConfig:
    """The sim.config.PushConfig the engine flags ask for."""
    return PushConfig(quasistatic=QuasistaticConfig(limit_surface=args.limit_surface))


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
    quantity_flag(p, quantities.MU_P, "true pusher-object friction")
    quantity_flag(p, quantities.MU_G, "true object-ground friction")
    quantity_flag(p, quantities.D_E, "assumed contact error bound")
    quantity_flag(p, quantities.THETA_E, "assumed direction error bound")
    quantity_flag(p, quantities.PUSHES, "most pushes (T of Alg. 1)")
    p.add_argument("--seed", type=seed, default=0, help="PRNG seed, 0 to 2^32-1")
    add_engine_flags(p, PUSH_SOURCES)
    p.add_argument(
        "--pressure",
        choices=PRESSURE_MODELS,
        default="pads",
        help="ground pressure model ('uniform': the quasi-static engine only)",
    )
    quantity_flag(p, quantities.SPEED, "push speed")
    quantity_flag(p, quantities.PX_PER_MM, "camera scale for perception")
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
        raise argparse.ArgumentTypeError(f"expected a probability in (0, 1), got {text!r}")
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


def trial_settings(args) -> tuple[Trial, EstimateSettings]:
    """(pipeline.Trial, pipeline.EstimateSettings) from the flags, in SI units."""
    from evtjax.pipeline import EstimateSettings, Trial

    trial = Trial(
        object=args.object,
        com=args.com_mm,
        blocks=args.blocks,
        mu_p=args.mu_p,
        mu_g=args.mu_g,
        speed=args.speed_mm_s * 1e-3,
        engine=args.engine,
        pressure=args.pressure,
        limit_surface=args.limit_surface,
        seed=args.seed,
    )
    settings = EstimateSettings(
        method=args.method,
        pushes=args.pushes,
        d_e=args.d_e_mm * 1e-3,
        theta_e=math.radians(args.theta_e_deg),
        px_per_m=args.px_per_mm * 1e3,
        exact_normals=args.exact_normals,
        calibration=args.calibration,
        target_containment=args.target_containment,
    )
    return trial, settings


def translate_settings(args) -> TranslateSettings:
    """pipeline.TranslateSettings from the flags, in SI units."""
    from evtjax.pipeline import TranslateSettings
    from evtjax.zmtep.planner import TranslateConfig

    planner = TranslateConfig(
        limits=args.limits,
        n_pairs=args.pairs,
        tolerance=args.tolerance_mm * 1e-3,
        cosine_threshold=args.cosine_threshold,
        max_stroke=args.max_stroke_mm * 1e-3,
        assumed_mu_p=args.assumed_mu_p,
        max_detour=args.max_detour,
    )
    return TranslateSettings(
        target=args.target_mm,
        planner=planner,
        asynchrony=args.asynchrony_mm * 1e-3,
        region_from=args.region_from,
        estimates=args.estimates,
    )
