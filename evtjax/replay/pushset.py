"""Real pushes pooled over files for the held-out metrics: the non-corner pushes of every file,
their measured outcomes as (dx, dy, dtheta) in O, and their simulation under one pressure model
and a set of frictions and pressure centres."""

from __future__ import annotations

import dataclasses

import numpy as np

from evtjax.replay.dataset import ReplayFile
from evtjax.replay.sim_to_real import Settings, simulate_settings


@dataclasses.dataclass(frozen=True)
class PushSet:
    """N pushes drawn from `files`: push `index[i]` of `files[file[i]]`."""

    files: tuple[ReplayFile, ...]
    file: np.ndarray
    index: np.ndarray

    @classmethod
    def non_corner(cls, files: list[ReplayFile]) -> PushSet:
        """Every non-corner push of the files (the simulator's normal at a vertex is the
        bisector, not the tip's, so corner pushes are left out as in sim_to_real)."""
        picks = [np.flatnonzero(~np.asarray(f.pushes.corner)) for f in files]
        return cls(
            tuple(files),
            np.concatenate([np.full(len(p), i) for i, p in enumerate(picks)]).astype(int),
            np.concatenate(picks).astype(int),
        )

    def __len__(self) -> int:
        return len(self.index)

    def take(self, rows: np.ndarray) -> PushSet:
        return PushSet(self.files, self.file[rows], self.index[rows])

    def field(self, name: str) -> np.ndarray:
        """(N, ...) one RealPushes field (float) of every push."""
        out = None
        for i, f in enumerate(self.files):
            rows = self.file == i
            values = np.asarray(getattr(f.pushes, name), dtype=float)[self.index[rows]]
            if out is None:
                out = np.zeros((len(self), *values.shape[1:]))
            out[rows] = values
        return out

    def real(self) -> np.ndarray:
        """(N, 3) the measured [dx m, dy m, dtheta rad] in O at push start."""
        return np.column_stack([self.field("displacement"), self.field("dtheta")])

    def objects(self) -> np.ndarray:
        """(N,) str the library name of each push's object."""
        return np.array([f.spec.name for f in self.files])[self.file]

    def contact_fraction(self) -> np.ndarray:
        """(N,) the contact's arc length along its object's outline over the perimeter, [0, 1)."""
        out = np.zeros(len(self))
        contact = self.field("contact")
        for i, f in enumerate(self.files):
            rows = self.file == i
            if rows.any():
                s, _ = f.spec.boundary.project(contact[rows])
                out[rows] = (s / f.spec.perimeter) % 1.0
        return out


def simulate(
    pushes: PushSet,
    pressure: str,
    mu_p: np.ndarray,
    mu_g: float,
    com: dict[str, np.ndarray] | None = None,
    engine: str | None = None,
    config=None,
) -> tuple[np.ndarray, np.ndarray]:
    """The pushes under G settings: pusher friction mu_p (G,), ground friction mu_g, and per
    object name the pressure centre com (G, 2) m in O (absent: the centroid). Returns the
    simulated (G, N, 3) [dx m, dy m, dtheta rad] in O and broken (G, N)."""
    g = len(mu_p)
    outputs, broken = np.zeros((g, len(pushes), 3)), np.zeros((g, len(pushes)), bool)
    for i, f in enumerate(pushes.files):
        rows = np.flatnonzero(pushes.file == i)
        if not len(rows):
            continue
        centre = (com or {}).get(f.spec.name, np.zeros((g, 2)))
        settings = Settings(np.asarray(mu_p, float), np.full(g, mu_g), np.asarray(centre, float))
        sim = simulate_settings(f, pushes.index[rows], pressure, settings, engine, config)
        outputs[:, rows, :2] = sim["displacement"]
        outputs[:, rows, 2] = sim["dtheta"]
        broken[:, rows] = sim["broken"]
    return outputs, broken
