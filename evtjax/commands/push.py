"""`evtjax push`: one simulated push and its outcome."""

from __future__ import annotations

import math

from evtjax.commands.flags import (
    add_engine_flags,
    angle_deg,
    distance_mm,
    engine_push_config,
    friction,
    point_mm,
    print_json,
    speed_mm_s,
    true_com,
)
from evtjax.sim.config import MU_G, MU_P
from evtjax.sim.scene import PRESSURE_MODELS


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
    p.add_argument(
        "--mu-p", type=friction, default=MU_P, help=f"pusher-object friction, (0, 5] ({MU_P:g})"
    )
    p.add_argument(
        "--mu-g", type=friction, default=MU_G, help=f"object-ground friction, (0, 5] ({MU_G:g})"
    )
    p.add_argument(
        "--speed-mm-s", type=speed_mm_s, default=50.0, help="finger speed, [1, 1000] mm/s (50)"
    )
    p.add_argument(
        "--distance-mm", type=distance_mm, default=50.0, help="push distance, (0, 1000] mm (50)"
    )
    p.add_argument(
        "--pressure",
        choices=PRESSURE_MODELS,
        default="pads",
        help="ground pressure model (default pads; 'uniform': the quasi-static engine only)",
    )
    add_engine_flags(p, ("mujoco", "mjx", "quasistatic"))
    p.add_argument("--json", action="store_true", help="print the outcome as JSON")
    p.set_defaults(run=run)


def run(args) -> None:
    import numpy as np

    from evtjax.objects import get_object
    from evtjax.sim.engines import default_engine
    from evtjax.sim.push import finger_pushes, make_params, push, snap_to_outline
    from evtjax.sim.scene import SceneConfig, build_scene

    spec = get_object(args.object)
    true_com(spec, None, args.config, flag="--config")  # refuses a configuration it lacks
    # The CoM is --com-mm or the origin; --config gives the mass and inertia only.
    com, _ = true_com(spec, args.com_mm, None, default=None)
    scene = build_scene(spec, SceneConfig(pressure=args.pressure))
    contact, normal = snap_to_outline(scene, args.contact_mm)
    if args.direction_deg is None:
        direction = normal
    else:
        a = math.radians(args.direction_deg)
        direction = np.array([math.cos(a), math.sin(a)])
    params = make_params(
        spec,
        1,
        config=args.config,
        com=com,
        mu_p=args.mu_p,
        mu_g=args.mu_g,
        speed=args.speed_mm_s * 1e-3,
    )
    pushes = finger_pushes(contact[None], direction[None], distance=args.distance_mm * 1e-3)
    engine = args.engine or default_engine()
    out = push(scene, params, pushes, engine=engine, config=engine_push_config(args))
    row = {
        "object": spec.name,
        "engine": engine,
        "limit_surface": args.limit_surface if engine == "quasistatic" else None,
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
