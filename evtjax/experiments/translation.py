"""translation: modified ZMTEP plans executed with the two-finger pusher (Table I errors)."""

from __future__ import annotations

import jax
import numpy as np

from evtjax.errors import EvtjaxError
from evtjax.experiments.base import Experiment
from evtjax.experiments.zmtep import execute_planned, zmtep_fields, zmtep_setup
from evtjax.objects import ObjectSpec
from evtjax.schema import Field, Study
from evtjax.zmtep.planner import plan_translation


def fields() -> dict[str, Field]:
    return {
        # Table I's setting: friction high enough that Eq. 5 (alpha >= 2 delta) holds for the
        # synthetic normals' bound, so the plans' pushes translate.
        **zmtep_fields(mu_p=0.8, distance_mm=50.0),
        "target.direction_deg": Field(
            "dist",
            {"grid": [0, 40, 80, 120, 160, 200, 240, 280, 320]},
            "target displacement direction",
            lo=-360.0,
            hi=360.0,
        ),
        "target.distance_mm": Field(
            "dist", {"grid": [100.0, 180.0]}, "target displacement length", lo=1.0, hi=1000.0
        ),
    }


def _run_translation(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    n = study.chunk_size
    com, config, stables, tconfig = zmtep_setup(study, spec, params, key, trials)
    angle = np.radians(params["target_direction_deg"])
    target = (params["target_distance_mm"] * 1e-3)[:, None] * np.stack(
        [np.cos(angle), np.sin(angle)], 1
    )
    plans, why = [], np.array([""] * n, dtype=object)
    for i in range(n):
        try:
            if isinstance(stables[i], EvtjaxError):
                raise stables[i]
            plans.append(plan_translation(stables[i], target[i], tconfig))
        except EvtjaxError as err:
            plans.append(None)
            why[i] = str(err)
    planned = np.array([p is not None for p in plans])
    out = {
        "block_config": config,
        "com_x_mm": com[:, 0] * 1e3,
        "com_y_mm": com[:, 1] * 1e3,
        "planned": planned,
        "unplanned_reason": why.astype(str),
        "n_pushes": np.zeros(n, np.int64),
        "translation_error_mm": np.full(n, np.nan),
        "rotation_error_deg": np.full(n, np.nan),
        "relative_translation_mm_1": np.full(n, np.nan),
        "relative_translation_mm_2": np.full(n, np.nan),
        "relative_rotation_deg_1": np.full(n, np.nan),
        "relative_rotation_deg_2": np.full(n, np.nan),
        "friction_condition_ok": np.zeros(n, bool),
        "spans_plane": np.array(
            [not isinstance(s, EvtjaxError) and s.spans_plane for s in stables]
        ),
        "broken": np.zeros(n, bool),
    }
    index = np.flatnonzero(planned)
    if index.size:
        result = execute_planned(study, spec, params, com, config, plans, index, tconfig)
        out["n_pushes"][index] = result.n_pushes
        out["translation_error_mm"][index] = result.translation_error * 1e3
        out["rotation_error_deg"][index] = np.degrees(np.abs(result.rotation_error))
        for k in range(2):
            out[f"relative_translation_mm_{k + 1}"][index] = result.relative_translation[:, k] * 1e3
            out[f"relative_rotation_deg_{k + 1}"][index] = np.degrees(
                np.abs(result.relative_rotation[:, k])
            )
        out["friction_condition_ok"][index] = [
            all(p.friction_ok for p in plans[i].pushes) for i in index
        ]
        out["broken"][index] = result.broken
    return out


EXPERIMENT = Experiment(
    name="translation",
    description="modified ZMTEP plans executed with the two-finger pusher: Table I errors",
    fields=fields(),
    run_chunk=_run_translation,
)
