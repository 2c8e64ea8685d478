"""`evtjax train pushnet`: train the PushNet-style CoM estimator on procedural objects and the
quasi-static engine; write its checkpoint (npz + JSON), held-out check set and training curve."""

from __future__ import annotations

import sys
from pathlib import Path

from evtjax.commands.flags import SEED_RANGE, count
from evtjax.errors import EvtjaxError

# The sizes a user may change: flag, converter, help (defaults: TrainConfig's, which the
# shipped checkpoint was trained with).
_SIZES = (
    ("--objects", count("an object count", 1, 10000), "procedural objects (default 16)"),
    ("--trials", count("a trial count", 2, 100000), "CoMs and frictions per object (default 64)"),
    (
        "--pushes",
        count("a push count", 8, 4096),
        "simulated pushes per trial, at least 8 (default 32)",
    ),
    ("--steps", count("a step count", 1, 10**7), "Adam steps (default 1500)"),
    ("--batch", count("a batch size", 1, 65536), "trials per Adam step (default 128)"),
)


_DEFAULTS = " The defaults reproduce the checkpoint that ships in the package (assets/pushnet)."


def add(sub) -> None:
    text = "train a learned estimator (pushnet) on evtjax's own simulated pushes"
    p = sub.add_parser(
        "train",
        help=text,
        description="Train a learned CoM estimator on evtjax's own simulated pushes. One model "
        "so far: `evtjax train pushnet --out DIR` (see `evtjax train pushnet --help` for its "
        "flags).",
    )
    models = p.add_subparsers(dest="model", required=True)
    net = models.add_parser(
        "pushnet",
        help="the PushNet-style estimator (a GRU over pushes beside a mask encoder)",
        description="Train the PushNet-style CoM estimator on procedural objects and the "
        "quasi-static engine; write its checkpoint (npz + JSON), held-out check set and "
        "training curve into DIR." + _DEFAULTS,
    )
    net.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="folder for pushnet.npz, its JSON record, pushnet_check.npz and the training curve",
    )
    net.add_argument(
        "--seed",
        type=count("a seed", *SEED_RANGE),
        default=0,
        help="PRNG seed of the objects, the data and the fit, 0 to 2^32-1 (default 0)",
    )
    for flag, convert, text in _SIZES:
        net.add_argument(flag, type=convert, default=None, help=text)
    net.set_defaults(run=run)


class _Bar:
    """progress(stage, done, total) as a tqdm bar on stderr per stage."""

    def __init__(self):
        self.bar, self.stage = None, None

    def __call__(self, stage: str, done: int, total: int) -> None:
        from tqdm import tqdm

        if stage != self.stage:
            self.close()
            unit = {"data": "object", "train": "step"}[stage]
            self.bar = tqdm(total=total, desc=stage, unit=unit, file=sys.stderr, dynamic_ncols=True)
            self.stage = stage
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run(args) -> None:
    import dataclasses
    import json

    import jax
    import numpy as np

    from evtjax.estimate.pushnet import count_params, save_checkpoint
    from evtjax.estimate.pushnet_train import TrainConfig, train
    from evtjax.report import plot_training_curve
    from evtjax.study.store import check_writable

    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise EvtjaxError(f"--out: {args.out}: cannot create it ({err.strerror})") from None
    check_writable(args.out)
    chosen = {k: getattr(args, k) for k in ("objects", "trials", "pushes", "steps", "batch")}
    config = TrainConfig(**{k: v for k, v in chosen.items() if v is not None})
    bar = _Bar()
    try:
        params, curve, check, record = train(jax.random.key(args.seed), config, bar)
    finally:
        bar.close()
    record = {"seed": args.seed, **record}
    npz = save_checkpoint(args.out, params, config.network, record)
    np.savez(args.out / "pushnet_check.npz", **check)
    (args.out / "training_curve.json").write_text(json.dumps(curve, indent=1) + "\n")
    plot_training_curve(curve, args.out / "training_curve.png")
    size_kb = npz.stat().st_size / 1024
    print(
        f"pushnet: {count_params(params)} parameters ({size_kb:.0f} KB), "
        f"{record['simulated_pushes']} simulated pushes in {record['data_seconds']} s, "
        f"fitted in {record['fit_seconds']} s; held-out error after "
        f"{dataclasses.asdict(config.network)['max_pushes']} pushes "
        f"{record['check_error_mm'][-1]:.2f} mm (centroid guess "
        f"{record['check_centroid_error_mm']:.2f} mm)"
    )
    print(f"wrote {args.out}", file=sys.stderr)
