"""`evtjax push`: one simulated push and its outcome."""

from __future__ import annotations

import math

from evtjax import quantities
from evtjax.commands.animate import add_animate_flags, animate_path, check_engine, write
from evtjax.commands.flags import (
    add_asynchrony_flag,
    angle_deg,
    point_mm,
    print_json,
    quantity_flag,
    true_com,
)
from evtjax.commands.trial_flags import add_engine_flags
from evtjax.errors import input_error
from evtjax.sim.config import PRESSURE_MODELS, SIMULATORS


def add(sub) -> None:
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
    quantity_flag(p, quantities.MU_P, "pusher-object friction")
    quantity_flag(p, quantities.MU_G, "object-ground friction")
    quantity_flag(p, quantities.SPEED, "finger speed")
    quantity_flag(p, quantities.DISTANCE, "push distance")
    p.add_argument(
        "--pressure",
        choices=PRESSURE_MODELS,
        default="pads",
        help="ground pressure model (default pads; 'uniform': the quasi-static engine only)",
    )
    add_engine_flags(p, SIMULATORS)
    p.add_argument(
        "--jaw-contact-mm",
        type=point_mm(),
        metavar="X,Y",
        help="a second contact: push with the two-finger jaw instead (--contact-mm is finger "
        "0's, this finger 1's, both moving along --direction-deg from 10 mm behind their "
        "contacts, as a planned ZMTEP push in `evtjax run` and `evtjax translate`)",
    )
    add_asynchrony_flag(p, "with --jaw-contact-mm, ")
    p.add_argument("--json", action="store_true", help="print the outcome as JSON")
    add_animate_flags(p, "the push, top-down")
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.objects import get_object

    spec = get_object(args.object)
    true_com(spec, None, args.config, flag="--config")  # refuses a configuration it lacks
    # The CoM is --com-mm or the origin; --config gives the mass and inertia only.
    com, _ = true_com(spec, args.com_mm, None, default=None)
    jaw = args.jaw_contact_mm is not None
    if not jaw and args.asynchrony_mm:
        raise input_error("command line", "--asynchrony-mm", "--jaw-contact-mm beside it")
    if jaw and args.direction_deg is None:
        raise input_error("command line", "--direction-deg", "a direction with --jaw-contact-mm")
    animate = animate_path(args)

    from evtjax.pipeline import Trial  # JAX and MuJoCo: only once the input is good
    from evtjax.sim.engines import default_engine

    engine = args.engine or default_engine()
    check_engine(animate, engine)
    trial = Trial(
        spec,
        blocks=args.config,
        mu_p=args.mu_p,
        mu_g=args.mu_g,
        speed=args.speed_mm_s * 1e-3,
        engine=engine,
        pressure=args.pressure,
        limit_surface=args.limit_surface,
    )
    limit_surface = args.limit_surface if engine == "quasistatic" else None
    head = {"object": spec.name, "engine": engine, "limit_surface": limit_surface}
    row, picture = (_jaw_row if jaw else _finger_row)(args, trial, com, animate is not None)
    _print(args, head | {"pressure": args.pressure} | row)
    if animate is not None:
        write(animate, picture)


def _finger_row(args, trial, com, animate: bool) -> tuple[dict, tuple | None]:
    """One single-finger push: its row and, when animated, its picture (stage, clips)."""
    import numpy as np

    from evtjax import animation
    from evtjax.pipeline import push_outcome_json, run_pushes

    direction = None
    if args.direction_deg is not None:
        a = math.radians(args.direction_deg)
        direction = np.array([[math.cos(a), math.sin(a)]])
    frames = args.animate_frames if animate else 0
    scene, out = run_pushes(
        trial, com, args.contact_mm, direction, distance=args.distance_mm * 1e-3, n_frames=frames
    )
    row = {
        "contact_mm": [round(float(v) * 1e3, 3) for v in np.asarray(out.contact)[0]],
        "direction_deg": round(math.degrees(math.atan2(*np.asarray(out.direction)[0][::-1])), 3),
        "com_mm": [round(float(v) * 1e3, 3) for v in com],
        **push_outcome_json(out),
    }
    return row, animation.push_picture(trial, scene, com, out) if animate else None


def _jaw_row(args, trial, com, animate: bool) -> tuple[dict, tuple | None]:
    """One two-finger push as execute_plans runs a planned one (the fingers start the planner's
    approach behind their contacts): its row and, when animated, its picture."""
    import numpy as np

    from evtjax import animation
    from evtjax.pipeline import jaw_outcome_json, run_jaw_push
    from evtjax.types import JawPush
    from evtjax.zmtep.planner import TranslateConfig

    a = math.radians(args.direction_deg)
    direction = np.array([[math.cos(a), math.sin(a)]])
    pushes = JawPush(
        contacts=np.array([[args.contact_mm, args.jaw_contact_mm]]),
        direction=direction,
        distance=np.array([args.distance_mm * 1e-3]),
        asynchrony=np.array([args.asynchrony_mm * 1e-3]),
        pose=np.zeros((1, 3)),
    )
    # The widest opening the flags allow: the scene's stroke only bounds the opening.
    scene, out = run_jaw_push(trial, com, pushes, TranslateConfig(max_stroke=0.5))
    mm = lambda v: [round(float(x) * 1e3, 3) for x in np.ravel(v)]  # noqa: E731
    row = {
        "contacts_mm": [mm(args.contact_mm), mm(args.jaw_contact_mm)],
        "direction_deg": args.direction_deg,
        "com_mm": mm(com),
        "asynchrony_mm": args.asynchrony_mm,
        **jaw_outcome_json(out),
    }
    keep = args.animate_frames
    return row, animation.push_picture(trial, scene, com, out, pushes, keep) if animate else None


def _print(args, row: dict) -> None:
    if args.json:
        print_json(row)
        return
    jaw = "contacts_mm" in row
    where = row["contacts_mm"] if jaw else [row["contact_mm"]]
    at = " and ".join(f"({x:.1f}, {y:.1f})" for x, y in where)
    print(
        f"{row['object']}: {'jaw ' if jaw else ''}push at {at} mm, {row['direction_deg']:.1f} "
        f"deg, {args.speed_mm_s:g} mm/s, {row['engine']}, {args.pressure}"
    )
    turn = f"  dtheta {row['dtheta_deg']:+.2f} deg, displacement ({row['dx_mm']:+.2f}, "
    turn += f"{row['dy_mm']:+.2f}) mm"
    if jaw:
        print(f"{turn}, touch asynchrony {row['touch_asynchrony_mm']} mm, slid {row['slid_mm']} mm")
        print(f"  touched {row['touched']}, ", end="")
    else:
        print(f"{turn}, initial sense {row['initial_sense']:+d}, slid {row['slid_mm']:+.2f} mm")
        print("  ", end="")
    print(
        f"contact lost {row['contact_lost']}, max penetration {row['max_penetration_mm']:.3f} "
        f"mm, broken {row['broken']}"
    )
