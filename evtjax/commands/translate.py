"""`evtjax translate`: a CoM region (estimated first, or read with --region-from), modified-ZMTEP
plans towards --target-mm, and their execution with the two-finger pusher."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import jax
import numpy as np

from evtjax import physics
from evtjax.commands.estimate import contact_candidates, run_single_estimate
from evtjax.commands.flags import (
    TARGET_LIMIT_MM,
    add_estimate_flags,
    count,
    number,
    png_path,
    point_mm,
    print_json,
    readable_file,
    true_com,
)
from evtjax.errors import input_error
from evtjax.estimate import json_deg, json_mm
from evtjax.objects import ObjectSpec, get_object
from evtjax.report import plot_translation
from evtjax.scene import SceneConfig, build_scene
from evtjax.translate import (
    Plan,
    PlanningRegion,
    StableSet,
    TranslateConfig,
    execute_plans,
    plan_configurations,
    plan_translation,
    region_from_json,
)


def add(sub) -> None:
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
    p.set_defaults(run=run)


def run(args) -> None:
    get_object(args.object)
    if args.region_from is not None:
        readable_file(args.region_from, "region file (--region-from)")
    plot = None if args.plot is None else png_path(args.plot, "--plot")
    summary, spec, stable, plan = run_translate(args)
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


def run_translate(args) -> tuple[dict, ObjectSpec, StableSet, Plan]:
    """`evtjax translate`: a CoM region (estimated first, or --region-from), plan, execute.
    Returns the JSON summary (keys are an interface: keep them) and what --plot draws."""
    target = np.asarray(args.target_mm, dtype=float)
    if not np.linalg.norm(target) > 1e-6:
        raise input_error("command line", "--target-mm", "a displacement of non-zero length")
    if not args.max_stroke_mm > 0:
        raise input_error(
            "command line", "--max-stroke-mm", "a positive number", args.max_stroke_mm
        )
    spec = get_object(args.object)
    com, blocks = true_com(spec, args.com_mm, args.blocks)
    key_perception, key_pairs = jax.random.split(jax.random.fold_in(jax.random.key(args.seed), 5))
    if args.region_from is not None:
        region = region_from_json(args.region_from, spec)
        source = str(args.region_from)
        contacts = contact_candidates(args, spec, key_perception)
    else:
        estimate = run_single_estimate(args)
        region = PlanningRegion.from_outline(
            np.asarray(estimate.summary()["region_mm"], dtype=float) * 1e-3, "estimate"
        )
        contacts, source = estimate.contacts, "estimate"
    config = TranslateConfig(
        limits=args.limits,
        n_pairs=args.pairs,
        cosine_threshold=args.cosine_threshold,
        max_stroke=args.max_stroke_mm * 1e-3,
    )
    stable = plan_configurations(spec, contacts, region, key_pairs, mu_p=args.mu_p, config=config)
    plan = plan_translation(stable, target, config)
    scene = build_scene(
        spec, SceneConfig(pusher="jaw", pressure=args.pressure, max_stroke=config.max_stroke)
    )
    params = physics.make_params(
        spec,
        1,
        config=blocks,
        com=com,
        mu_p=args.mu_p,
        mu_g=args.mu_g,
        speed=args.speed_mm_s * 1e-3,
    )
    engine = physics.default_engine() if args.engine in (None, "mvt") else args.engine
    result = execute_plans(
        scene, params, [plan], asynchrony=args.asynchrony_mm * 1e-3, engine=engine, config=config
    )
    n = len(plan.pushes)
    summary = {
        "object": spec.name,
        "target_mm": json_mm(target),
        "true_com_mm": json_mm(com),
        "region_source": source,
        "region_centroid_mm": json_mm(region.centroid),
        "n_configurations": len(stable),
        "n_directions": len(stable.directions(config.direction_bin)),
        "spans_plane": stable.spans_plane,
        "plan": [
            {
                "contacts_mm": json_mm(p.contacts),
                "direction_deg": json_deg(p.direction),
                "distance_mm": round(p.distance * 1e3, 3),
                "width_mm": round(p.width * 1e3, 3),
                "margin_mm": round(p.margin * 1e3, 3),
                "friction_condition_ok": p.friction_ok,
            }
            for p in plan.pushes
        ],
        "n_pushes": n,
        "friction_condition_ok": all(p.friction_ok for p in plan.pushes),
        "engine": engine,
        "speed_mm_s": args.speed_mm_s,
        "asynchrony_mm": args.asynchrony_mm,
        "final_pose_mm_deg": [
            *json_mm(result.pose_end[0, :2]),
            round(math.degrees(result.pose_end[0, 2]), 3),
        ],
        "translation_error_mm": round(float(result.translation_error[0]) * 1e3, 3),
        "rotation_error_deg": round(math.degrees(float(result.rotation_error[0])), 3),
        "relative_translation_mm": json_mm(result.relative_translation[0, :n]),
        "relative_rotation_deg": np.round(np.degrees(result.relative_rotation[0, :n]), 3).tolist(),
        "touch_asynchrony_mm": [
            None if not np.isfinite(a) else round(float(a) * 1e3, 3)
            for a in result.touch_asynchrony[0, :n]
        ],
        "broken": bool(result.broken[0]),
    }
    return summary, spec, stable, plan
