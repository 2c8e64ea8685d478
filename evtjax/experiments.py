"""Experiments a study can run: each ties the stages together for one chunk of trials.

An experiment declares the study fields it takes (with defaults, ranges and what they mean),
checks a parsed study against the library, runs one chunk (static size `chunk_size`) from the
sampled parameters and a key of its own, and returns one column per outcome.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry, voting
from evtjax.errors import input_error
from evtjax.objects import ObjectSpec
from evtjax.schema import Field, Study, param_key


@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    fields: Mapping[str, Field]
    run_chunk: Callable
    validate: Callable
    conditions: tuple[str, ...] = ()


# ---------------------------------------------------------------------------------------------
# Shared pieces


def physics_fields(engines: tuple[str, ...]) -> dict[str, Field]:
    return {
        "physics.engine": Field(
            "choice",
            engines[0],
            "push outcome source: 'mvt' lets the MVT itself "
            "decide (ideal quasi-static pushing, no simulation)",
            choices=engines,
        ),
        "physics.pressure": Field(
            "choice", "pads", "ground pressure model", choices=("pads", "corners")
        ),
        "physics.speed_mm_s": Field("dist", 50.0, "finger speed", lo=1.0, hi=500.0),
        "physics.distance_mm": Field("number", 50.0, "push length", lo=1.0, hi=300.0),
        "true.mu_p": Field(
            "dist", {"uniform": [0.05, 1.0]}, "true pusher-object friction", lo=0.0, hi=5.0
        ),
        "true.mu_g": Field("dist", 0.4, "true object-ground friction", lo=0.0, hi=5.0),
        "true.com_margin_mm": Field(
            "number", 3.0, "CoMs drawn in the hull keep this far from its rim", lo=0.0, hi=50.0
        ),
        "true.com": Field(
            "choice",
            "hull",
            "CoM source: uniform in the hull, or the lead-block configurations in turn",
            choices=("hull", "blocks"),
        ),
    }


ERROR_FIELDS = {
    "assumed.d_e_mm": Field("number", 2.0, "assumed contact position error bound", lo=0.0, hi=50.0),
    "assumed.theta_e_deg": Field(
        "number", 3.0, "assumed push direction error bound", lo=0.0, hi=45.0
    ),
    "assumed.theta_pt_deg": Field("number", 1.0, "pure-translation threshold", lo=0.0, hi=45.0),
    "assumed.applied_scale": Field(
        "number",
        1.0,
        "execution errors are drawn uniformly within this "
        "multiple of the assumed bounds (> 1 tests bound violations)",
        lo=0.0,
        hi=10.0,
    ),
}


def engine_choices() -> tuple[str, ...]:
    from evtjax.physics import ENGINES

    return ("mujoco", "mvt", *[e for e in ENGINES if e != "mujoco"])


_SCENES: dict = {}


def cached_scene(spec: ObjectSpec, pressure: str, pusher: str = "finger", **options):
    """One scene per object, pressure model and pusher for the whole process (compiles are per
    scene). options: further SceneConfig fields (e.g. max_stroke for the jaw)."""
    from evtjax.scene import SceneConfig, build_scene

    key = (str(spec.source), spec.name, pressure, pusher, tuple(sorted(options.items())))
    if key not in _SCENES:
        _SCENES[key] = build_scene(spec, SceneConfig(pressure=pressure, pusher=pusher, **options))
    return _SCENES[key]


def sample_contacts(
    spec: ObjectSpec, key: jax.Array, n: int, edges: str, corner_margin: float, d_e: float = 0.0
):
    """(n, 2) m contact points uniform in arc length over the chosen edges ('any', 'straight',
    'curved'), at least `corner_margin` m along the boundary from any corner and not where the
    finger, within d_e, can reach a second wall (objects.reaches_second_contact), with the
    inward normal (n, 2) of their segment and their edge id (n,)."""
    from evtjax.objects import reaches_second_contact

    arc = spec.admissible_arc(corner_margin, edges)
    point, normal, _ = spec.boundary.at(arc)
    arc = arc[~reaches_second_contact(point, normal, spec.outline_samples(), d_e=d_e)]
    if arc.size == 0:
        raise input_error(
            spec.source,
            "contacts",
            f"{edges} edges with contacts {corner_margin * 1e3:g} mm "
            "clear of corners; the object has none",
        )
    point, normal, segment = spec.boundary.at(
        arc[np.asarray(jax.random.choice(key, arc.size, (n,)))]
    )
    return point, normal, spec.segment_edge[segment]


def sample_coms(
    spec: ObjectSpec, key: jax.Array, n: int, source: str, trials: np.ndarray, margin: float = 0.0
):
    """(n, 2) m true CoMs and the lead-block configuration name of each ('' for the hull).
    'hull': uniform in the convex hull shrunk by `margin` m (a CoM at the very rim tips the object
    over when pushed, which says nothing about the theorems)."""
    if source == "hull":
        from evtjax.objects import sample_in_convex_polygon

        inner = spec.polygon.convex_hull.buffer(-margin) if margin > 0 else spec.polygon.convex_hull
        vertices = np.asarray(inner.exterior.coords)[:-1]
        com = sample_in_convex_polygon(key, jnp.asarray(vertices), n)
        return np.asarray(com, dtype=float), np.array([""] * n)
    names = sorted(spec.configs)
    config = np.array([names[i % len(names)] for i in trials])
    coms = {c: spec.mass_properties(c).com_xy for c in names}
    return np.stack([coms[c] for c in config]), config


def deg(angle_rad) -> np.ndarray:
    return np.degrees(np.asarray(angle_rad, dtype=float))


# ---------------------------------------------------------------------------------------------
# single_push: one push per trial, the vote and both update rules checked against the true CoM


def _single_push_fields() -> dict[str, Field]:
    return {
        **physics_fields(engine_choices()),
        **ERROR_FIELDS,
        "assumed.delta_deg": Field(
            "dist", 3.0, "perceived contact normal error bound (half angle)", lo=0.0, hi=45.0
        ),
        "physics.push_angle_deg": Field(
            "dist",
            0.0,
            "commanded push direction, counter-clockwise from the "
            "estimated normal (Alg. 1 pushes along it: 0)",
            lo=-80.0,
            hi=80.0,
        ),
        "true.normal_error_scale": Field(
            "number",
            1.0,
            "true normal drawn uniformly within this multiple of delta around the estimate",
            lo=0.0,
            hi=10.0,
        ),
        "contacts.edges": Field(
            "choice",
            "any",
            "which edges contacts are drawn on",
            choices=("any", "straight", "curved"),
        ),
        "contacts.corner_margin_mm": Field(
            "number",
            10.0,
            "contacts keep this far (along the boundary) from corners",
            lo=0.0,
            hi=100.0,
        ),
    }


def _validate_single_push(study: Study, library) -> None:
    _validate_block_objects(study, library)
    if study.values["contacts.edges"] != "any":
        want = study.values["contacts.edges"] == "straight"
        for i, name in enumerate(study.objects):
            if not any(e.straight == want for e in library[name].edges):
                raise input_error(
                    study.path,
                    f"objects[{i}]",
                    f"an object with {study.values['contacts.edges']} edges",
                    name,
                )


@jax.jit
def _votes_and_rules(
    alpha,
    normal,
    contact,
    push,
    com,
    est,
    delta,
    d_e,
    theta_e,
    sense,
    contact_cmd,
    commanded,
    push_angle,
):
    """Per trial: the MVT's predicted sense (true quantities), and whether the band and the EVT 1
    update rules, applied for the observed sense, keep the true CoM."""
    predicted = jax.vmap(voting.mvt_vote)(alpha, normal, contact, push, com)
    band_n = jax.vmap(voting.normal_band, in_axes=(0, 0, 0, None, None, 0))(
        contact_cmd, est, delta, d_e, theta_e, push_angle
    )
    band_p = jax.vmap(voting.push_band, in_axes=(0, 0, None, None))(
        contact_cmd, commanded, d_e, theta_e
    )
    kept_band = jax.vmap(voting.observation_keeps_point)(band_n, sense, com)
    kept_evt1 = jax.vmap(voting.observation_keeps_point)(band_p, sense, com)
    return predicted, kept_band, kept_evt1


def _run_single_push(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    v = study.values
    n = study.chunk_size
    contact, normal_true, edge = sample_contacts(
        spec,
        param_key(key, "contact"),
        n,
        v["contacts.edges"],
        v["contacts.corner_margin_mm"] * 1e-3,
        v["assumed.d_e_mm"] * 1e-3,
    )
    com, config = sample_coms(
        spec, param_key(key, "com"), n, v["true.com"], trials, v["true.com_margin_mm"] * 1e-3
    )
    delta = np.radians(params["assumed_delta_deg"])

    def unit(name: str) -> np.ndarray:
        """(n,) U(-1, 1) draws from the named key."""
        draw = jax.random.uniform(param_key(key, name), (n,), minval=-1.0, maxval=1.0)
        return np.asarray(draw, dtype=np.float64)

    # The estimate is the true normal turned within the (scaled) bound: the truth then lies in
    # [n_r, n_l] of the estimate, as perception promises.
    est = np.asarray(
        geometry.rotate(
            jnp.asarray(normal_true), -v["true.normal_error_scale"] * delta * unit("normal_error")
        )
    )
    d_e = v["assumed.d_e_mm"] * 1e-3
    theta_e = math.radians(v["assumed.theta_e_deg"])
    scale = v["assumed.applied_scale"]
    offset = scale * d_e * unit("contact_offset")
    direction_error = scale * theta_e * unit("direction_error")
    alpha = np.arctan(params["true_mu_p"])
    push_angle = np.radians(params["physics_push_angle_deg"])
    commanded = np.asarray(geometry.rotate(jnp.asarray(est), push_angle))

    engine = v["physics.engine"]
    out: dict[str, np.ndarray] = {}
    if engine == "mvt":
        boundary = spec.boundary
        s, _ = boundary.project(contact)
        actual_contact, _, _ = boundary.at(s + offset)
        actual_direction = np.asarray(geometry.rotate(jnp.asarray(commanded), direction_error))
        sense = np.asarray(
            jax.vmap(voting.mvt_vote)(alpha, normal_true, actual_contact, actual_direction, com)
        )
        out.update(
            dtheta_deg=np.full(n, np.nan),
            initial_sense=sense,
            broken=np.zeros(n, bool),
            contact_lost=np.zeros(n, bool),
            slid_mm=np.zeros(n),
            finger_contacts=np.ones(n, np.int32),
        )
    else:
        from evtjax.physics import finger_pushes, push

        scene = cached_scene(spec, v["physics.pressure"])
        physics_params = trial_physics_params(study, spec, params, com, config)
        pushes = finger_pushes(
            contact,
            commanded,
            distance=v["physics.distance_mm"] * 1e-3,
            contact_offset=offset,
            direction_error=direction_error,
        )
        outcome = push(scene, physics_params, pushes, engine=engine)
        actual_contact = np.asarray(outcome.contact, dtype=float)
        actual_direction = np.asarray(outcome.direction, dtype=float)
        dtheta = np.asarray(outcome.dtheta, dtype=float)
        sense = np.asarray(voting.observed_sense(dtheta, math.radians(v["assumed.theta_pt_deg"])))
        out.update(
            dtheta_deg=deg(dtheta),
            initial_sense=np.asarray(outcome.initial_sense),
            broken=np.asarray(outcome.broken),
            contact_lost=np.asarray(outcome.contact_lost),
            slid_mm=np.asarray(outcome.slid) * 1e3,
            finger_contacts=np.asarray(outcome.finger_contacts, np.int32),
        )

    predicted, kept_band, kept_evt1 = _votes_and_rules(
        alpha,
        normal_true,
        actual_contact,
        actual_direction,
        com,
        est,
        delta,
        d_e,
        theta_e,
        sense,
        contact,
        commanded,
        push_angle,
    )
    push_offset = np.arctan2(
        geometry.cross(normal_true, actual_direction), np.sum(normal_true * actual_direction, 1)
    )
    out.update(
        edge=edge,
        block_config=config,
        com_x_mm=com[:, 0] * 1e3,
        com_y_mm=com[:, 1] * 1e3,
        contact_x_mm=contact[:, 0] * 1e3,
        contact_y_mm=contact[:, 1] * 1e3,
        normal_true_deg=deg(geometry.angle_of(normal_true)),
        normal_est_deg=deg(geometry.angle_of(est)),
        actual_contact_x_mm=actual_contact[:, 0] * 1e3,
        actual_contact_y_mm=actual_contact[:, 1] * 1e3,
        actual_direction_deg=deg(geometry.angle_of(actual_direction)),
        contact_offset_mm=offset * 1e3,
        direction_error_deg=deg(direction_error),
        alpha_deg=deg(alpha),
        delta_minus_alpha_deg=params["assumed_delta_deg"] - deg(alpha),
        push_inside_cone=np.abs(push_offset) <= alpha,
        sense=sense,
        mvt_sense=np.asarray(predicted),
        kept_band=np.asarray(kept_band),
        kept_evt1=np.asarray(kept_evt1),
        evt1_provable=alpha > delta + theta_e,
        # C_p stays sound down to alpha >= delta - theta_e (DESIGN.md "The CoM region").
        evt1_sound=alpha >= delta - theta_e,
    )
    return out


# ---------------------------------------------------------------------------------------------
# com_estimation: Algorithm 1 per trial (Fig. 12 / 13 / 14)

ESTIMATE_METHODS = ("evt", "evt1", "qp-uniform", "qp-evt")


def _com_estimation_fields() -> dict[str, Field]:
    fields = physics_fields(engine_choices())
    fields["true.com"] = Field(
        "choice", "blocks", fields["true.com"].help, choices=("hull", "blocks")
    )
    return {
        **fields,
        **ERROR_FIELDS,
        "algorithm.methods": Field(
            "choices",
            ["evt", "evt1"],
            "evt: Algorithm 1 with +C_n; evt1: with C_p; every method runs on the same trials",
            choices=ESTIMATE_METHODS,
        ),
        "algorithm.pushes": Field("int", 8, "most pushes per trial (T)", lo=1, hi=64),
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
        "normals.px_per_mm": Field("number", 2.0, "camera scale", lo=0.25, hi=20.0),
        "normals.delta_deg": Field("number", 0.5, "bound given to exact normals", lo=0.0, hi=30.0),
    }


def _validate_block_objects(study: Study, library) -> None:
    if study.values["true.com"] == "blocks":
        for i, name in enumerate(study.objects):
            if not library[name].configs:
                raise input_error(
                    study.path,
                    f"objects[{i}]",
                    "objects with lead-block configurations when true.com = 'blocks'",
                    name,
                )


def chunk_contacts(study: Study, spec: ObjectSpec, key: jax.Array):
    """(M,) contact candidates shared by a chunk's trials."""
    from evtjax.estimate import outline_contacts

    v = study.values
    m = v["algorithm.candidates"]
    if v["normals.source"] == "exact":
        return outline_contacts(
            spec, m, math.radians(v["normals.delta_deg"]), d_e=v["assumed.d_e_mm"] * 1e-3
        )
    from evtjax.perception import Camera, perceive

    key_pose, key_perceive = jax.random.split(key)
    theta, du, dv = np.asarray(jax.random.uniform(key_pose, (3,), minval=-1.0, maxval=1.0))
    camera = Camera.fit(
        spec,
        px_per_m=v["normals.px_per_mm"] * 1e3,
        theta=float(theta * math.pi),
        offset_px=(float(du) / 2, float(dv) / 2),
    )
    return perceive(spec, camera, key_perceive, m=m)


def trial_physics_params(
    study: Study, spec: ObjectSpec, params: dict, com: np.ndarray, config: np.ndarray
):
    """(B,) PushParams of a chunk's true quantities: mass and inertia of each trial's lead-block
    configuration (or of the shell plus blocks of 'A' for CoMs drawn in the hull; the CoM is
    moved, the mass kept), and the drawn frictions and speeds."""
    from evtjax.physics import make_params

    v = study.values
    speed = params["physics_speed_mm_s"] * 1e-3
    if v["true.com"] == "blocks":
        per_config = {c: make_params(spec, 1, config=c) for c in set(config)}
        stacked = jax.tree_util.tree_map(
            lambda *xs: jnp.concatenate(xs), *[per_config[c] for c in config]
        )
        return dataclasses.replace(
            stacked,
            mu_p=jnp.asarray(params["true_mu_p"]),
            mu_g=jnp.asarray(params["true_mu_g"]),
            speed=jnp.asarray(speed),
        )
    mass_config = "A" if "A" in spec.configs else None
    return make_params(
        spec,
        len(com),
        config=mass_config,
        com=com,
        mu_p=params["true_mu_p"],
        mu_g=params["true_mu_g"],
        speed=speed,
    )


def trial_push_fn(
    study: Study, spec: ObjectSpec, params: dict, com: np.ndarray, config: np.ndarray
):
    """The chunk's push source: the MVT itself, or the simulator with the trials' true values."""
    from evtjax.estimate import mvt_push_fn, physics_push_fn

    v = study.values
    if v["physics.engine"] == "mvt":
        return mvt_push_fn(spec, com, params["true_mu_p"])
    physics_params = trial_physics_params(study, spec, params, com, config)
    return physics_push_fn(
        cached_scene(spec, v["physics.pressure"]),
        physics_params,
        v["physics.distance_mm"] * 1e-3,
        math.radians(v["assumed.theta_pt_deg"]),
        v["physics.engine"],
    )


def _run_com_estimation(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    from evtjax.estimate import EstimateConfig, region_outline_mm, run_algorithm1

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
        "com_x_mm": com[:, 0] * 1e3,
        "com_y_mm": com[:, 1] * 1e3,
        "mean_delta_deg": np.full(
            n, float(np.degrees(np.mean(np.asarray(contacts.delta)[np.asarray(contacts.valid)])))
        ),
        "alpha_deg": deg(np.arctan(params["true_mu_p"])),
    }
    from evtjax import baselines

    methods = v["algorithm.methods"]
    pushes = v["algorithm.pushes"]
    qp_config = baselines.QPConfig(
        pushes=pushes,
        distance=v["physics.distance_mm"] * 1e-3,
        d_e=v["assumed.d_e_mm"] * 1e-3,
        theta_e=math.radians(v["assumed.theta_e_deg"]),
    )
    # Algorithm 1 runs for evt and evt1, and for evt's pushes under qp-evt (the paper's QP-EVT
    # reuses EVT-CoM's pushes); the QP baselines add their own columns.
    runs = [m for m in ("evt", "evt1") if m in methods or (m == "evt" and "qp-evt" in methods)]
    for method in runs:
        cfg = EstimateConfig(
            variant="evt1" if method == "evt1" else "band",
            pushes=pushes,
            distance=v["physics.distance_mm"] * 1e-3,
            d_e=v["assumed.d_e_mm"] * 1e-3,
            theta_e=math.radians(v["assumed.theta_e_deg"]),
            theta_pt=math.radians(v["assumed.theta_pt_deg"]),
            stop_fraction=v["algorithm.stop_fraction"],
            applied_scale=v["assumed.applied_scale"],
        )
        history = baselines.RegionHistory()
        rec = run_algorithm1(
            spec,
            grid,
            batched,
            com,
            push_fn,
            param_key(key, f"pushes/{method}"),
            cfg,
            on_round=history if method == "evt" and "qp-evt" in methods else None,
        )
        if method == "evt" and "qp-evt" in methods:
            qp = baselines.qp_evt(
                rec, history.stacked(pushes), grid, spec, com, param_key(key, "qp-evt"), qp_config
            )
            _qp_columns(out, "qp_evt", qp, rec.initial_error)
            out["qp_evt_broken_pushes"] = (rec.broken & rec.pushed).sum(axis=1)
        if method not in methods:
            continue
        out[f"{method}_initial_error_mm"] = rec.initial_error * 1e3
        for t in range(cfg.pushes):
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
        lost_at, cause = loss_causes(spec, rec, batched, cfg, np.arctan(params["true_mu_p"]))
        out[f"{method}_lost_at"] = lost_at
        out[f"{method}_lost_cause"] = cause
        out[f"{method}_region_mm"] = np.array(
            [
                json.dumps(region_outline_mm(grid, jax.tree.map(lambda x, i=i: x[i], rec.regions)))
                for i in range(n)
            ]
        )
    if "qp-uniform" in methods:
        qp = baselines.run_qp_uniform(
            spec, batched, com, push_fn, param_key(key, "qp-uniform"), qp_config
        )
        from evtjax.estimate import initial_regions, region_stats

        _, _, error0, _ = region_stats(
            grid, initial_regions(grid, spec, n), jnp.asarray(com, jnp.float32)
        )
        _qp_columns(out, "qp_uniform", qp, np.asarray(error0))
        out["qp_uniform_broken_pushes"] = qp.broken.sum(axis=1)
    out["broken"] = np.zeros(n, bool)
    for method in methods:
        out["broken"] |= out[f"{method.replace('-', '_')}_broken_pushes"] > 0
    return out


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
        if rec.finger_contacts[i, t] > 1:
            cause[i] = "multi_contact"
        elif rec.sense[i, t] != rec.predicted[i, t]:
            cause[i] = "sense_against_mvt"
        elif off > delta + 1e-6:
            cause[i] = "normal_outside_bound"
        elif config.variant == "evt1" and alpha[i] < delta - config.theta_e:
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


def study_grid(study: Study, spec: ObjectSpec):
    """The study's raster for this object: one cell size for all objects (the largest sets it)."""
    from evtjax import region
    from evtjax.objects import load_library

    library = load_library()
    hulls = [library[name].hull for name in study.objects]
    grids = region.make_grid(hulls, n=study.values["algorithm.grid"])
    return grids[study.objects.index(spec.name)]


# ---------------------------------------------------------------------------------------------
# translation (Table I) and friction_condition (Eq. 5): the modified ZMTEP


def _zmtep_fields() -> dict[str, Field]:
    fields = physics_fields(("mujoco", "mjx"))
    fields["true.com"] = Field(
        "choice", "blocks", fields["true.com"].help, choices=("hull", "blocks")
    )
    fields["true.mu_p"] = Field("dist", 0.8, "true pusher-object friction", lo=0.0, hi=5.0)
    return {
        **fields,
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
        "normals.delta_deg": Field("number", 3.0, "synthetic normal bound", lo=0.0, hi=30.0),
        "normals.px_per_mm": Field("number", 2.0, "camera scale (perception)", lo=0.25, hi=20.0),
        "planner.limits": Field(
            "choice",
            "normal",
            "force limits of a configuration: the normal bounds "
            "(the paper) or the friction cone shrunk by delta",
            choices=("normal", "friction"),
        ),
        "planner.max_stroke_mm": Field("number", 85.0, "widest jaw opening", lo=10.0, hi=500.0),
        "planner.cosine_threshold": Field(
            "number",
            0.005,
            "one push when a stable direction is this close (1 - cos) to the target",
            lo=0.0,
            hi=1.0,
        ),
        "planner.asynchrony_mm": Field(
            "dist", 0.0, "finger 1 touches this much later than finger 0", lo=-20.0, hi=20.0
        ),
    }


def synthetic_contacts(spec: ObjectSpec, key: jax.Array, m: int, delta: float):
    """(M,) candidates on the true outline whose estimated normals are the true ones turned
    uniformly within +-delta, with bounds +-delta: the truth inside [n_r, n_l], not at its centre."""
    from evtjax.estimate import outline_contacts

    exact = outline_contacts(spec, m, delta)
    turn = jax.random.uniform(key, (m,), minval=-delta, maxval=delta)
    n = geometry.rotate(exact.n, turn)
    return dataclasses.replace(
        exact, n=n, n_l=geometry.rotate(n, delta), n_r=geometry.rotate(n, -delta)
    )


def _zmtep_setup(study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray):
    """The chunk's true CoMs, contacts, per-CoM stable sets (or the EvtjaxError that says why
    there are none) and physics parameters, shared by both ZMTEP experiments."""
    from evtjax.errors import EvtjaxError
    from evtjax.translate import PlanningRegion, TranslateConfig, plan_configurations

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
        from evtjax.perception import Camera, perceive

        camera = Camera.fit(spec, px_per_m=v["normals.px_per_mm"] * 1e3)
        contacts = perceive(spec, camera, param_key(key, "perception"), m=64)
    tconfig = TranslateConfig(
        limits=v["planner.limits"],
        max_stroke=v["planner.max_stroke_mm"] * 1e-3,
        cosine_threshold=v["planner.cosine_threshold"],
    )
    octagon = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], 1)
    stable = {}
    for i in range(n):
        cache_key = (tuple(np.round(com[i], 9)), float(params["true_mu_p"][i]))
        if cache_key not in stable:
            region = PlanningRegion.from_outline(com[i] + v["region.radius_mm"] * 1e-3 * octagon)
            try:
                stable[cache_key] = plan_configurations(
                    spec,
                    contacts,
                    region,
                    param_key(key, "pairs"),
                    mu_p=float(params["true_mu_p"][i]),
                    config=tconfig,
                )
            except EvtjaxError as err:
                stable[cache_key] = err
    per_trial = [
        stable[(tuple(np.round(com[i], 9)), float(params["true_mu_p"][i]))] for i in range(n)
    ]
    return com, config, per_trial, tconfig


def _execute_planned(study, spec, params, com, config, plans, index, tconfig):
    """The plans of trials `index` on the jaw scene with those trials' true parameters."""
    from evtjax.translate import execute_plans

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
    )


def _run_translation(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    from evtjax.errors import EvtjaxError
    from evtjax.translate import plan_translation

    n = study.chunk_size
    com, config, stables, tconfig = _zmtep_setup(study, spec, params, key, trials)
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
        result = _execute_planned(study, spec, params, com, config, plans, index, tconfig)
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


def _run_friction_condition(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    """One push per trial with a stable configuration drawn at random from the planner's set."""
    from evtjax.errors import EvtjaxError
    from evtjax.translate import Plan, configuration_push

    v = study.values
    n = study.chunk_size
    com, config, stables, tconfig = _zmtep_setup(study, spec, params, key, trials)
    pick = np.asarray(jax.random.uniform(param_key(key, "configuration"), (n,)))
    plans = []
    delta = np.full(n, np.nan)
    for i in range(n):
        if isinstance(stables[i], EvtjaxError):
            plans.append(None)
            continue
        k = int(pick[i] * len(stables[i]))
        push_ = configuration_push(stables[i], k, v["physics.distance_mm"] * 1e-3)
        plans.append(Plan(push_.direction * push_.distance, (push_,)))
        delta[i] = stables[i].configs["delta"][k]
    planned = np.array([p is not None for p in plans])
    alpha = np.arctan(params["true_mu_p"])
    out = {
        "block_config": config,
        "com_x_mm": com[:, 0] * 1e3,
        "com_y_mm": com[:, 1] * 1e3,
        "planned": planned,
        "alpha_deg": deg(alpha),
        "delta_deg": deg(delta),
        "alpha_over_delta": alpha / np.maximum(delta, 1e-9),
        "eq5_holds": alpha >= 2 * delta,
        "rotation_deg": np.full(n, np.nan),
        "relative_translation_mm": np.full(n, np.nan),
        "broken": np.zeros(n, bool),
    }
    index = np.flatnonzero(planned)
    if index.size:
        result = _execute_planned(study, spec, params, com, config, plans, index, tconfig)
        out["rotation_deg"][index] = np.degrees(np.abs(result.relative_rotation[:, 0]))
        out["relative_translation_mm"][index] = result.relative_translation[:, 0] * 1e3
        out["broken"][index] = result.broken
    out["translated"] = out["rotation_deg"] <= v["success.max_rotation_deg"]
    return out


def _translation_fields() -> dict[str, Field]:
    return {
        **_zmtep_fields(),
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


def _friction_condition_fields() -> dict[str, Field]:
    fields = _zmtep_fields()
    fields["true.mu_p"] = Field(
        "dist", {"uniform": [0.05, 0.45]}, "true pusher-object friction", lo=0.0, hi=5.0
    )
    fields["physics.distance_mm"] = Field("number", 100.0, "push length", lo=1.0, hi=300.0)
    fields["success.max_rotation_deg"] = Field(
        "number", 2.0, "a push with |rotation| up to this translated", lo=0.0, hi=90.0
    )
    return fields


def _validate_zmtep(study: Study, library) -> None:
    _validate_block_objects(study, library)


def _build() -> dict[str, Experiment]:
    return {
        "single_push": Experiment(
            name="single_push",
            description="one push per trial: does the update rule for the observed sense keep the true CoM "
            "(band variant +C_n and EVT 1 variant C_p)?",
            fields=_single_push_fields(),
            run_chunk=_run_single_push,
            validate=_validate_single_push,
            conditions=("object", "category"),
        ),
        "com_estimation": Experiment(
            name="com_estimation",
            description="Algorithm 1 per trial: error after each push and containment of the true CoM",
            fields=_com_estimation_fields(),
            run_chunk=_run_com_estimation,
            validate=_validate_block_objects,
            conditions=("object", "category", "true_mu_p"),
        ),
        "translation": Experiment(
            name="translation",
            description="modified ZMTEP plans executed with the two-finger pusher: Table I errors",
            fields=_translation_fields(),
            run_chunk=_run_translation,
            validate=_validate_zmtep,
        ),
        "friction_condition": Experiment(
            name="friction_condition",
            description="single ZMTEP pushes: pure translation against alpha / delta (Eq. 5)",
            fields=_friction_condition_fields(),
            run_chunk=_run_friction_condition,
            validate=_validate_zmtep,
        ),
    }


EXPERIMENTS: dict[str, Experiment] = _build()
