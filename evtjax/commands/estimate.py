"""`evtjax estimate`: Algorithm 1 (or a QP baseline) on one trial: perception or exact normals,
pushes, the region and estimate after each push."""

from __future__ import annotations

import sys
from pathlib import Path

from evtjax.commands.flags import add_estimate_flags, calibration_flags, png_path, print_json


def add(sub) -> None:
    p = sub.add_parser("estimate", help="estimate one object's CoM by pushing (Algorithm 1)")
    add_estimate_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, metavar="FILE", help="draw the regions and pushes (PNG)")
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.objects import get_object

    get_object(args.object)  # a typo in the name is refused before perception starts
    calibration_flags(args, need_target=True)
    plot = None if args.plot is None else png_path(args.plot, "--plot")
    from evtjax.commands import trial

    result = trial.run_single_estimate(args)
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
        # qp-uniform and pushnet keep no region: no area, no containment.
        area = "—" if rec["area_mm2"] is None else f"{rec['area_mm2']:.1f}"
        print(
            f"{i:>4} ({x:7.1f},{y:7.1f}) {rec['direction_deg']:8.1f} {dth:>10} "
            f"{area:>9} {rec['error_mm']:8.2f} {rec['contained']}"
        )
    ex, ey = summary["estimate_mm"]
    print(
        f"estimate ({ex:.1f}, {ey:.1f}) mm, error {summary['error_mm']:.2f} mm, "
        f"contained {summary['contained']}"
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
