"""Engine agreement: the same single-finger pushes on native MuJoCo and the quasi-static engine.

Ten objects (pads), contacts uniform away from corners, directions within --max-angle-deg of the
normal, mu_p U[0.1, 1], CoMs uniform in the hull 3 mm inside its rim (sim.engine_study). Prints,
per limit surface, how often the initial senses and the signs of dtheta agree, the |dtheta|
difference, and where the senses differ, which engine the MVT sides with.
"""

from __future__ import annotations

import json
import sys


def add_arguments(parser) -> None:
    from evtjax.commands.flags import count, number, seed

    parser.add_argument(
        "--pushes-per-object",
        type=count("pushes per object", 1, 100000),
        default=200,
        help="pushes on each of the ten objects, 1-100000 (default 200: 2000 in all)",
    )
    parser.add_argument("--seed", type=seed, default=0, help="PRNG seed, 0 to 2^32-1")
    parser.add_argument(
        "--max-angle-deg",
        type=number("push angle from the normal", 0.0, 89.0, "deg"),
        default=40.0,
        help="push directions within this of the normal, [0, 89] deg (default 40)",
    )
    parser.add_argument(
        "--discriminating",
        action="store_true",
        help="issue 14's set instead: mu_p U[0.05, 0.3], pushes inside the friction cone whose "
        "ray and the normal's pass the CoM on opposite sides (sticking and slipping turn the "
        "slider opposite ways); --max-angle-deg does not apply",
    )


def run(args) -> None:
    from evtjax.sim.engine_study import engine_agreement

    def progress(done, total, name):
        print(f"  {done}/{total} {name}", file=sys.stderr, flush=True)

    out = engine_agreement(
        n_per_object=args.pushes_per_object,
        seed=args.seed,
        max_angle_deg=args.max_angle_deg,
        progress_fn=progress,
        discriminating=args.discriminating,
    )
    if args.json:
        print(json.dumps(out))
        return
    kind = "discriminating" if args.discriminating else "random"
    print(f"engine agreement on the same {out['pushes']} {kind} pushes (pads)")
    print(
        "  a vs b                    compared  sense agree       dtheta sign agree  "
        "|a-b dtheta| deg med/p90  senses differ: MVT sides with a / b"
    )
    rows = {
        "native vs exact": out["exact"],
        "native vs ellipsoid": out["ellipsoid"],
        "exact vs ellipsoid": out["ellipsoid_vs_exact"],
    }
    for label, r in rows.items():
        print(
            f"  {label:<24} {r['compared']:>9}  {r['sense_agree']:>5} "
            f"({100 * r['sense_agree'] / max(r['compared'], 1):5.1f}%)     "
            f"{r['dtheta_sign_agree']:>5}/{r['dtheta_sign_compared']:<5}      "
            f"{r['dtheta_diff_deg_median']:6.2f} / {r['dtheta_diff_deg_p90']:6.2f}          "
            f"{r['sense_disagree']:>4}: {r['disagree_a_with_mvt']} / {r['disagree_b_with_mvt']}"
        )
    print(
        f"  broken: native {out['exact']['a_broken']}, quasi-static exact "
        f"{out['exact']['b_broken']}, ellipsoid {out['ellipsoid']['b_broken']}"
    )
