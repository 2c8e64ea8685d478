"""What the two ZMTEP experiments (translation, friction_condition) share: their fields, the
planning set-up and the execution of planned pushes with the two-finger pusher.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry, quantities
from evtjax.errors import EvtjaxError
from evtjax.estimate.contacts import outline_contacts
from evtjax.experiments.base import (
    cached_scene,
    physics_fields,
    push_config,
    sample_coms,
    trial_physics_params,
)
from evtjax.experiments.single_push import SLIP_MM
from evtjax.objects import ObjectSpec
from evtjax.perception import Camera, perceive
from evtjax.schema import Field, Study, param_key
from evtjax.sim.config import SIMULATORS
from evtjax.zmtep.execute import TranslationResult, execute_plans
from evtjax.zmtep.planner import PlanningRegion, TranslateConfig, plan_configurations

if TYPE_CHECKING:
    from evtjax.types import Contacts
    from evtjax.zmtep.planner import StableSet


def zmtep_fields(*, mu_p, distance_mm: float) -> dict[str, Field]:
    """The fields both ZMTEP experiments take; each passes its own true friction and push
    length."""
    return {
        **physics_fields(SIMULATORS, mu_p=mu_p, com="blocks", distance_mm=distance_mm),
        "region.radius_mm": Field(
            "number",
            5.0,
            "the planner's CoM region: a regular octagon of this "
            "circumradius around the true CoM (as after an estimation)",
            lo=0.5,
            hi=50.0,
        ),
        "normals.source": Field(
            "choice",
            "synthetic",
            "synthetic: estimated normals the true ones turned "
            "uniformly within delta_deg, bounds +-delta_deg; perception: the camera and "
            "Eq. 1, once per chunk",
            choices=("synthetic", "perception"),
        ),
        # The size of the error synthetic normals are drawn with (com_estimation's 0.5 deg is
        # only a margin on exact normals).
        "normals.delta_deg": quantities.DELTA.field("synthetic normal bound", default=3.0),
        "normals.px_per_mm": quantities.PX_PER_MM.field("camera scale (perception)"),
        "planner.limits": Field(
            "choice",
            "friction",
            "force limits of a configuration: the assumed friction cone shrunk by delta, or "
            "the normal bounds (the paper)",
            choices=("friction", "normal"),
        ),
        "planner.assumed_mu_p": quantities.ASSUMED_MU_P.field(
            "the pusher friction the planner assumes (a lower bound on the true one); left "
            "out: the nominal friction, tan(2 delta) for the largest perceived delta (Eq. 5)"
        ),
        "planner.max_stroke_mm": quantities.MAX_STROKE.field("widest jaw opening"),
        "planner.tolerance_mm": quantities.TOLERANCE.field(
            "one push only when its direction error cannot take the object more than this off "
            "the target; else two (Eq. 6)"
        ),
        "planner.cosine_threshold": quantities.COSINE_THRESHOLD.field(
            "the first version's one-push rule instead of tolerance_mm: one push when a stable "
            "direction is this close (1 - cos) to the target; left out: off"
        ),
        "planner.max_detour": quantities.MAX_DETOUR.field(
            "two pushes should travel at most this many times the target distance; beyond "
            "it for every pair, the pair with the least detour is planned"
        ),
        "planner.asynchrony_mm": quantities.ASYNCHRONY.field(
            "finger 1 touches this much later than finger 0", kind="dist"
        ),
    }


def synthetic_contacts(spec: ObjectSpec, key: jax.Array, m: int, delta: float) -> Contacts:
    """(M,) candidates on the true outline whose estimated normals are the true ones turned
    uniformly within +-delta, with bounds +-delta: the truth inside [n_r, n_l], not at its centre."""

    exact = outline_contacts(spec, m, delta)
    turn = jax.random.uniform(key, (m,), minval=-delta, maxval=delta)
    n = geometry.rotate(exact.n, turn)
    return dataclasses.replace(
        exact, n=n, n_l=geometry.rotate(n, delta), n_r=geometry.rotate(n, -delta)
    )


def zmtep_setup(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> tuple[np.ndarray, np.ndarray, list[StableSet | EvtjaxError], TranslateConfig]:
    """The chunk's true CoMs, contacts, per-CoM stable sets (or the EvtjaxError that says why
    there are none) and physics parameters, shared by both ZMTEP experiments. The plans see the
    assumed friction only, never the trials' true one."""

    v = study.values
    n = study.chunk_size
    com, config = sample_coms(
        spec, param_key(key, "com"), n, v["true.com"], trials, v["true.com_margin_mm"] * 1e-3
    )
    if v["normals.source"] == "synthetic":
        contacts = synthetic_contacts(
            spec, param_key(key, "normals"), 64, math.radians(v["normals.delta_deg"])
        )
    else:
        camera = Camera.fit(spec, px_per_m=v["normals.px_per_mm"] * 1e3)
        contacts = perceive(spec, camera, param_key(key, "perception"), m=64)
    tconfig = TranslateConfig(
        limits=v["planner.limits"],
        max_stroke=v["planner.max_stroke_mm"] * 1e-3,
        tolerance=v["planner.tolerance_mm"] * 1e-3,
        cosine_threshold=v["planner.cosine_threshold"],
        assumed_mu_p=v["planner.assumed_mu_p"],
        max_detour=v["planner.max_detour"],
    )
    octagon = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], 1)
    stable = {}
    for i in range(n):
        cache_key = tuple(np.round(com[i], 9))
        if cache_key not in stable:
            region = PlanningRegion.from_outline(com[i] + v["region.radius_mm"] * 1e-3 * octagon)
            try:
                stable[cache_key] = plan_configurations(
                    spec,
                    contacts,
                    region,
                    param_key(key, "pairs"),
                    config=tconfig,
                )
            except EvtjaxError as err:
                stable[cache_key] = err
    per_trial = [stable[tuple(np.round(com[i], 9))] for i in range(n)]
    return com, config, per_trial, tconfig


def execute_planned(
    study, spec, params, com, config, plans, index, tconfig, engine=None
) -> TranslationResult:
    """The plans of trials `index` on the jaw scene with those trials' true parameters, on the
    study's engine or `engine`."""

    v = study.values
    scene = cached_scene(spec, v["physics.pressure"], pusher="jaw", max_stroke=tconfig.max_stroke)
    physics_params = jax.tree.map(
        lambda x: jnp.asarray(x)[index], trial_physics_params(study, spec, params, com, config)
    )
    return execute_plans(
        scene,
        physics_params,
        [plans[i] for i in index],
        asynchrony=params["planner_asynchrony_mm"][index] * 1e-3,
        engine=engine or v["physics.engine"],
        config=tconfig,
        quasistatic=push_config(v).quasistatic,
    )


def execute_and_rerun(
    study, spec, params, com, config, plans, index, tconfig
) -> tuple[TranslationResult, TranslationResult]:
    """The plans of trials `index` on the study's engine, and the same plans (true CoM,
    friction, speed, commanded asynchrony) on the quasi-static engine, where the theorems hold
    exactly: where the two disagree, the physics departed from the theory's model."""
    result = execute_planned(study, spec, params, com, config, plans, index, tconfig)
    if study.values["physics.engine"] == "quasistatic":
        return result, result
    rerun = execute_planned(
        study, spec, params, com, config, plans, index, tconfig, engine="quasistatic"
    )
    return result, rerun


def plan_outcomes(result: TranslationResult) -> dict:
    """(B,) per plan, its worst push: the largest |rotation| relative to the pusher (deg), the
    touch asynchrony and finger slide of largest size (mm, signed; NaN where a finger never
    touched), every finger of every push touched, a finger lost contact, broken."""
    pushed = np.arange(2)[None, :] < result.n_pushes[:, None]

    def worst(x):  # (B, P, ...) -> (B,): the entry of largest size over the pushes made
        x = np.where(pushed.reshape(pushed.shape + (1,) * (x.ndim - 2)), x, 0.0)
        x = x.reshape(len(x), -1)
        k = np.argmax(np.nan_to_num(np.abs(x), nan=np.inf), axis=1)
        return np.take_along_axis(x, k[:, None], 1)[:, 0]

    return {
        "rotation_deg": np.degrees(np.abs(worst(result.relative_rotation))),
        "touch_asynchrony_mm": worst(result.touch_asynchrony) * 1e3,
        "slid_mm": worst(result.slid) * 1e3,
        "touched": (result.touched | ~pushed[:, :, None]).all((1, 2)),
        "contact_lost": (result.contact_lost & pushed[:, :, None]).any((1, 2)),
        "broken": np.asarray(result.broken, bool),
    }


def outcome_columns(n: int, index: np.ndarray, result, rerun, max_rotation_deg: float) -> dict:
    """(n,) columns of the executed plans of trials `index` (NaN / False elsewhere; result and
    rerun None where nothing ran): the study engine's (plan_outcomes; its rotation and broken
    stay the experiment's own columns) and, prefixed qs_, the quasi-static rerun's, with
    qs_translated."""
    out = {}
    for prefix, res in (("", result), ("qs_", rerun)):
        values = {} if res is None else plan_outcomes(res)
        for name, kind in _OUTCOME_KINDS.items():
            if prefix or name not in ("rotation_deg", "broken"):
                column = np.full(n, np.nan) if kind == "f" else np.zeros(n, bool)
                if res is not None:
                    column[index] = values[name]
                out[prefix + name] = column
    out["qs_translated"] = out["qs_rotation_deg"] <= max_rotation_deg
    return out


_OUTCOME_KINDS = dict(
    rotation_deg="f",
    touch_asynchrony_mm="f",
    slid_mm="f",
    touched="b",
    contact_lost="b",
    broken="b",
)


# Why a push that the theory promised would translate did not, in order: the first that holds.
# The theorem's assumptions first (broken: tipped or penetrated; a finger never touched; the
# fingers did not touch together), then the quasi-static rerun of the same plan: where it
# translated, the physics departed from the theory's model, by the first mechanism measured in
# the rollout; where it rotated too, the theory, the planner or this code is wrong.
ZMTEP_CAUSES = (
    "broken",
    "finger_missed",
    "asynchrony_beyond",
    "jaw_bounce",
    "contact_lost",
    "finger_slip",
    "physics_unnamed",
    "unexplained",
)
# The planner assumes both fingers touch at once (TranslateConfig has no asynchrony; the
# planner.asynchrony_mm field is an execution error it never sees). A finger 1 mm late lets
# the object turn by about 1 mm / opening before both touch, 1.1 deg at the narrowest openings
# these studies plan (about 50 mm), half the 2 deg success threshold.
ASYNCHRONY_MM = 1.0
# The touch travels are float32: a measured 1.0000011 mm is 1 mm, not beyond it.
_FLOAT32_MM = 1e-4
# Twice the quasi-static engine's step (QuasistaticConfig.step, 0.5 mm): its touch travel is
# known to one step, so a smaller difference from MuJoCo's is no bounce.
JAW_BOUNCE_MM = 1.0


def failure_causes(c: dict, failed: np.ndarray, max_rotation_deg: float) -> np.ndarray:
    """(B,) str: '' where a push did not fail, else the first of ZMTEP_CAUSES that holds, from
    the columns of outcome_columns and `broken`. failed: (B,) bool, a push (or plan) that the
    theory promised would translate rotated past max_rotation_deg.

    finger_slip: MuJoCo's contacts slid SLIP_MM further along their edges than the
    quasi-static rerun's (a stable configuration sticks; the rerun's own slide is its 0.5 mm
    step). On friction_condition.toml (issue 14) it was every failure, and half the pushes that
    translated slid as far; MuJoCo's rotation follows slide / opening (correlation 0.96). In four
    rectangle pushes examined step by step (two failures, two that translated), the fingers'
    friction cones were full in 44-88% of the in-push steps, the vertical friction taking a
    median 53-93% of the cone's radius against the slider hopping on its pads (its ground
    contact unloaded in 37-46% of the steps): too little friction was left in the plane, and
    the contacts crept along their edges.
    """
    qs_ok = np.asarray(c["qs_rotation_deg"]) <= max_rotation_deg
    asynchrony = np.asarray(c["touch_asynchrony_mm"], float)
    with np.errstate(invalid="ignore"):
        bounce = np.abs(asynchrony - c["qs_touch_asynchrony_mm"]) > JAW_BOUNCE_MM
        slip = np.abs(c["slid_mm"]) - np.abs(c["qs_slid_mm"]) > SLIP_MM
        checks = dict(
            broken=np.asarray(c["broken"], bool),
            finger_missed=~np.asarray(c["touched"], bool),
            asynchrony_beyond=np.abs(asynchrony) > ASYNCHRONY_MM + _FLOAT32_MM,
            jaw_bounce=qs_ok & bounce,
            contact_lost=qs_ok & np.asarray(c["contact_lost"], bool) & ~c["qs_contact_lost"],
            finger_slip=qs_ok & slip,
            physics_unnamed=qs_ok,
        )
    open_ = np.asarray(failed, bool).copy()
    cause = np.where(open_, "unexplained", "").astype(object)
    for name, hit in checks.items():
        hit = open_ & hit
        cause[hit] = name
        open_ &= ~hit
    return cause.astype(str)
