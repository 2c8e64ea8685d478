"""translation: modified ZMTEP plans executed with the two-finger pusher (Table I errors)."""

from __future__ import annotations

import jax
import numpy as np

from evtjax.calibrated import PLAN_MAX_ROTATION_DEG, calibrated_stable, plan_success
from evtjax.errors import EvtjaxError
from evtjax.experiments.base import (
    Experiment,
    check_calibration,
    mass_configs,
    validate_block_objects,
)
from evtjax.experiments.zmtep import (
    execute_and_rerun,
    failure_causes,
    outcome_columns,
    zmtep_fields,
    zmtep_setup,
)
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
        "planner.calibration": Field(
            "path",
            None,
            "a calibration file (`evtjax calibrate`): the configurations are also ranked by "
            "calibrated success, as `evtjax translate --calibration` does, and that plan "
            "executed beside the uncalibrated one (columns calibrated_*, predicted_success)",
        ),
    }


def _run_translation(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    com, config, stables, tconfig = zmtep_setup(study, spec, params, key, trials)
    angle = np.radians(params["target_direction_deg"])
    target = (params["target_distance_mm"] * 1e-3)[:, None] * np.stack(
        [np.cos(angle), np.sin(angle)], 1
    )
    plans, why = _plans(stables, target, tconfig)
    assumed = np.array([np.nan if isinstance(s, EvtjaxError) else s.assumed_mu_p for s in stables])
    out = {
        "block_config": config,
        "mass_config": mass_configs(study, spec, config),
        "com_x_mm": com[:, 0] * 1e3,
        "com_y_mm": com[:, 1] * 1e3,
        "planned": np.array([p is not None for p in plans]),
        "unplanned_reason": why,
        **_executed(study, spec, params, com, config, plans, tconfig, "", assumed),
        "spans_plane": np.array(
            [not isinstance(s, EvtjaxError) and s.spans_plane for s in stables]
        ),
    }
    out["broken"] = out.pop("broken")  # the columns in their former order
    calib = check_calibration(study, "planner.calibration")
    if calib is not None:
        ranked = [
            s if isinstance(s, EvtjaxError) else calibrated_stable(calib, spec.category, s)
            for s in stables
        ]
        out |= _calibrated_columns(
            study, spec, params, com, config, ranked, target, tconfig, assumed
        )
        out["broken"] |= out["calibrated_broken"]
    return out


def _plans(stables, target, tconfig):
    """Each trial's plan (None where there is none) and why not ('' where there is one)."""
    plans, why = [], np.array([""] * len(stables), dtype=object)
    for i, stable in enumerate(stables):
        try:
            if isinstance(stable, EvtjaxError):
                raise stable
            plans.append(plan_translation(stable, target[i], tconfig))
        except EvtjaxError as err:
            plans.append(None)
            why[i] = str(err)
    return plans, why.astype(str)


def _executed(study, spec, params, com, config, plans, tconfig, prefix: str, assumed_mu_p) -> dict:
    """The plans executed: pushes, errors against the target and relative to the pusher (per
    push), Eq. 5 and broken rollouts, the quasi-static rerun and why a plan that promised
    translation rotated (`cause`, as friction_condition's); columns named with `prefix`, NaN
    where there is no plan. assumed_mu_p: (n,) the friction each plan was made with."""
    n = len(plans)
    out = {
        "n_pushes": np.zeros(n, np.int64),
        "translation_error_mm": np.full(n, np.nan),
        "rotation_error_deg": np.full(n, np.nan),
        "relative_translation_mm_1": np.full(n, np.nan),
        "relative_translation_mm_2": np.full(n, np.nan),
        "relative_rotation_deg_1": np.full(n, np.nan),
        "relative_rotation_deg_2": np.full(n, np.nan),
        "friction_condition_ok": np.zeros(n, bool),
        "broken": np.zeros(n, bool),
    }
    index = np.flatnonzero([p is not None for p in plans])
    result = rerun = None
    if index.size:
        result, rerun = execute_and_rerun(study, spec, params, com, config, plans, index, tconfig)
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
    out |= outcome_columns(n, index, result, rerun, PLAN_MAX_ROTATION_DEG)
    rotation = np.fmax(out["relative_rotation_deg_1"], out["relative_rotation_deg_2"])
    # The planner's promise: every push meets Eq. 5 and the true friction is at least the one
    # it planned with (then its configurations are stable for every true normal within delta).
    promised = out["friction_condition_ok"] & (params["true_mu_p"] >= assumed_mu_p)
    failed = promised & ~(rotation <= PLAN_MAX_ROTATION_DEG)
    out["cause"] = failure_causes(out, failed, PLAN_MAX_ROTATION_DEG)
    return {prefix + k: v for k, v in out.items()}


def _calibrated_columns(study, spec, params, com, config, ranked, target, tconfig, assumed):
    """The plans from the calibrated ranking, executed on the same trials: predicted success
    per plan and per push (NaN where a plan has no such push) beside the observed success, every
    push of the plan within calibration's 2 deg relative rotation."""
    plans, why = _plans(ranked, target, tconfig)
    n = len(plans)
    out = {"calibrated_planned": np.array([p is not None for p in plans])}
    out["calibrated_unplanned_reason"] = why
    out |= _executed(study, spec, params, com, config, plans, tconfig, "calibrated_", assumed)
    out["predicted_success"] = np.full(n, np.nan)
    for k in (1, 2):
        out[f"predicted_success_{k}"] = np.full(n, np.nan)
    for i, plan in enumerate(plans):
        if plan is not None:
            out["predicted_success"][i] = plan_success(p.success for p in plan.pushes)
            for k, push in enumerate(plan.pushes[:2], 1):
                out[f"predicted_success_{k}"][i] = push.success
    rotation = np.fmax(
        out["calibrated_relative_rotation_deg_1"], out["calibrated_relative_rotation_deg_2"]
    )
    out["calibrated_succeeded"] = out["calibrated_planned"] & (rotation <= PLAN_MAX_ROTATION_DEG)
    return out


def validate(study: Study, library) -> None:
    """Beyond the fields: the lead-block objects and a readable calibration file."""
    validate_block_objects(study, library)
    check_calibration(study, "planner.calibration")


EXPERIMENT = Experiment(
    name="translation",
    description="modified ZMTEP plans executed with the two-finger pusher: Table I errors",
    fields=fields(),
    run_chunk=_run_translation,
    validate=validate,
)
