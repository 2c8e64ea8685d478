"""`evtjax estimate`: Algorithm 1 (or a QP baseline) on one trial: perception or exact normals,
pushes, the region and estimate after each push."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from evtjax.commands.animate import add_animate_flags, animate_path, check_engine, write
from evtjax.commands.flags import png_path, print_json, true_com
from evtjax.commands.trial_flags import add_estimate_flags, calibration_flags, trial_settings

_TRUE_COM = (
    "lead-block configuration (true CoM, mass); with neither --com-mm nor --blocks the true CoM "
    "is that of blocks A (the outline's centroid on an object without blocks)"
)


def add(sub) -> None:
    p = sub.add_parser(
        "estimate",
        help="estimate one object's CoM by pushing (Algorithm 1)",
        description="Algorithm 1 (or a QP baseline, or the learned estimator) on one simulated "
        "trial: perception, pushes, and the CoM region and estimate after each push. Points in "
        "the object frame O (mm), directions in degrees from +x.",
    )
    add_estimate_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--plot",
        type=Path,
        metavar="FILE",
        help="draw the regions and pushes (.png, .svg or .pdf by the suffix; none: .png)",
    )
    add_animate_flags(p, "each push, top-down, with the CoM region and estimate after it")
    show_defaults(p, {"blocks": _TRUE_COM})
    p.set_defaults(run=run)


def show_defaults(p: argparse.ArgumentParser, helps: dict[str, str] = ()) -> None:
    """Every flag's help ends with its default where it has one and does not say it already;
    `helps` replaces the help of the flags it names (by dest) first."""
    for action in p._actions:
        if action.dest in dict(helps):
            action.help = dict(helps)[action.dest]
        default = action.default
        if not action.help or action.help == argparse.SUPPRESS or "default" in action.help:
            continue
        if default is None or default is False or default == argparse.SUPPRESS:
            continue
        text = f"{default:g}" if isinstance(default, float) else str(default)
        bare = f" ({text})"  # a help that ends with its bare default, "(0.4)", says so now
        if action.help.endswith(bare):
            action.help = action.help[: -len(bare)]
        action.help += f" (default {text})"


def _contained_text(contained: bool | None) -> str:
    """The contained column: yes / no, and '—' for a method that keeps no region."""
    return "—" if contained is None else ("yes" if contained else "no")


def run(args) -> None:
    from evtjax.objects import get_object

    spec = get_object(args.object)  # a typo in the name is refused before perception starts
    calibration_flags(args, need_target=True)
    plot = None if args.plot is None else png_path(args.plot, "--plot")
    animate = animate_path(args)
    check_engine(animate, args.engine)
    true_com(spec, args.com_mm, args.blocks)
    from evtjax import pipeline

    trial, settings = trial_settings(args)
    result = pipeline.run_estimate(trial, settings)
    if plot is not None:
        from evtjax.report import plot_estimate

        plot_estimate(result, plot)
        print(f"wrote {plot}", file=sys.stderr)
    if animate is not None:
        from evtjax.animation import estimate_clips

        write(animate, estimate_clips(trial, result, args.animate_frames))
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
        # qp-uniform and pushnet keep no region: no area, no containment.
        area = "—" if rec["area_mm2"] is None else f"{rec['area_mm2']:.1f}"
        print(
            f"{i:>4} ({x:7.1f},{y:7.1f}) {rec['direction_deg']:8.1f} {dth:>10} "
            f"{area:>9} {rec['error_mm']:8.2f} {_contained_text(rec['contained'])}"
        )
    ex, ey = summary["estimate_mm"]
    contained = summary["contained"]
    print(
        f"estimate ({ex:.1f}, {ey:.1f}) mm, error {summary['error_mm']:.2f} mm, "
        + (
            f"true CoM in the region: {_contained_text(contained)}"
            if contained is not None
            else f"{args.method} keeps no CoM region (a point estimate only)"
        )
    )
    if "calibration" in summary:
        c = summary["calibration"]
        chosen = ", ".join(f"{p['variant']} x{p['band_scale']:g}" for p in c["pushes"])
        print(
            f"calibrated for containment >= {c['target_containment']:g}: pushes {chosen}; "
            f"predicted containment {c['predicted_containment']:.6f}; area "
            f"{c['area_mm2']:.1f} mm2 against {c['uncalibrated_area_mm2']:.1f} uncalibrated "
            f"(cost {c['area_cost_mm2']:+.1f} mm2)"
        )
