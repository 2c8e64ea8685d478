"""`evtjax translate`: a CoM region (estimated first, or read with --region-from), modified-ZMTEP
plans towards --target-mm, and their execution with the two-finger pusher."""

from __future__ import annotations

import sys
from pathlib import Path

from evtjax import quantities
from evtjax.commands.animate import add_animate_flags, animate_path, write
from evtjax.commands.flags import (
    TARGET_LIMIT_MM,
    add_asynchrony_flag,
    count,
    png_path,
    point_mm,
    print_json,
    quantity_flag,
    readable_file,
    true_com,
)
from evtjax.commands.trial_flags import (
    REGIONLESS_METHODS,
    add_estimate_flags,
    calibration_flags,
    translate_settings,
    trial_settings,
)
from evtjax.errors import EvtjaxError, input_error


def add(sub) -> None:
    p = sub.add_parser(
        "translate",
        help="estimate the CoM region (or read one), plan pure translations with the modified "
        "ZMTEP and execute them with the two-finger pusher",
        description="Estimates the CoM region with `evtjax estimate`'s flags (unless "
        "--region-from gives one), plans one or two two-finger pushes to --target-mm, and "
        "executes them in simulation (--engine mvt: estimate with the MVT, execute with the "
        "default simulator). --speed-mm-s and --mu-p (the true friction) apply to both "
        "stages; the plan sees only --assumed-mu-p.",
    )
    add_estimate_flags(
        p,
        method_help="(default: evt1 where the assumed friction makes C_p sound, alpha_a >= "
        "delta - theta_e at every candidate, as at the nominal friction; else evt)",
    )
    p.add_argument(
        "--target-mm",
        type=point_mm(TARGET_LIMIT_MM, length=True),
        required=True,
        metavar="DX,DY",
        help="target displacement of the object, in O at its canonical pose",
    )
    _add_region_flags(p)
    add_asynchrony_flag(p)
    quantity_flag(p, quantities.MAX_STROKE, "widest jaw opening")
    quantity_flag(
        p,
        quantities.TOLERANCE,
        "one push only when its direction error cannot take the object more than this off the "
        "target, else two (Eq. 6)",
    )
    quantity_flag(
        p,
        quantities.COSINE_THRESHOLD,
        "the first version's one-push rule instead of --tolerance-mm: one push when a stable "
        "direction is this close to the target (1 - cos)",
        default_text="default: off",
    )
    quantity_flag(
        p,
        quantities.ASSUMED_MU_P,
        "a lower bound on the pusher friction that you assert (e.g. a high-friction wrap); the "
        "planner uses it, never --mu-p",
        default_text="default: the nominal friction, tan(2 delta) for the largest perceived "
        "delta, Eq. 5",
    )
    quantity_flag(
        p,
        quantities.MAX_DETOUR,
        "two pushes should travel at most this many times the target distance; when no pair of "
        "stable directions does, the pair with the least detour is planned and the plan says so",
    )
    p.add_argument(
        "--pairs",
        type=count("contact pairs", 1, 1 << 16),
        default=4096,
        help="contact pairs to evaluate, 1-65536",
    )
    p.add_argument(
        "--limits",
        choices=("friction", "normal"),
        default="friction",
        help="force limits: the assumed friction cone narrowed by delta (default) or the "
        "normal bounds (the paper's R_nl, R_nr)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, metavar="FILE", help="draw the directions and plan (PNG)")
    add_animate_flags(p, "the executed jaw pushes, top-down, with the goal and its tolerance")
    p.set_defaults(run=run)


def _add_region_flags(p) -> None:
    """Where the plan's CoM region comes from: a file, or the intersection of estimates."""
    p.add_argument(
        "--region-from",
        type=Path,
        metavar="FILE",
        help="take the CoM region from this JSON's region_mm (e.g. `evtjax estimate --json`) "
        "instead of estimating it",
    )
    p.add_argument(
        "--estimates",
        type=count("estimates", 1, 16),
        default=3,
        help="plan from the intersection of this many CoM regions, each estimated anew "
        "(perception and pushes; the first with --seed as `evtjax estimate` would), as the paper "
        "intersects three, 1-16 (default 3)",
    )


def run(args) -> None:
    from evtjax.objects import get_object

    spec = get_object(args.object)
    calibration_flags(args, need_target=False)
    if args.region_from is not None:
        readable_file(args.region_from, "region file (--region-from)")
        from evtjax.zmtep.planner import region_from_json

        region_from_json(args.region_from, spec)  # refused before perception and planning
    elif args.method in REGIONLESS_METHODS:
        raise EvtjaxError(
            f"--method: {args.method} keeps no CoM region to plan from; expected evt, evt1 or "
            "qp-evt (or a region with --region-from)"
        )
    plot = None if args.plot is None else png_path(args.plot, "--plot")
    animate = animate_path(args)
    if not (args.target_mm[0] ** 2 + args.target_mm[1] ** 2) ** 0.5 > 1e-6:
        raise input_error("command line", "--target-mm", "a displacement of non-zero length")
    if not args.max_stroke_mm > 0:
        raise input_error(
            "command line", "--max-stroke-mm", "a positive number", args.max_stroke_mm
        )
    true_com(spec, args.com_mm, args.blocks)
    from evtjax import pipeline
    from evtjax.report import plot_translation

    trial, settings = trial_settings(args)
    translation = translate_settings(args)
    done = pipeline.run_translate(trial, settings, translation)
    summary, plan = done.summary, done.plan
    if plan.note is not None:
        print(f"evtjax translate: {plan.note}", file=sys.stderr)
    if plot is not None:
        plot_translation(spec, done.stable, plan, plot)
        print(f"wrote {plot}", file=sys.stderr)
    if animate is not None:
        from evtjax.animation import translation_clips

        write(animate, translation_clips(trial, translation, done, args.animate_frames))
    if args.json:
        print_json(summary)
        return
    print(
        f"{spec.name}: target ({summary['target_mm'][0]:.1f}, {summary['target_mm'][1]:.1f}) mm, "
        f"{summary['n_configurations']} stable configurations, {summary['n_directions']} "
        f"directions, spans R^2: {summary['spans_plane']}; assumed mu_p "
        f"{summary['assumed_mu_p']:.3f}"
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
    if "predicted_success" in summary:
        print(
            f"  calibrated: predicted success {summary['predicted_success']:.4f} (pushes "
            f"{', '.join(f'{s:.4f}' for s in summary['calibration']['push_success'])})"
        )
