"""What the two ZMTEP experiments (translation, friction_condition) share: their fields, the
planning set-up and the execution of planned pushes with the two-finger pusher.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.errors import EvtjaxError
from evtjax.estimate.contacts import outline_contacts
from evtjax.experiments.base import (
    cached_scene,
    physics_fields,
    push_config,
    sample_coms,
    trial_physics_params,
)
from evtjax.objects import ObjectSpec
from evtjax.perception import Camera, perceive
from evtjax.schema import Field, Study, param_key
from evtjax.zmtep.execute import execute_plans
from evtjax.zmtep.planner import PlanningRegion, TranslateConfig, plan_configurations


def zmtep_fields(*, mu_p, distance_mm: float) -> dict[str, Field]:
    """The fields both ZMTEP experiments take; each passes its own true friction and push
    length."""
    return {
        **physics_fields(
            ("mujoco", "mjx", "quasistatic"), mu_p=mu_p, com="blocks", distance_mm=distance_mm
        ),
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
        "normals.delta_deg": Field("number", 3.0, "synthetic normal bound", lo=0.0, hi=30.0),
        "normals.px_per_mm": Field("number", 2.0, "camera scale (perception)", lo=0.25, hi=20.0),
        "planner.limits": Field(
            "choice",
            "friction",
            "force limits of a configuration: the assumed friction cone shrunk by delta, or "
            "the normal bounds (the paper)",
            choices=("friction", "normal"),
        ),
        "planner.assumed_mu_p": Field(
            "number",
            0.0,
            "the pusher friction the planner assumes (a lower bound on the true one); 0: the "
            "nominal friction, tan(2 delta) for the largest perceived delta (Eq. 5)",
            lo=0.0,
            hi=5.0,
        ),
        "planner.max_stroke_mm": Field("number", 85.0, "widest jaw opening", lo=10.0, hi=500.0),
        "planner.tolerance_mm": Field(
            "number",
            1.0,
            "one push only when its direction error cannot take the object more than this off "
            "the target; else two (Eq. 6)",
            lo=0.0,
            hi=50.0,
        ),
        "planner.cosine_threshold": Field(
            "number",
            -1.0,
            "the first version's one-push rule instead of tolerance_mm: one push when a stable "
            "direction is this close (1 - cos) to the target; negative: off",
            lo=-1.0,
            hi=1.0,
        ),
        "planner.asynchrony_mm": Field(
            "dist", 0.0, "finger 1 touches this much later than finger 0", lo=-20.0, hi=20.0
        ),
    }


def synthetic_contacts(spec: ObjectSpec, key: jax.Array, m: int, delta: float):
    """(M,) candidates on the true outline whose estimated normals are the true ones turned
    uniformly within +-delta, with bounds +-delta: the truth inside [n_r, n_l], not at its centre."""

    exact = outline_contacts(spec, m, delta)
    turn = jax.random.uniform(key, (m,), minval=-delta, maxval=delta)
    n = geometry.rotate(exact.n, turn)
    return dataclasses.replace(
        exact, n=n, n_l=geometry.rotate(n, delta), n_r=geometry.rotate(n, -delta)
    )


def zmtep_setup(study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray):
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
        cosine_threshold=v["planner.cosine_threshold"]
        if v["planner.cosine_threshold"] >= 0
        else None,
        assumed_mu_p=v["planner.assumed_mu_p"] or None,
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


def execute_planned(study, spec, params, com, config, plans, index, tconfig):
    """The plans of trials `index` on the jaw scene with those trials' true parameters."""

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
        engine=v["physics.engine"],
        config=tconfig,
        quasistatic=push_config(v).quasistatic,
    )
