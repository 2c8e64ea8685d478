"""`evtjax replay`: real MIT pushes through the MVT vote, the region update and the simulator."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from evtjax import quantities
from evtjax.commands.flags import (
    FRICTION_RANGE,
    count,
    number,
    print_json,
    quantity_flag,
    readable_file,
)
from evtjax.commands.trial_flags import add_engine_flags, engine_push_config
from evtjax.errors import EvtjaxError
from evtjax.sim.config import MU_P, SIMULATORS

# The MIT data's pusher is a steel tip on steel objects: mu_p = 0.25 +- 0.1 (Zhou; see
# docs/validation.md), not the simulator's default.
MIT_MU_P = 0.25


def add(sub) -> None:
    p = sub.add_parser(
        "replay", help="real MIT pushes through the MVT vote and the CoM-region update"
    )
    p.add_argument(
        "paths",
        type=Path,
        nargs="+",
        metavar="PATH",
        help="raw recordings (motion_surface=...json) and real_push_endpoints_*.json",
    )
    p.add_argument(
        "--mu-p",
        type=number("an assumed friction coefficient mu_p", *FRICTION_RANGE, lo_open=True),
        default=MIT_MU_P,
        help=f"assumed pusher-object friction for the vote, (0, 5] (default {MIT_MU_P:g}, on "
        f"purpose not the {MU_P:g} of estimate, translate and push: the MIT data's pusher is a "
        "steel tip on steel objects)",
    )
    quantity_flag(p, quantities.D_E, "contact bound d_e")
    quantity_flag(p, quantities.THETA_E, "push-direction bound theta_e")
    quantity_flag(p, quantities.DELTA, "assumed normal error delta")
    p.add_argument(
        "--sim-sample",
        type=count("pushes per file", 0, 100_000),
        default=100,
        metavar="N",
        help="simulate up to N non-corner pushes per file on a grid of pressure models "
        "and frictions (default 100; 0 skips the simulation)",
    )
    p.add_argument(
        "--metrics",
        action="store_true",
        help="instead of the vote report: fit the simulator on a training part of the non-corner "
        "pushes and score it, kNN and a GP (with the [learn] extra) on the rest by NMSE per "
        "output, in the object and contact frames, with bootstrap 95%% intervals; --engine "
        "mujoco or mjx adds that engine beside the quasi-static one",
    )
    p.add_argument(
        "--split",
        type=number("the held-out fraction", 0.0, 0.95, lo_open=True),
        default=0.5,
        metavar="F",
        help="with --metrics: the fraction of pushes held out for the test, (0, 0.95] (default 0.5)",
    )
    p.add_argument(
        "--seed",
        type=count("the split's seed", 0, 2**31 - 1),
        default=0,
        help="with --metrics: numpy seed of the split and the bootstrap (default 0)",
    )
    p.add_argument(
        "--plot",
        type=Path,
        metavar="PNG",
        help="with --metrics: write predicted-vs-real scatters and residuals against push angle "
        "and contact position to this image",
    )
    add_engine_flags(p, SIMULATORS)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def run(args) -> None:
    for path in args.paths:
        readable_file(path, "replay file")
    if args.metrics:
        run_metrics(args)
        return

    from evtjax.replay.dataset import unique_paths
    from evtjax.replay.report import format_report, replay_report

    # replay_report leaves repeats out too, and lists them in its JSON.
    _, duplicates = unique_paths(args.paths)
    if duplicates:
        print(
            f"evtjax replay: {len(duplicates)} duplicate path(s) read once: "
            + ", ".join(str(d) for d in duplicates),
            file=sys.stderr,
        )
    report = replay_report(
        args.paths,
        mu_p=args.mu_p,
        d_e=args.d_e_mm * 1e-3,
        theta_e=math.radians(args.theta_e_deg),
        delta=math.radians(args.delta_deg),
    )
    if args.sim_sample:
        from evtjax.replay.sim_to_real import sim_to_real_report

        try:
            report["sim_to_real"] = sim_to_real_report(
                args.paths,
                n_per_file=args.sim_sample,
                engine=args.engine,
                config=engine_push_config(args),
            )
        except EvtjaxError as err:
            if "sim_sample" not in str(err):
                raise
            raise EvtjaxError(
                f"{err}; `--sim-sample 0` skips the simulation (a raw recording alone is one "
                "push at a corner, which the simulation leaves out)"
            ) from None
    if args.json:
        print_json(report)
    else:
        print(format_report(report))
        if args.sim_sample:
            from evtjax.replay.sim_to_real import format_sim_report

            print(format_sim_report(report["sim_to_real"]))


def run_metrics(args) -> None:
    """`replay --metrics`: the held-out comparison (evtjax.replay.heldout) and its figure."""
    from evtjax.replay.heldout import format_metrics, heldout_metrics

    result = heldout_metrics(
        args.paths,
        test_fraction=args.split,
        seed=args.seed,
        engine=args.engine,
        config=engine_push_config(args),
    )
    if args.plot is not None:
        from evtjax.replay.plots import save_residual_figure

        save_residual_figure(result, args.plot)
    if args.json:
        print_json(result.report)
    else:
        print(format_metrics(result.report))
        if args.plot is not None:
            print(f"figure: {args.plot}")
