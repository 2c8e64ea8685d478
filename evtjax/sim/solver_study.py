"""Timestep and iteration study (the evidence for SolverConfig's defaults): native rollouts of the
same pushes under several solver settings against a fine reference (`evtjax bench physics`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from evtjax.objects import get_object
from evtjax.sim.config import PushConfig
from evtjax.sim.push import finger_pushes, make_params, push
from evtjax.sim.scene import Scene, SceneConfig, SolverConfig, build_scene

STUDY_SETTINGS = ((4e-3, 10), (2e-3, 4), (2e-3, 10), (1e-3, 10), (2e-3, 50))
STUDY_REFERENCE = (0.5e-3, 100)


def solver_study(
    objects: tuple[str, ...] = ("rectangle", "ellipse", "l-shape"),
    settings: tuple[tuple[float, int], ...] = STUDY_SETTINGS,
    reference: tuple[float, int] = STUDY_REFERENCE,
    pressures: tuple[str, ...] = ("pads", "corners"),
) -> list[dict]:
    """Native rollouts of the same pushes under several (timestep s, Newton iterations) and a
    fine reference; one row per setting: steps per 50 mm push at 50 mm/s, and the worst and
    median |Δθ| (deg) (and the worst per speed) and |Δ displacement| (mm) against the reference
    over every object,
    pressure model, speed (30, 150 mm/s) and line offset (-15, -8, 0, 8, 15 mm from the CoM).
    The contact time constant stays 4 ms in every row, so only the discretisation changes."""

    def outcomes(dt, iterations):
        results = []
        for name in objects:
            spec = get_object(name)
            for pressure in pressures:
                solver = SolverConfig(
                    timestep=dt, iterations=iterations, ls_iterations=max(iterations, 10)
                )
                scene = build_scene(spec, SceneConfig(pressure=pressure, solver=solver))
                contact, direction = study_pushes(scene)
                speeds = np.repeat([0.03, 0.15], len(contact) // 2)
                params = make_params(spec, len(contact), com=[0.0, 0.0], speed=speeds)
                out = push(
                    scene,
                    params,
                    finger_pushes(contact, direction),
                    engine="mujoco",
                    config=dataclasses.replace(PushConfig(), step_bucket=1),
                )
                results.append((np.asarray(out.dtheta), np.asarray(out.displacement)))
        return (np.concatenate([r[0] for r in results]), np.concatenate([r[1] for r in results]))

    ref_theta, ref_disp = outcomes(*reference)
    fast = np.tile(np.repeat([False, True], 5), len(objects) * len(pressures))
    rows = []
    for dt, iterations in (*settings, reference):
        theta, disp = (
            (ref_theta, ref_disp) if (dt, iterations) == reference else outcomes(dt, iterations)
        )
        dtheta = np.degrees(np.abs(theta - ref_theta))
        ddisp = np.linalg.norm(disp - ref_disp, axis=1) * 1e3
        rows.append(
            dict(
                timestep_ms=dt * 1e3,
                iterations=iterations,
                steps_per_push=math.ceil(((0.052 + 2e-3) / 0.05 + PushConfig().settle_time) / dt),
                dtheta_max_deg=float(dtheta.max()),
                dtheta_median_deg=float(np.median(dtheta)),
                dtheta_max_deg_30mm_s=float(dtheta[~fast].max()),
                dtheta_max_deg_150mm_s=float(dtheta[fast].max()),
                disp_max_mm=float(ddisp.max()),
                disp_median_mm=float(np.median(ddisp)),
            )
        )
    return rows


def study_pushes(
    scene: Scene, offsets=(-15e-3, -8e-3, 0.0, 8e-3, 15e-3)
) -> tuple[np.ndarray, np.ndarray]:
    """Pushes along +y from the bottom of the outline, with the line offset by `offsets` m from
    the centroid, twice (for two speeds): contact (2 N, 2) m and direction (2 N, 2).
    The bottom point under the centroid is where a vertical line meets the outline lowest."""
    contact = []
    for dx in offsets:
        x = dx
        ys = _vertical_hits(scene.outline, x)
        contact.append([x, ys.min()])
    contact = np.asarray(contact * 2)
    return contact, np.tile([0.0, 1.0], (len(contact), 1))


def _vertical_hits(outline: np.ndarray, x: float) -> np.ndarray:
    """y of every crossing of the vertical line at x with the closed outline (V, 2)."""
    a, b = outline, np.roll(outline, -1, axis=0)
    ys = []
    for (x0, y0), (x1, y1) in zip(a, b, strict=True):
        if (x0 - x) * (x1 - x) <= 0 and x0 != x1:
            ys.append(y0 + (x - x0) / (x1 - x0) * (y1 - y0))
    return np.asarray(ys)
