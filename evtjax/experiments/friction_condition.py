"""friction_condition: single ZMTEP pushes, pure translation against alpha / delta (Eq. 5)."""

from __future__ import annotations

import jax
import numpy as np

from evtjax.errors import EvtjaxError
from evtjax.experiments.base import Experiment, deg, mass_configs, rerun_columns
from evtjax.experiments.zmtep import (
    execute_and_rerun,
    failure_causes,
    outcome_columns,
    zmtep_fields,
    zmtep_setup,
)
from evtjax.objects import ObjectSpec
from evtjax.schema import Field, Study, param_key
from evtjax.zmtep.planner import Plan, configuration_push, separation_over_region_width


def fields() -> dict[str, Field]:
    return {
        # Frictions whose alpha (3 to 24 deg) spans Eq. 5's threshold 2 delta for the synthetic
        # normals' 3 deg; long pushes, so that a slow turn shows in the rotation.
        **zmtep_fields(mu_p={"uniform": [0.05, 0.45]}, distance_mm=100.0),
        "success.max_rotation_deg": Field(
            "number", 2.0, "a push with |rotation| up to this translated", lo=0.0, hi=90.0
        ),
    }


def _run_friction_condition(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    """One push per trial with a stable configuration drawn at random from the planner's set."""

    v = study.values
    n = study.chunk_size
    com, config, stables, tconfig = zmtep_setup(study, spec, params, key, trials)
    pick = np.asarray(jax.random.uniform(param_key(key, "configuration"), (n,)))
    plans = []
    delta, separation, width, ratio = np.full((4, n), np.nan)
    for i in range(n):
        if isinstance(stables[i], EvtjaxError):
            plans.append(None)
            continue
        k = int(pick[i] * len(stables[i]))
        push_ = configuration_push(stables[i], k, v["physics.distance_mm"] * 1e-3)
        plans.append(Plan(push_.direction * push_.distance, (push_,)))
        delta[i] = stables[i].configs["delta"][k]
        (separation[i],), (width[i],), (ratio[i],) = separation_over_region_width(
            push_.contacts[None], push_.direction[None], stables[i].region.hull
        )
    planned = np.array([p is not None for p in plans])
    alpha = np.arctan(params["true_mu_p"])
    out = {
        "block_config": config,
        "mass_config": mass_configs(study, spec, config),
        "com_x_mm": com[:, 0] * 1e3,
        "com_y_mm": com[:, 1] * 1e3,
        "planned": planned,
        "alpha_deg": deg(alpha),
        "delta_deg": deg(delta),
        "alpha_over_delta": alpha / np.maximum(delta, 1e-9),
        "eq5_holds": alpha >= 2 * delta,
        # What calibrate keys zmtep_push by besides alpha / delta (NaN where not planned).
        "contact_separation_mm": separation * 1e3,
        "region_width_mm": width * 1e3,
        "separation_over_region_width": ratio,
        "rotation_deg": np.full(n, np.nan),
        "relative_translation_mm": np.full(n, np.nan),
        "broken": np.zeros(n, bool),
    }
    index = np.flatnonzero(planned)
    out |= _plan_columns(plans, index, n)
    threshold = v["success.max_rotation_deg"]
    result = rerun = None
    if index.size:
        result, rerun = execute_and_rerun(study, spec, params, com, config, plans, index, tconfig)
        out["rotation_deg"][index] = np.degrees(np.abs(result.relative_rotation[:, 0]))
        out["relative_translation_mm"][index] = result.relative_translation[:, 0] * 1e3
        out["broken"][index] = result.broken
    out |= outcome_columns(n, index, result, rerun, threshold)
    out["translated"] = out["rotation_deg"] <= threshold
    failed = planned & out["eq5_holds"] & ~out["translated"]
    out["cause"] = failure_causes(out, failed, threshold)
    return out | rerun_columns(v, n, limit_surface=True)


def _plan_columns(plans, index, n) -> dict:
    """The executed configurations (NaN where there is no plan): contacts (mm, in O), push
    direction (deg) and jaw opening (mm), what `evtjax push --jaw-contact-mm` reruns."""
    out = {f"contact_{k}_{a}_mm": np.full(n, np.nan) for k in (0, 1) for a in "xy"}
    out |= {"direction_deg": np.full(n, np.nan), "width_mm": np.full(n, np.nan)}
    pushes = [plans[i].pushes[0] for i in index]
    for p, i in zip(pushes, index, strict=True):
        for k in (0, 1):
            out[f"contact_{k}_x_mm"][i], out[f"contact_{k}_y_mm"][i] = p.contacts[k] * 1e3
        out["direction_deg"][i] = deg(np.arctan2(p.direction[1], p.direction[0]))
        out["width_mm"][i] = p.width * 1e3
    return out


EXPERIMENT = Experiment(
    name="friction_condition",
    description="single ZMTEP pushes: pure translation against alpha / delta (Eq. 5)",
    fields=fields(),
    run_chunk=_run_friction_condition,
)
