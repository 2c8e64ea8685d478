"""The parameters a user would fit to real pushes, on the training pushes only, by a small search
through the quasi-static engine (fast: about 1.5 ms a push once compiled, where native MuJoCo
takes about 0.1 s): the ground pressure model and the pusher friction mu_p, then per object
an offset of the pressure centre from the centroid, then mu_p again around its best value.
The objective is the training pushes' overall NMSE in the object frame. The quasi-static
motion does not depend on the ground friction, so mu_g stays the simulator's default."""

from __future__ import annotations

import dataclasses

import numpy as np

from evtjax.replay.metrics import nmse
from evtjax.replay.pushset import PushSet, simulate
from evtjax.sim.config import MU_G, PRESSURE_MODELS

FIT_ENGINE = "quasistatic"


@dataclasses.dataclass(frozen=True)
class FitGrid:
    """The search: pressure models, mu_p values, the offsets tried per object ((M, 2) m, the
    centroid among them) and the factors of the final mu_p refinement."""

    pressures: tuple[str, ...] = PRESSURE_MODELS
    mu_p: tuple[float, ...] = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)
    offsets: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array(
            [
                (x, y)
                for x in (-3e-3, -1.5e-3, 0, 1.5e-3, 3e-3)
                for y in (-3e-3, -1.5e-3, 0, 1.5e-3, 3e-3)
            ]
        )
    )
    refine: tuple[float, ...] = (0.8, 0.9, 1.0, 1.1, 1.25)


@dataclasses.dataclass(frozen=True)
class Fit:
    """The fitted parameters and the search's training scores (overall NMSE, object frame)."""

    pressure: str
    mu_p: float
    offsets: dict[str, np.ndarray]
    train_nmse: float
    searched: list[dict]

    def com(self, g: int = 1) -> dict[str, np.ndarray]:
        """The offsets as simulate's per-object pressure centres for g settings."""
        return {name: np.tile(o, (g, 1)) for name, o in self.offsets.items()}

    def to_dict(self) -> dict:
        return {
            "engine": FIT_ENGINE,
            "pressure": self.pressure,
            "mu_p": round(self.mu_p, 4),
            "mu_g": MU_G,
            "pressure_offset_mm": {
                name: [round(float(v) * 1e3, 2) for v in o] for name, o in self.offsets.items()
            },
            "train_overall_nmse": round(self.train_nmse, 4),
            "searched": self.searched,
        }


def fit(train: PushSet, grid: FitGrid | None = None, config=None) -> Fit:
    """The search of the module docstring over the training pushes (grid: default FitGrid())."""
    grid = grid or FitGrid()
    real = train.real()
    spread = np.sum((real - real.mean(axis=0)) ** 2, axis=0)  # the NMSE's denominators (3,)
    searched, best = [], None
    mu_p = np.asarray(grid.mu_p, float)
    for pressure in grid.pressures:
        sim, _ = simulate(train, pressure, mu_p, MU_G, engine=FIT_ENGINE, config=config)
        scores = nmse(sim, real[None]).mean(axis=1)
        for m, s in zip(mu_p, scores, strict=True):
            searched.append(
                {"pressure": pressure, "mu_p": float(m), "train_overall_nmse": round(float(s), 4)}
            )
        g = int(np.argmin(scores))
        if best is None or scores[g] < best[2]:
            best = (pressure, float(mu_p[g]), float(scores[g]))
    pressure, best_mu_p, _ = best
    offsets = _fit_offsets(train, real, spread, pressure, best_mu_p, grid.offsets, config)
    com = {name: np.tile(o, (len(grid.refine), 1)) for name, o in offsets.items()}
    tries = best_mu_p * np.asarray(grid.refine, float)
    sim, _ = simulate(train, pressure, tries, MU_G, com, engine=FIT_ENGINE, config=config)
    scores = nmse(sim, real[None]).mean(axis=1)
    g = int(np.argmin(scores))
    return Fit(pressure, float(tries[g]), offsets, float(scores[g]), searched)


def _fit_offsets(
    train: PushSet,
    real: np.ndarray,
    spread: np.ndarray,
    pressure: str,
    mu_p: float,
    offsets: np.ndarray,
    config,
) -> dict[str, np.ndarray]:
    """Per object, the offset of `offsets` (M, 2) m whose simulation makes the smallest share of
    the training NMSE: the NMSE sums squared errors over pushes, so each object's share is its
    own pushes' sum of squared errors over the denominators, and the objects' choices are
    independent."""
    names = train.objects()
    m = len(offsets)
    com = {name: offsets for name in set(names)}
    sim, _ = simulate(
        train, pressure, np.full(m, mu_p), MU_G, com, engine=FIT_ENGINE, config=config
    )
    share = np.sum((sim - real[None]) ** 2 / spread, axis=2)  # (M, N)
    return {
        name: offsets[int(np.argmin(share[:, names == name].sum(axis=1)))]
        for name in sorted(set(names))
    }
