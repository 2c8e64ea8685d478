"""single_push: one push per trial, the vote and both update rules checked against the true CoM."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry, voting
from evtjax.errors import input_error
from evtjax.experiments.base import (
    ERROR_FIELDS,
    Experiment,
    cached_scene,
    deg,
    engine_choices,
    physics_fields,
    push_config,
    rerun_columns,
    sample_coms,
    sample_contacts,
    trial_physics_params,
    validate_block_objects,
)
from evtjax.objects import ObjectSpec
from evtjax.schema import Field, Study, param_key
from evtjax.sim.push import finger_pushes
from evtjax.sim.push import push as sim_push


def fields() -> dict[str, Field]:
    return {
        # Frictions from far below to far above the normal bounds, so that alpha sweeps across
        # delta +- theta_e (the report bins the failures by delta - alpha); CoMs anywhere in the
        # hull, not only the lead-block ones.
        **physics_fields(
            engine_choices(), mu_p={"uniform": [0.05, 1.0]}, com="hull", distance_mm=50.0
        ),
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
    validate_block_objects(study, library)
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


@dataclasses.dataclass(frozen=True)
class _Draws:
    """A chunk's drawn trials, (n, ...) numpy: the true contact, inward normal and edge id, the
    true CoM and its block configuration, the estimated normal, the commanded push direction,
    the applied contact offset (m) and direction error (rad), and the rule's quantities: alpha
    and delta (rad), the push angle from the estimate (rad), and the bounds d_e (m), theta_e
    (rad)."""

    contact: np.ndarray
    normal_true: np.ndarray
    edge: np.ndarray
    com: np.ndarray
    config: np.ndarray
    est: np.ndarray
    commanded: np.ndarray
    offset: np.ndarray
    direction_error: np.ndarray
    alpha: np.ndarray
    delta: np.ndarray
    push_angle: np.ndarray
    d_e: float
    theta_e: float


def _run_single_push(
    study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray
) -> dict:
    draws = _draw(study, spec, params, key, trials)
    if study.values["physics.engine"] == "mvt":
        actual_contact, actual_direction, sense, out = _mvt_outcome(spec, draws)
    else:
        actual_contact, actual_direction, sense, out = _simulated_outcome(
            study, spec, params, draws
        )
    out.update(_rule_columns(params, draws, actual_contact, actual_direction, sense))
    out["cause_band"], out["cause_evt1"] = failure_causes(out, draws.d_e, draws.theta_e)
    # What `evtjax push` needs besides the per-trial columns to rerun a trial (the report's
    # list of unexplained failures).
    return out | rerun_columns(study.values, len(sense))


# Why a rule cut the true CoM away, in the order checked (issue 14's categories). The first five
# are assumptions the rules need that did not hold; "sense_against_mvt_contacts" and
# "sense_against_mvt_slip" are the physics disagreeing with the quasi-static MVT on the true
# quantities, with the departure named (the contacts not held in at least 99% of the steps, or
# the contact sliding over 1 mm inside the cone); a disagreement without one is "unexplained".
FAILURE_CAUSES = (
    "broken",
    "contact_lost",
    "multi_contact",
    "execution_beyond_bounds",
    "evt1_alpha",
    "sense_against_mvt_contacts",
    "sense_against_mvt_slip",
    "unexplained",
)
HELD_FRAC = 0.99
SLIP_MM = 1.0


def failure_causes(c: dict, d_e: float, theta_e: float) -> tuple[np.ndarray, np.ndarray]:
    """(B,) str per variant: '' where its rule kept the true CoM, else the first of
    FAILURE_CAUSES that holds, from a chunk's columns (outcome and rule columns)."""
    beyond = (np.abs(c["contact_offset_mm"]) > d_e * 1e3 + 1e-9) | (
        np.abs(np.radians(c["direction_error_deg"])) > theta_e + 1e-9
    )
    against = (c["sense"] != 0) & (c["sense"] != c["mvt_sense"])
    held = np.minimum(c["ground_contact_frac"], c["finger_contact_frac"]) >= HELD_FRAC
    slipped = c["push_inside_cone"] & (np.abs(c["slid_mm"]) > SLIP_MM)
    checks = dict(
        broken=np.asarray(c["broken"], bool),
        contact_lost=np.asarray(c["contact_lost"], bool),
        multi_contact=np.asarray(c["finger_contacts"]) > 1,
        execution_beyond_bounds=beyond,
        sense_against_mvt_contacts=against & ~held,
        sense_against_mvt_slip=against & held & slipped,
    )
    causes = []
    for variant, kept in (("band", c["kept_band"]), ("evt1", c["kept_evt1"])):
        # C_p below delta - theta_e is outside its sound range; the band rule has no such limit.
        below = ~np.asarray(c["evt1_sound"], bool) if variant == "evt1" else np.zeros_like(beyond)
        open_ = ~np.asarray(kept, bool)
        cause = np.where(open_, "unexplained", "").astype(object)
        for name in FAILURE_CAUSES[:-1]:
            hit = open_ & (below if name == "evt1_alpha" else checks[name])
            cause[hit] = name
            open_ &= ~hit
        causes.append(cause.astype(str))
    return causes[0], causes[1]


def _draw(study: Study, spec: ObjectSpec, params: dict, key: jax.Array, trials: np.ndarray):
    """The chunk's contacts, CoMs, estimated normals and execution errors, each from its own key."""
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
    push_angle = np.radians(params["physics_push_angle_deg"])
    return _Draws(
        contact=contact,
        normal_true=normal_true,
        edge=edge,
        com=com,
        config=config,
        est=est,
        commanded=np.asarray(geometry.rotate(jnp.asarray(est), push_angle)),
        offset=scale * d_e * unit("contact_offset"),
        direction_error=scale * theta_e * unit("direction_error"),
        alpha=np.arctan(params["true_mu_p"]),
        delta=delta,
        push_angle=push_angle,
        d_e=d_e,
        theta_e=theta_e,
    )


def _mvt_outcome(spec: ObjectSpec, d: _Draws):
    """The MVT itself decides (ideal quasi-static pushing, no motion): the actual contact and
    direction, the sense, and the outcome columns."""
    n = len(d.contact)
    boundary = spec.boundary
    s, _ = boundary.project(d.contact)
    actual_contact, _, _ = boundary.at(s + d.offset)
    actual_direction = np.asarray(geometry.rotate(jnp.asarray(d.commanded), d.direction_error))
    sense = np.asarray(
        jax.vmap(voting.mvt_vote)(d.alpha, d.normal_true, actual_contact, actual_direction, d.com)
    )
    columns = dict(
        dtheta_deg=np.full(n, np.nan),
        initial_sense=sense,
        broken=np.zeros(n, bool),
        contact_lost=np.zeros(n, bool),
        slid_mm=np.zeros(n),
        finger_contacts=np.ones(n, np.int32),
        ground_contact_frac=np.ones(n),  # ideal quasi-static pushing holds both contacts
        finger_contact_frac=np.ones(n),
    )
    return actual_contact, actual_direction, sense, columns


def _simulated_outcome(study: Study, spec: ObjectSpec, params: dict, d: _Draws):
    """The pushes simulated with the trials' true quantities: the actual contact and direction,
    the observed sense (beyond theta_PT), and the outcome columns."""
    v = study.values
    scene = cached_scene(spec, v["physics.pressure"])
    physics_params = trial_physics_params(study, spec, params, d.com, d.config)
    pushes = finger_pushes(
        d.contact,
        d.commanded,
        distance=v["physics.distance_mm"] * 1e-3,
        contact_offset=d.offset,
        direction_error=d.direction_error,
    )
    outcome = sim_push(
        scene, physics_params, pushes, engine=v["physics.engine"], config=push_config(v)
    )
    actual_contact = np.asarray(outcome.contact, dtype=float)
    actual_direction = np.asarray(outcome.direction, dtype=float)
    dtheta = np.asarray(outcome.dtheta, dtype=float)
    sense = np.asarray(voting.observed_sense(dtheta, math.radians(v["assumed.theta_pt_deg"])))
    columns = dict(
        dtheta_deg=deg(dtheta),
        initial_sense=np.asarray(outcome.initial_sense),
        broken=np.asarray(outcome.broken),
        contact_lost=np.asarray(outcome.contact_lost),
        slid_mm=np.asarray(outcome.slid) * 1e3,
        finger_contacts=np.asarray(outcome.finger_contacts, np.int32),
        ground_contact_frac=np.asarray(outcome.ground_contact_frac, float),
        finger_contact_frac=np.asarray(outcome.finger_contact_frac, float),
    )
    return actual_contact, actual_direction, sense, columns


def _rule_columns(params: dict, d: _Draws, actual_contact, actual_direction, sense) -> dict:
    """What was drawn and applied, the MVT's vote on the true quantities, and whether each
    update rule kept the true CoM for the observed sense."""
    predicted, kept_band, kept_evt1 = _votes_and_rules(
        d.alpha,
        d.normal_true,
        actual_contact,
        actual_direction,
        d.com,
        d.est,
        d.delta,
        d.d_e,
        d.theta_e,
        sense,
        d.contact,
        d.commanded,
        d.push_angle,
    )
    push_offset = np.arctan2(
        geometry.cross(d.normal_true, actual_direction), np.sum(d.normal_true * actual_direction, 1)
    )
    return dict(
        edge=d.edge,
        block_config=d.config,
        com_x_mm=d.com[:, 0] * 1e3,
        com_y_mm=d.com[:, 1] * 1e3,
        contact_x_mm=d.contact[:, 0] * 1e3,
        contact_y_mm=d.contact[:, 1] * 1e3,
        normal_true_deg=deg(geometry.angle_of(d.normal_true)),
        normal_est_deg=deg(geometry.angle_of(d.est)),
        actual_contact_x_mm=actual_contact[:, 0] * 1e3,
        actual_contact_y_mm=actual_contact[:, 1] * 1e3,
        actual_direction_deg=deg(geometry.angle_of(actual_direction)),
        contact_offset_mm=d.offset * 1e3,
        direction_error_deg=deg(d.direction_error),
        alpha_deg=deg(d.alpha),
        delta_minus_alpha_deg=params["assumed_delta_deg"] - deg(d.alpha),
        push_inside_cone=np.abs(push_offset) <= d.alpha,
        sense=sense,
        mvt_sense=np.asarray(predicted),
        kept_band=np.asarray(kept_band),
        kept_evt1=np.asarray(kept_evt1),
        evt1_provable=d.alpha > d.delta + d.theta_e,
        # C_p stays sound down to alpha >= delta - theta_e (DESIGN.md "The CoM region").
        evt1_sound=d.alpha >= d.delta - d.theta_e,
    )


EXPERIMENT = Experiment(
    name="single_push",
    description="one push per trial: does the update rule for the observed sense keep the true CoM "
    "(band variant +C_n and EVT 1 variant C_p)?",
    fields=fields(),
    run_chunk=_run_single_push,
    validate=_validate_single_push,
    conditions=("object", "category"),
)
