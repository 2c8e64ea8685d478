"""com_estimation: Algorithm 1 (or a QP baseline) per trial, the error after each push and
whether the true CoM stays in the region.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry, quantities, region
from evtjax.calibrated import estimate_schedule, predicted_containment
from evtjax.errors import EvtjaxError, input_error
from evtjax.estimate import baselines, pushnet
from evtjax.estimate.algorithm1 import EstimateConfig, initial_regions, region_stats, run_algorithm1
from evtjax.estimate.contacts import outline_contacts
from evtjax.estimate.output import region_outline_mm
from evtjax.experiments.base import (
    ERROR_FIELDS,
    Experiment,
    cached_scene,
    check_calibration,
    deg,
    engine_choices,
    mass_configs,
    physics_fields,
    push_config,
    sample_coms,
    trial_physics_params,
    validate_block_objects,
)
from evtjax.objects import ObjectSpec, load_library
from evtjax.perception import Camera, perceive
from evtjax.pipeline import push_source, run_method
from evtjax.schema import Field, Study, column_name, param_key

if TYPE_CHECKING:
    from evtjax.estimate.algorithm1 import PushFn
    from evtjax.types import Contacts, RegionGrid

ESTIMATE_METHODS = ("evt", "evt1", "qp-uniform", "qp-evt", "pushnet")
# The columns of Algorithm 1 calibrated by algorithm.calibration (beside the uncalibrated ones).
CALIBRATED = "evt_calibrated"


def fields() -> dict[str, Field]:
    return {
        # Low and high friction (Fig. 13 splits at mu_p 0.5); the CoMs of the paper's lead-block
        # configurations.
        **physics_fields(
            engine_choices(), mu_p={"uniform": [0.05, 1.0]}, com="blocks", distance_mm=50.0
        ),
        **ERROR_FIELDS,
        "algorithm.methods": Field(
            "choices",
            ["evt", "evt1"],
            "evt: Algorithm 1 with +C_n; evt1: with C_p; pushnet: the learned estimator (the "
            "shipped checkpoint) on random pushes; every method runs on the same trials",
            choices=ESTIMATE_METHODS,
        ),
        "algorithm.pushes": quantities.PUSHES.field("most pushes per trial (T)"),
        "algorithm.candidates": Field(
            "int", 64, "candidate contacts scored per push", lo=4, hi=512
        ),
        "algorithm.stop_fraction": Field(
            "number",
            0.99,
            "stop when no sense would shrink the region below this fraction",
            lo=0.5,
            hi=1.0,
        ),
        "algorithm.calibration": Field(
            "path",
            None,
            "a calibration file (`evtjax calibrate`): Algorithm 1 also runs calibrated as "
            "`evtjax estimate --calibration --target-containment` does (columns evt_calibrated_*, "
            "predicted_containment), on the trials and execution errors of evt (else evt1)",
        ),
        "algorithm.target_containment": Field(
            "number",
            None,
            "with algorithm.calibration: the final region's containment to keep, in (0, 1)",
            lo=0.0,
            hi=1.0,
        ),
        "algorithm.grid": Field(
            "choice", 256, "raster cells per side", choices=(64, 128, 256, 512)
        ),
        "normals.source": Field(
            "choice",
            "perception",
            "perception: the synthetic camera and Eq. 1, once "
            "per chunk at a random pose; exact: true normals with bound delta_deg",
            choices=("perception", "exact"),
        ),
        "normals.px_per_mm": quantities.PX_PER_MM.field("camera scale"),
        # Exact normals have no error: their bound is only a margin (the ZMTEP experiments'
        # 3 deg is the size of the error they draw).
        "normals.delta_deg": quantities.DELTA.field("bound given to exact normals", default=0.5),
    }


def chunk_contacts(study: Study, spec: ObjectSpec, key: jax.Array) -> Contacts:
    """(M,) contact candidates shared by a chunk's trials."""

    v = study.values
    m = v["algorithm.candidates"]
    if v["normals.source"] == "exact":
        return outline_contacts(
            spec, m, math.radians(v["normals.delta_deg"]), d_e=v["assumed.d_e_mm"] * 1e-3
        )

    key_pose, key_perceive = jax.random.split(key)
    theta, du, dv = np.asarray(jax.random.uniform(key_pose, (3,), minval=-1.0, maxval=1.0))
    camera = Camera.fit(
        spec,
        px_per_m=v["normals.px_per_mm"] * 1e3,
        theta=float(theta * math.pi),
        offset_px=(float(du) / 2, float(dv) / 2),
    )
    return perceive(spec, camera, key_perceive, m=m)


def trial_push_fn(
    study: Study, spec: ObjectSpec, params: dict, com: np.ndarray, config: np.ndarray
) -> PushFn:
    """The chunk's push source: the MVT itself, or the simulator with the trials' true values."""

    v = study.values
    return push_source(
        spec,
        com,
        params["true_mu_p"],
        v["physics.engine"],
        lambda: (
            cached_scene(spec, v["physics.pressure"]),
            trial_physics_params(study, spec, params, com, config),
        ),
        v["physics.distance_mm"] * 1e-3,
        math.radians(v["assumed.theta_pt_deg"]),
        push_config(v),
    )


def _run_com_estimation(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    v = study.values
    n = study.chunk_size
    com, config = sample_coms(
        spec, param_key(key, "com"), n, v["true.com"], trials, v["true.com_margin_mm"] * 1e-3
    )
    contacts = chunk_contacts(study, spec, param_key(key, "perception"))
    batched = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n, *np.shape(x))), contacts)
    grid = study_grid(study, spec)
    push_fn = trial_push_fn(study, spec, params, com, config)
    out: dict[str, np.ndarray] = {
        "block_config": config,
        "mass_config": mass_configs(study, spec, config),
        "com_x_mm": com[:, 0] * 1e3,
        "com_y_mm": com[:, 1] * 1e3,
        "mean_delta_deg": np.full(
            n, float(np.degrees(np.mean(np.asarray(contacts.delta)[np.asarray(contacts.valid)])))
        ),
        "alpha_deg": deg(np.arctan(params["true_mu_p"])),
    }

    methods = v["algorithm.methods"]
    qp_config = baselines.QPConfig(
        pushes=v["algorithm.pushes"],
        distance=v["physics.distance_mm"] * 1e-3,
        d_e=v["assumed.d_e_mm"] * 1e-3,
        theta_e=math.radians(v["assumed.theta_e_deg"]),
    )
    # Algorithm 1 runs for evt and evt1, and for evt's pushes under qp-evt (the paper's QP-EVT
    # reuses EVT-CoM's pushes); the QP baselines add their own columns.
    runs = [m for m in ("evt", "evt1") if m in methods or (m == "evt" and "qp-evt" in methods)]
    problem = (spec, grid, batched, com, push_fn)
    for method in runs:
        cfg = _estimate_config(study, method)
        # evt's run under qp-evt is QP-EVT's Algorithm 1: one run for both methods' columns.
        with_qp = method == "evt" and "qp-evt" in methods
        keys = (param_key(key, f"pushes/{method}"), param_key(key, "qp-evt"))
        run = run_method("qp-evt" if with_qp else method, problem, keys, cfg, qp_config)
        rec = run.record
        if with_qp:
            _qp_columns(out, "qp_evt", run.point, rec.initial_error)
            out["qp_evt_broken_pushes"] = (rec.broken & rec.pushed).sum(axis=1)
        if method in methods:
            alpha = np.arctan(params["true_mu_p"])
            _algorithm1_columns(out, method, rec, loss_causes(spec, rec, batched, cfg, alpha), grid)
    if "qp-uniform" in methods:
        keys = (None, param_key(key, "qp-uniform"))
        qp = run_method("qp-uniform", problem, keys, None, qp_config).point
        _, _, error0, _ = region_stats(
            grid, initial_regions(grid, spec, n), jnp.asarray(com, jnp.float32)
        )
        _qp_columns(out, "qp_uniform", qp, np.asarray(error0))
        out["qp_uniform_broken_pushes"] = qp.broken.sum(axis=1)
    if "pushnet" in methods:
        keys = (None, param_key(key, "pushnet"))
        net = run_method("pushnet", problem, keys, None, qp_config, checkpoint=_shipped_pushnet())
        _qp_columns(out, "pushnet", net.point, net.point.centroid_error)
        out["pushnet_broken_pushes"] = net.point.broken.sum(axis=1)
    if v["algorithm.calibration"] is not None:
        calibrated = (spec, grid, contacts, batched, com, push_fn, np.arctan(params["true_mu_p"]))
        out |= _calibrated_columns(study, out, key, *calibrated)
    out["broken"] = np.zeros(n, bool)
    for method in methods + ((CALIBRATED,) if CALIBRATED in _prefixes(out) else ()):
        out["broken"] |= out[f"{method.replace('-', '_')}_broken_pushes"] > 0
    return out


@functools.cache
def _shipped_pushnet():
    """The shipped checkpoint, read once per process."""
    return pushnet.load_checkpoint()


def _prefixes(out: dict) -> set[str]:
    return {k[: -len("_n_pushes")] for k in out if k.endswith("_n_pushes")}


def _calibrated_columns(study, out, key, spec, grid, contacts, batched, com, push_fn, alpha):
    """Algorithm 1 calibrated as `evtjax estimate --calibration --target-containment` is (the
    schedule from the chunk's candidates, no friction assumed), with the key of the uncalibrated
    run it is compared with: the same execution errors. Per trial the predicted containment (the
    union bound over the pushes made) and the target; a target the file cannot support is
    recorded in `calibration_refused` (the calibrated columns then blank)."""
    v = study.values
    base = "evt" if "evt" in v["algorithm.methods"] else "evt1"
    n = study.chunk_size
    path = v["algorithm.calibration"]
    cols = {
        "target_containment": np.full(n, v["algorithm.target_containment"]),
        "calibration_sha256": np.full(n, hashlib.sha256(Path(path).read_bytes()).hexdigest()),
    }
    cfg = _estimate_config(study, base)
    try:
        schedule, uppers = estimate_schedule(
            check_calibration(study, "algorithm.calibration"),
            spec,
            contacts,
            cfg,
            0.0,
            v["algorithm.target_containment"],
        )
    except EvtjaxError as err:
        blank = {k: _blank(c) for k, c in out.items() if k.startswith(f"{base}_")}
        cols |= {f"{CALIBRATED}_{k[len(base) + 1 :]}": c for k, c in blank.items()}
        reason = str(err).removeprefix("--target-containment: ")
        return cols | {
            "predicted_containment": np.full(n, np.nan),
            "calibration_refused": np.full(n, reason),
            "calibrated_schedule": np.full(n, ""),
        }
    cfg = dataclasses.replace(cfg, schedule=schedule)
    rec = run_algorithm1(spec, grid, batched, com, push_fn, param_key(key, f"pushes/{base}"), cfg)
    _algorithm1_columns(cols, CALIBRATED, rec, loss_causes(spec, rec, batched, cfg, alpha), grid)
    chosen = ", ".join(f"{variant} x{scale:g}" for variant, scale in schedule)
    return cols | {
        "predicted_containment": predicted_containment(uppers, rec.pushed),
        "calibration_refused": np.full(n, ""),
        "calibrated_schedule": np.full(n, chosen),
    }


def _blank(column: np.ndarray) -> np.ndarray:
    """A column of the same dtype (chunks must agree) with nothing in it: NaN, False, 0 or ''."""
    column = np.asarray(column)
    if column.dtype.kind == "f":
        return np.full(column.shape, np.nan, dtype=column.dtype)
    if column.dtype.kind in "US":
        return np.full(column.shape, "")
    return np.zeros_like(column)


def validate(study: Study, library) -> None:
    """Beyond the fields: the lead-block objects, and a calibration with its target (both or
    neither, as `evtjax estimate` asks), the target in (0, 1), an EVT-CoM method to calibrate."""
    validate_block_objects(study, library)
    v = study.values
    target, path = v["algorithm.target_containment"], v["algorithm.calibration"]
    if target is not None and path is None:
        raise input_error(
            study.path, "algorithm.target_containment", "algorithm.calibration beside it"
        )
    if path is None:
        return
    if target is None:
        raise input_error(
            study.path, "algorithm.calibration", "algorithm.target_containment beside it"
        )
    if not 0.0 < target < 1.0:
        raise input_error(study.path, "algorithm.target_containment", "a number in (0, 1)", target)
    if not {"evt", "evt1"} & set(v["algorithm.methods"]):
        raise input_error(
            study.path,
            "algorithm.methods",
            "evt or evt1 among them with algorithm.calibration (the run it is compared with)",
            list(v["algorithm.methods"]),
        )
    check_calibration(study, "algorithm.calibration")


def _estimate_config(study: Study, method: str) -> EstimateConfig:
    """Algorithm 1's settings from the study: the +C_n rule for evt, C_p for evt1."""
    v = study.values
    return EstimateConfig(
        variant="evt1" if method == "evt1" else "band",
        pushes=v["algorithm.pushes"],
        distance=v["physics.distance_mm"] * 1e-3,
        d_e=v["assumed.d_e_mm"] * 1e-3,
        theta_e=math.radians(v["assumed.theta_e_deg"]),
        theta_pt=math.radians(v["assumed.theta_pt_deg"]),
        stop_fraction=v["algorithm.stop_fraction"],
        applied_scale=v["assumed.applied_scale"],
    )


def _algorithm1_columns(out: dict, method: str, rec, losses, grid) -> None:
    """A method's columns: error, area and containment after each push and at the end, how the
    pushes went, where and why the true CoM was first lost, and the final region (JSON, mm)."""
    out[f"{method}_initial_error_mm"] = rec.initial_error * 1e3
    for t in range(rec.error.shape[1]):
        out[f"{method}_error_mm_{t + 1}"] = rec.error[:, t] * 1e3
        out[f"{method}_area_mm2_{t + 1}"] = rec.area[:, t] * 1e6
        out[f"{method}_contained_{t + 1}"] = rec.contained[:, t]
    out[f"{method}_error_mm"] = rec.error[:, -1] * 1e3
    out[f"{method}_area_mm2"] = rec.area[:, -1] * 1e6
    out[f"{method}_contained"] = rec.contained[:, -1]
    out[f"{method}_ever_lost"] = ~rec.contained.all(axis=1)
    out[f"{method}_n_pushes"] = rec.n_pushes
    out[f"{method}_broken_pushes"] = (rec.broken & rec.pushed).sum(axis=1)
    out[f"{method}_inconsistent"] = rec.inconsistent
    out[f"{method}_inconsistent_at"] = rec.inconsistent_at + 1  # push number, 0: never
    out[f"{method}_undecided_pushes"] = (rec.pushed & (rec.sense == 0)).sum(axis=1)
    out[f"{method}_multi_contact_pushes"] = (rec.pushed & (rec.finger_contacts > 1)).sum(1)
    out[f"{method}_lost_at"], out[f"{method}_lost_cause"] = losses
    out[f"{method}_region_mm"] = np.array(
        [
            json.dumps(region_outline_mm(grid, jax.tree.map(lambda x, i=i: x[i], rec.regions)))
            for i in range(len(rec.n_pushes))
        ]
    )


# Why the true CoM was first cut away, in the order loss_causes checks them.
LOSS_CAUSES = (
    "multi_contact",
    "sense_against_mvt",
    "normal_outside_bound",
    "evt1_alpha",
    "unexplained",
)


def loss_causes(
    spec: ObjectSpec, rec, contacts, config, alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per trial (B,): the push (1-based, 0 if never) whose update first cut the true CoM away,
    and why, in the order checked: more than one finger contact at once (the MVT assumes one),
    an observed sense other than the MVT's vote on the true quantities (the simulator or the
    theta_PT threshold), the true normal at the actual contact outside the candidate's bound
    [n_r, n_l] (perception), alpha below delta - theta_e for the EVT 1 variant (outside its
    provable range), or none of these ('unexplained': a failure of the rule itself)."""
    batch = rec.contained.shape[0]
    lost = rec.pushed & ~rec.contained
    first = np.where(lost.any(axis=1), np.argmax(lost, axis=1), -1)
    cause = np.array([""] * batch, dtype=object)
    boundary = spec.boundary
    for i in np.flatnonzero(first >= 0):
        t = first[i]
        k = rec.candidate[i, t]
        _, normal, _ = boundary.at(boundary.project(rec.actual_contact[i, t][None])[0])
        estimate = np.asarray(contacts.n)[i, k]
        off = abs(
            math.atan2(geometry.cross(estimate, normal[0]), float(np.dot(estimate, normal[0])))
        )
        delta = float(np.asarray(contacts.delta)[i, k])
        variant, _, theta_e = config.round_rule(t)  # a calibrated run's rule differs per push
        if rec.finger_contacts[i, t] > 1:
            cause[i] = "multi_contact"
        elif rec.sense[i, t] != rec.predicted[i, t]:
            cause[i] = "sense_against_mvt"
        elif off > delta + 1e-6:
            cause[i] = "normal_outside_bound"
        elif variant == "evt1" and alpha[i] < delta - theta_e:
            cause[i] = "evt1_alpha"
        else:
            cause[i] = "unexplained"
    return first + 1, cause.astype(str)


def _qp_columns(out: dict, prefix: str, qp, initial_error: np.ndarray) -> None:
    """A QP baseline's estimate error after each number of pushes, like Algorithm 1's columns."""
    out[f"{prefix}_initial_error_mm"] = np.asarray(initial_error) * 1e3
    for t in range(qp.error.shape[1]):
        out[f"{prefix}_error_mm_{t + 1}"] = qp.error[:, t] * 1e3
    out[f"{prefix}_error_mm"] = qp.error[:, -1] * 1e3
    out[f"{prefix}_n_pushes"] = qp.n_used[:, -1]


def study_grid(study: Study, spec: ObjectSpec) -> RegionGrid:
    """The study's raster for this object: one cell size for all objects (the largest sets it)."""

    library = load_library()
    hulls = [library[name].hull for name in study.objects]
    grids = region.make_grid(hulls, n=study.values["algorithm.grid"])
    return grids[study.objects.index(spec.name)]


EXPERIMENT = Experiment(
    name="com_estimation",
    description="Algorithm 1 per trial: error after each push and containment of the true CoM",
    fields=fields(),
    run_chunk=_run_com_estimation,
    validate=validate,
    conditions=("object", "category", column_name("true.mu_p")),
)
