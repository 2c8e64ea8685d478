"""`evtjax replay --metrics`: simulators and learned models scored on held-out real pushes.

The non-corner pushes of the files are split at random (numpy seed) into a training and a test
part. The simulator's parameters are fitted on the training part (evtjax.replay.fit); every
model is scored on the test part by NMSE per output and overall, in the object and the
contact frame, with bootstrap 95% intervals (the same resamples for every model); and the MVT's
vote, with the fitted mu_p, is checked against the observed sense per object, inside and
outside the friction cone.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from evtjax.replay import learned
from evtjax.replay.analysis import vote_file
from evtjax.replay.dataset import read_file, unique_paths
from evtjax.replay.fit import FIT_ENGINE, Fit, FitGrid, fit
from evtjax.replay.learned import GP, HYBRID
from evtjax.replay.metrics import BOOTSTRAP_RESAMPLES, FRAMES, OUTPUTS, in_frame, score, split
from evtjax.replay.pushset import PushSet, simulate
from evtjax.sim.config import MU_G, MU_P
from evtjax.stats import clopper_pearson

DEFAULT_PRESSURE = "pads"  # the simulator's default ground pressure model (sim.scene)
FITTED = "quasi-static, fitted"


@dataclasses.dataclass(frozen=True)
class HeldOut:
    """The report (JSON-ready), the test pushes and each model's predictions on them (N, 3)."""

    report: dict
    test: PushSet
    predictions: dict[str, np.ndarray]

    def to_dict(self) -> dict:
        """The report: what `evtjax replay --metrics --json` prints."""
        return self.report


def heldout_metrics(
    paths: list[str | Path],
    *,
    test_fraction: float = 0.5,
    seed: int = 0,
    engine: str | None = None,
    config=None,
    grid: FitGrid | None = None,
    baselines: bool = True,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> HeldOut:
    """The module docstring's comparison on the files at `paths`. engine: a second simulator
    ("mujoco" or "mjx") scored with its defaults and with the quasi-static fit's parameters
    (None or "quasistatic": the quasi-static engine alone). baselines: kNN, the GP and the
    hybrid, where scikit-learn is installed. config: a sim.config.PushConfig."""
    files = [read_file(p) for p in unique_paths(paths)[0]]
    pushes = PushSet.non_corner(files)
    rng = np.random.default_rng(seed)
    train_rows, test_rows = split(len(pushes), test_fraction, rng)
    train, test = pushes.take(train_rows), pushes.take(test_rows)
    fitted = fit(train, grid, config)
    predictions, broken = _simulated(test, fitted, engine, config)
    if baselines and learned.available():
        sim_train, _ = simulate(
            train, fitted.pressure, [fitted.mu_p], MU_G, fitted.com(), FIT_ENGINE, config
        )
        predictions |= learned.baselines(train, test, seed, sim_train[0], predictions[FITTED])
    scores = {frame: _scores(train, test, predictions, frame, seed, resamples) for frame in FRAMES}
    report = {
        "seed": seed,
        "test_fraction": test_fraction,
        "pushes": {"train": len(train), "test": len(test)},
        "files": [str(f.path) for f in files],
        "fit": fitted.to_dict(),
        "broken_on_test": broken,
        "learned_baselines": baselines and learned.available(),
        "bootstrap_resamples": resamples,
        "nmse": scores,
        "comparison": compare(scores),
        "vote": vote_agreement(test, fitted.mu_p),
    }
    return HeldOut(report, test, predictions)


def _scores(
    train: PushSet,
    test: PushSet,
    predictions: dict[str, np.ndarray],
    frame: str,
    seed: int,
    resamples: int,
) -> dict:
    """Each model's score in `frame` on the same bootstrap resamples (numpy seed + 1), after
    the training pushes' mean in that frame (the NMSE's reference, about 1)."""
    real = in_frame(test.real(), test.field("normal"), frame)
    mean = in_frame(train.real(), train.field("normal"), frame).mean(axis=0)
    every = {"predict the mean": np.tile(mean, (len(test), 1))}
    every |= {name: in_frame(p, test.field("normal"), frame) for name, p in predictions.items()}
    return {
        name: score(pred, real, np.random.default_rng(seed + 1), resamples)
        for name, pred in every.items()
    }


def compare(scores: dict) -> dict:
    """Per frame, the fitted quasi-static engine's overall NMSE minus the GP's (negative: the
    engine is better) and whether the hybrid is below both; empty without the baselines."""
    out = {}
    for frame, table in scores.items():
        if GP not in table:
            continue
        overall = {name: row["overall"]["nmse"] for name, row in table.items()}
        out[frame] = {
            "fitted_minus_gp": round(overall[FITTED] - overall[GP], 4),
            "hybrid_below_both": bool(overall[HYBRID] < min(overall[FITTED], overall[GP])),
        }
    return out


def _simulated(
    test: PushSet, fitted: Fit, engine: str | None, config
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """The test pushes' predictions of each simulator with its defaults (pressure model pads,
    mu_p, centroid) and with the fit; broken pushes per simulator."""
    predictions, broken = {}, {}
    engines = [FIT_ENGINE] + ([engine] if engine not in (None, FIT_ENGINE) else [])
    for name in engines:
        label = "quasi-static" if name == FIT_ENGINE else name
        runs = {
            f"{label}, defaults": (DEFAULT_PRESSURE, MU_P, None),
            f"{label}, fitted": (fitted.pressure, fitted.mu_p, fitted.com()),
        }
        for model, (pressure, mu_p, com) in runs.items():
            sim, bad = simulate(test, pressure, [mu_p], MU_G, com, name, config)
            predictions[model], broken[model] = sim[0], int(bad.sum())
    return predictions, broken


def vote_agreement(pushes: PushSet, mu_p: float) -> dict:
    """Per object, inside and outside the friction cone (alpha = atan mu_p): how often the MVT's
    vote (CoM at the centroid) matches the observed final sense, over the pushes that turned
    at least 1 deg, with 95% Clopper-Pearson intervals."""
    out = {}
    names = pushes.objects()
    results = [vote_file(f.pushes, mu_p) for f in pushes.files]
    agree = np.array([results[f].agree[i] for f, i in zip(pushes.file, pushes.index, strict=True)])
    decided = np.array(
        [results[f].decided[i] for f, i in zip(pushes.file, pushes.index, strict=True)]
    )
    inside = np.abs(pushes.field("push_angle")) <= math.atan(mu_p)
    for name in sorted(set(names)):
        for cone, group in (("inside_cone", inside), ("outside_cone", ~inside)):
            rows = (names == name) & group & decided
            n, k = int(rows.sum()), int(agree[rows].sum())
            ci = clopper_pearson(k, n) if n else None
            out.setdefault(name, {})[cone] = {
                "decided": n,
                "agree": k,
                "rate": k / n if n else None,
                "ci95": [ci.low, ci.high] if ci else None,
            }
    return out


def format_metrics(report: dict) -> str:
    """The report of heldout_metrics as text: the fit, the NMSE tables, the vote."""
    f = report["fit"]
    offsets = ", ".join(
        f"{name} ({x:+.1f}, {y:+.1f})" for name, (x, y) in f["pressure_offset_mm"].items()
    )
    out = [
        f"held-out metrics: {report['pushes']['train']} training and {report['pushes']['test']} "
        f"test pushes (non-corner; test fraction {report['test_fraction']}, seed {report['seed']})",
        f"fitted on the training pushes ({f['engine']}): pressure {f['pressure']}, mu_p "
        f"{f['mu_p']}, pressure-centre offsets mm {offsets}; training NMSE {f['train_overall_nmse']}",
    ]
    if not report["learned_baselines"]:
        out.append("(no learned baselines: pip install 'evtjax[learn]' for kNN, GP and hybrid)")
    for frame in FRAMES:
        out.append(
            f"NMSE on the test pushes, {frame} frame [95% bootstrap interval, "
            f"{report['bootstrap_resamples']} resamples]:"
        )
        table = report["nmse"][frame]
        width = max(len(name) for name in table)
        out.append(f"  {'model':<{width}}  " + "  ".join(f"{c:<20}" for c in (*OUTPUTS, "overall")))
        for name, row in table.items():
            cells = [
                f"{row[c]['nmse']:.3f} [{row[c]['ci95'][0]:.3f}, {row[c]['ci95'][1]:.3f}]"
                for c in (*OUTPUTS, "overall")
            ]
            out.append(f"  {name:<{width}}  " + "  ".join(f"{c:<20}" for c in cells))
    for frame, c in report["comparison"].items():
        out.append(
            f"{frame} frame: fitted quasi-static minus GP {c['fitted_minus_gp']:+.4f} overall; "
            f"the hybrid is {'below' if c['hybrid_below_both'] else 'not below'} both"
        )
    out.append(f"MVT vote vs the observed sense on the test pushes (mu_p {f['mu_p']}):")
    for name, cones in report["vote"].items():
        cells = []
        for cone, r in cones.items():
            rate = (
                "n/a"
                if r["rate"] is None
                else (f"{r['rate']:.3f} [{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}]")
            )
            cells.append(f"{cone.replace('_', ' ')} {r['agree']}/{r['decided']} {rate}")
        out.append(f"  {name:<10} " + "; ".join(cells))
    return "\n".join(out)
