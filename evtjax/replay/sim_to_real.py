"""Sim-to-real: a sample of each file's real pushes run through the simulator over a grid of
frictions and ground pressure models, the simulated sense against the real one."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from evtjax import geometry
from evtjax.errors import input_error
from evtjax.replay.dataset import TIP_RADIUS_M, ReplayFile, read_file, unique_paths

# ---------------------------------------------------------------------------------------------
# Part 3: sim-to-real

# The grid of the sim-to-real comparison: Zhou's mu_p = 0.25 +- 0.1 (README "Friction") plus
# the simulator's current default 0.4; three object-ground values around the hex sample's force
# ratio (0.37); and both ground pressure models of docs/physics.md.
SIM_MU_P = (0.15, 0.25, 0.4)
SIM_MU_G = (0.2, 0.3, 0.4)
SIM_PRESSURES = ("pads", "corners")
# Pushes per engine call (simulate_settings): one batch shape, so one compile per engine.
CHUNK_ROWS = 512
SMALL_CHUNK_ROWS = 64


def sim_sample(replay: ReplayFile, n: int, key: np.random.Generator) -> np.ndarray:
    """Indices of up to n non-corner pushes of a file, drawn without replacement (corner pushes
    are left out: the simulator's normal at a vertex is the bisector, not the tip's)."""
    candidates = np.flatnonzero(~np.asarray(replay.pushes.corner))
    if len(candidates) <= n:
        return candidates
    return np.sort(key.choice(candidates, size=n, replace=False))


def simulate_real(
    replay: ReplayFile,
    index: np.ndarray,
    pressure: str,
    mu_p: tuple[float, ...] = SIM_MU_P,
    mu_g: tuple[float, ...] = SIM_MU_G,
    engine: str | None = None,
    config=None,
) -> dict:
    """The pushes `index` of a file simulated from the canonical pose with their measured contact,
    direction, speed and travel, CoM at the centroid, for every (mu_p, mu_g) of the grid.

    Returns (G, K) arrays for the G grid points and K pushes: `dtheta` (rad) and `displacement`
    ((G, K, 2) m, in O) of the simulation, `broken`, and the real `dtheta_real` (K,) and
    `displacement_real` (K, 2).
    """
    grid = [(a, b) for a in mu_p for b in mu_g]
    settings = Settings(
        mu_p=np.array([g[0] for g in grid]),
        mu_g=np.array([g[1] for g in grid]),
        com=np.zeros((len(grid), 2)),
    )
    p = replay.pushes
    return {
        "grid": grid,
        **simulate_settings(replay, index, pressure, settings, engine, config),
        "dtheta_real": np.asarray(p.dtheta, dtype=float)[index],
        "displacement_real": np.asarray(p.displacement, dtype=float)[index],
    }


@dataclasses.dataclass(frozen=True)
class Settings:
    """G simulator settings: pusher friction mu_p (G,), ground friction mu_g (G,) and the CoM,
    where the ground pressure centres, (G, 2) m in O."""

    mu_p: np.ndarray
    mu_g: np.ndarray
    com: np.ndarray

    def __len__(self) -> int:
        return len(self.mu_p)


def simulate_settings(
    replay: ReplayFile,
    index: np.ndarray,
    pressure: str,
    settings: Settings,
    engine: str | None = None,
    config=None,
) -> dict:
    """The K pushes `index` of a file (measured contact, direction, speed and travel) under each
    of G settings: `dtheta` (G, K) rad, `displacement` (G, K, 2) m in O, `broken` (G, K).

    The G * K pushes run in chunks of CHUNK_ROWS (SMALL_CHUNK_ROWS where that holds them all),
    the last padded by repeating its final push
    except on native MuJoCo (which compiles nothing), so that a search over settings and files
    compiles each jitted engine once."""
    from evtjax.sim.push import finger_pushes, make_params, push
    from evtjax.sim.scene import SceneConfig, build_scene

    p = replay.pushes
    scene = build_scene(replay.spec, SceneConfig(pressure=pressure, finger_radius=TIP_RADIUS_M))
    g, k = len(settings), len(index)
    contact = np.asarray(p.contact, dtype=float)[index]
    direction = np.asarray(p.direction, dtype=float)[index]
    # The real tip starts (gap - r) short of the touch; the simulated finger travels this far past it.
    gap = np.asarray(p.gap, dtype=float)[index]
    distance = np.asarray(p.travel, dtype=float)[index] - np.maximum(gap - TIP_RADIUS_M, 0.0)
    speed = np.asarray(p.speed, dtype=float)[index]
    rows = {
        "contact": np.tile(contact, (g, 1)),
        "direction": np.tile(direction, (g, 1)),
        "distance": np.tile(distance, g),
        "speed": np.tile(speed, g),
        "mu_p": np.repeat(settings.mu_p, k),
        "mu_g": np.repeat(settings.mu_g, k),
        "com": np.repeat(settings.com, k, axis=0),
    }
    pad = (engine or default_engine_name()) != "mujoco"
    # A few pushes (a test's subset) run in one small chunk instead of a mostly repeated one.
    size = SMALL_CHUNK_ROWS if g * k <= SMALL_CHUNK_ROWS else CHUNK_ROWS
    outs = []
    for start in range(0, g * k, size):
        chunk = {name: x[start : start + size] for name, x in rows.items()}
        n = len(chunk["speed"])
        if pad:
            chunk = {name: geometry.repeat_last(x, size) for name, x in chunk.items()}
        params = make_params(
            replay.spec,
            len(chunk["speed"]),
            com=chunk["com"],
            mu_p=chunk["mu_p"],
            mu_g=chunk["mu_g"],
            speed=chunk["speed"],
        )
        pushes = finger_pushes(chunk["contact"], chunk["direction"], distance=chunk["distance"])
        out = push(scene, params, pushes, engine=engine, config=config)
        outs.append(
            (
                np.asarray(out.dtheta, dtype=float)[:n],
                np.asarray(out.displacement, dtype=float)[:n],
                np.asarray(out.broken)[:n],
            )
        )
    dtheta, displacement, broken = (np.concatenate(parts) for parts in zip(*outs, strict=True))
    return {
        "dtheta": dtheta.reshape(g, k),
        "displacement": displacement.reshape(g, k, 2),
        "broken": broken.reshape(g, k),
    }


def default_engine_name() -> str:
    from evtjax.sim.engines import default_engine

    return default_engine()


def sim_to_real_report(
    paths: list[str | Path],
    n_per_file: int = 100,
    seed: int = 0,
    engine: str | None = None,
    config=None,
) -> dict:
    """Part 3: per pressure model and (mu_p, mu_g), the error of the simulated dtheta (deg) and
    displacement (mm) against the real pushes (median, 90th percentile, over a subsample of
    `n_per_file` non-corner pushes per file drawn with numpy seed `seed`), and the best fit (the
    smallest median |dtheta error|; the displacement error breaks ties). engine and config
    (a sim.config.PushConfig) choose the physics."""
    if n_per_file < 1:
        raise input_error("replay", "sim_sample", "a count >= 1", n_per_file)
    key = np.random.default_rng(seed)
    every = [read_file(path) for path in unique_paths(paths)[0]]
    drawn = [sim_sample(f, n_per_file, key) for f in every]
    # A file without non-corner pushes (the sample recording is a corner push) adds nothing.
    files = [f for f, i in zip(every, drawn, strict=True) if len(i)]
    picks = [i for i in drawn if len(i)]
    if not files:
        raise input_error("replay", "sim_sample", "at least one file with a non-corner push")
    rows = []
    for pressure in SIM_PRESSURES:
        runs = [
            simulate_real(f, i, pressure, engine=engine, config=config)
            for f, i in zip(files, picks, strict=True)
        ]
        for g, (mu_p, mu_g) in enumerate(runs[0]["grid"]):
            dth = np.concatenate([r["dtheta"][g] - r["dtheta_real"] for r in runs])
            disp = np.concatenate(
                [
                    np.linalg.norm(r["displacement"][g] - r["displacement_real"], axis=1)
                    for r in runs
                ]
            )
            broken = np.concatenate([r["broken"][g] for r in runs])
            ok = ~broken
            dth_deg, disp_mm = np.degrees(np.abs(dth[ok])), disp[ok] * 1e3
            sign = np.concatenate(
                [np.sign(r["dtheta"][g]) == np.sign(r["dtheta_real"]) for r in runs]
            )
            rows.append(
                {
                    "pressure": pressure,
                    "mu_p": mu_p,
                    "mu_g": mu_g,
                    "n": int(ok.sum()),
                    "broken": int(broken.sum()),
                    "dtheta_err_deg_median": round(float(np.median(dth_deg)), 3),
                    "dtheta_err_deg_p90": round(float(np.percentile(dth_deg, 90)), 3),
                    "displacement_err_mm_median": round(float(np.median(disp_mm)), 3),
                    "displacement_err_mm_p90": round(float(np.percentile(disp_mm, 90)), 3),
                    "sense_agree": round(float(sign[ok].mean()), 4),
                }
            )
    best = min(rows, key=lambda r: (r["dtheta_err_deg_median"], r["displacement_err_mm_median"]))
    return {
        "n_per_file": n_per_file,
        "seed": seed,
        "pushes": {str(f.path): int(len(i)) for f, i in zip(every, drawn, strict=True)},
        "grid": rows,
        "best": best,
    }


def format_sim_report(sim: dict) -> str:
    out = [
        f"sim-to-real: {sum(sim['pushes'].values())} non-corner pushes "
        f"(up to {sim['n_per_file']} per file, seed {sim['seed']}), CoM at the centroid",
        "  pressure  mu_p  mu_g    N  broken  |dtheta err| deg med/p90  disp err mm med/p90  sense",
    ]
    for r in sim["grid"]:
        out.append(
            f"  {r['pressure']:<8} {r['mu_p']:>5} {r['mu_g']:>5} {r['n']:>4} {r['broken']:>7}"
            f"  {r['dtheta_err_deg_median']:>10.2f} / {r['dtheta_err_deg_p90']:<8.2f}"
            f"  {r['displacement_err_mm_median']:>8.2f} / {r['displacement_err_mm_p90']:<8.2f}"
            f"  {r['sense_agree']:.3f}"
        )
    b = sim["best"]
    out.append(f"  best fit: {b['pressure']}, mu_p {b['mu_p']}, mu_g {b['mu_g']}")
    return "\n".join(out)
