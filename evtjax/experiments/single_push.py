"""single_push: one push per trial, the vote and both update rules checked against the true CoM."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry, quantities, voting
from evtjax.errors import input_error
from evtjax.experiments.base import (
    ERROR_FIELDS,
    Experiment,
    cached_scene,
    deg,
    engine_choices,
    mass_configs,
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
from evtjax.sim.config import MUJOCO_ENGINES
from evtjax.sim.push import finger_pushes
from evtjax.sim.push import push as sim_push
from evtjax.sim.scene import SceneConfig


def fields() -> dict[str, Field]:
    return {
        # Frictions from far below to far above the normal bounds, so that alpha sweeps across
        # delta +- theta_e (the report bins the failures by delta - alpha); CoMs anywhere in the
        # hull, not only the lead-block ones.
        **physics_fields(
            engine_choices(), mu_p={"uniform": [0.05, 1.0]}, com="hull", distance_mm=50.0
        ),
        **ERROR_FIELDS,
        "assumed.delta_deg": quantities.DELTA.field(
            "perceived contact normal error bound (half angle)", kind="dist", default=3.0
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
    out["mass_config"] = mass_configs(study, spec, draws.config)
    out["straight_edge"] = np.array([spec.edges[e].straight for e in draws.edge])
    near = near_a_vertex(spec, actual_contact, out["slid_mm"], SceneConfig().finger_radius)
    out["near_vertex"] = near
    causes = failure_causes(out, draws.d_e, draws.theta_e, near)
    # The failures no named departure explains are pushed again slowly (slow_* columns), and
    # named physics_speed where that push does not fail.
    out.update(_slow_rerun(study, spec, params, draws, causes))
    causes = failure_causes(out, draws.d_e, draws.theta_e, near)
    out.update({f"cause_{kind}": cause for kind, cause in causes.items()})
    # What `evtjax push` needs besides the per-trial columns to rerun a trial (the report's
    # list of unexplained failures).
    return out | rerun_columns(study.values, len(sense))


# Why a rule cut the true CoM away, EVT 2's sense changed, or the sense went against the MVT's
# vote, in the order checked. First the assumptions a theorem needs that did not hold; then
# "physics_*": the same push on the quasi-static engine does not fail (qs_* columns), and the
# MuJoCo rollout names the departure from quasi-static pushing: only the initial sense differs
# from the rerun's (the touch's impact), the contact slid over SLIP_MM more than there, the
# finger's or the ground's contact was loaded in under HELD_FRAC of the steps, or else the same
# push at SLOW_SPEED_MM_S does not fail (the slider's dynamics at the drawn speed). A
# disagreement without a named departure is "physics_unnamed", and the report counts it as
# unexplained, like "unexplained": the quasi-static engine fails too, with every assumption met.
ASSUMPTION_CAUSES = (
    "broken",
    "contact_lost",
    "multi_contact",
    "near_vertex",
    "execution_beyond_bounds",
    "evt1_alpha",
    "push_outside_cone",
    "curved_edge",
    "sense_changed_in_push",
)
PHYSICS_CAUSES = (
    "physics_touch_impact",
    "physics_slip",
    "physics_finger_contact",
    "physics_ground_hop",
    "physics_speed",
    "physics_unnamed",
)
FAILURE_CAUSES = (*ASSUMPTION_CAUSES, *PHYSICS_CAUSES, "unexplained")
UNEXPLAINED_CAUSES = ("physics_unnamed", "unexplained")
# Each has its results column cause_<kind>; mvt: a decided push inside the cone turned against
# the vote (the report's MVT guarantee).
FAILURE_KINDS = ("band", "evt1", "evt2", "mvt")


def unexplained_failures(r: Mapping) -> np.ndarray:
    """Indices of a results table's (dict of columns') trials that failed with no broken
    assumption and no named departure of the physics, in table order: the pushes a report
    lists with their commands."""
    kinds = [k for k in FAILURE_KINDS if f"cause_{k}" in r]
    if not kinds:
        return np.zeros(0, dtype=int)
    return np.flatnonzero(
        np.any([np.isin(r[f"cause_{k}"], UNEXPLAINED_CAUSES) for k in kinds], axis=0)
    )


HELD_FRAC = 0.99
SLIP_MM = 1.0
# physics_speed: a failure with no named departure is pushed again at this finger speed on native
# MuJoCo (a 50 mm push: about 1 s of CPU), at most SLOW_RERUNS per chunk, in trial order.
SLOW_SPEED_MM_S = 5.0
SLOW_RERUNS = 16


def failure_causes(c: dict, d_e: float, theta_e: float, near_vertex: np.ndarray) -> dict:
    """Per failure kind, (B,) str: '' where it did not fail, else the first of FAILURE_CAUSES
    that holds, from a chunk's outcome and rule columns. Kinds: `band` and `evt1`, the update
    rule cut the true CoM away; `evt2`, the final sense differs from the initial one (EVT 2
    promises it cannot inside the friction cone on a straight edge); `mvt`, a push inside the
    true friction cone turned against the MVT's vote. near_vertex: (B,) bool, the contact came
    within the finger radius of a corner during the push. The slow_* columns (_slow_rerun),
    where present, name physics_speed."""
    beyond = (np.abs(c["contact_offset_mm"]) > d_e * 1e3 + 1e-9) | (
        np.abs(np.radians(c["direction_error_deg"])) > theta_e + 1e-9
    )
    mvt = c["mvt_sense"]
    qs_agrees, slow_ok = _reruns_pass(c)
    checks = dict(
        broken=np.asarray(c["broken"], bool),
        contact_lost=np.asarray(c["contact_lost"], bool),
        multi_contact=np.asarray(c["finger_contacts"]) > 1,
        near_vertex=np.asarray(near_vertex, bool),
        push_outside_cone=~np.asarray(c["push_inside_cone"], bool),
        curved_edge=~np.asarray(c["straight_edge"], bool),
        # The rules read the final sense, the MVT speaks of the initial one: where the push turned
        # the MVT's way first, EVT 2's premises (in the cone, on a straight edge) did not hold.
        sense_changed_in_push=(c["initial_sense"] == mvt) & (c["sense"] != c["initial_sense"]),
        # The finger touches at full speed: the impact turns a slider that barely turns over the
        # first 2 mm, so only the initial sense differs from the quasi-static rerun's.
        physics_touch_impact=(c["initial_sense"] != c["qs_initial_sense"])
        & (c["sense"] == c["qs_sense"]),
        physics_slip=np.abs(c["slid_mm"] - c["qs_slid_mm"]) > SLIP_MM,
        physics_finger_contact=np.asarray(c["finger_contact_frac"]) < HELD_FRAC,
        physics_ground_hop=np.asarray(c["ground_contact_frac"]) < HELD_FRAC,
        physics_unnamed=np.ones_like(beyond),
    )
    changed = (c["initial_sense"] != 0) & (c["sense"] != 0) & (c["initial_sense"] != c["sense"])
    against_vote = np.asarray(c["push_inside_cone"], bool) & (c["sense"] != 0) & (c["sense"] != mvt)
    failed = {
        "band": ~c["kept_band"],
        "evt1": ~c["kept_evt1"],
        "evt2": changed,
        "mvt": against_vote,
    }
    # Which assumptions each theorem needs: the rules hold for any push within the execution
    # bounds (C_p only down to alpha >= |phi| + delta - theta_e); EVT 2 speaks of the true push,
    # inside the cone on a straight edge, whatever its error.
    skip = {
        "band": {"evt1_alpha", "push_outside_cone", "curved_edge"},
        "evt1": {"push_outside_cone", "curved_edge"},
        "evt2": {"execution_beyond_bounds", "evt1_alpha", "sense_changed_in_push"},
        # The MVT speaks of the true push (the actual contact and direction) at its start, on
        # any edge: a curved edge excuses only a sense that changed after it (EVT 2's premise).
        "mvt": {"execution_beyond_bounds", "evt1_alpha", "curved_edge"},
    }
    checks.update(execution_beyond_bounds=beyond, evt1_alpha=~np.asarray(c["evt1_sound"], bool))
    causes = {}
    for kind, fail in failed.items():
        open_ = np.asarray(fail, bool).copy()
        cause = np.where(open_, "unexplained", "").astype(object)
        for name in FAILURE_CAUSES[:-1]:
            if name in skip[kind]:
                continue
            hit = open_ & (slow_ok[kind] if name == "physics_speed" else checks[name])
            if name in PHYSICS_CAUSES:
                hit &= qs_agrees[kind]
            cause[hit] = name
            open_ &= ~hit
        causes[kind] = cause.astype(str)
    return causes


def _reruns_pass(c: dict) -> tuple[dict, dict]:
    """Per failure kind, (B,) bool: the quasi-static rerun (qs_*) does not fail that way, and
    the same push at SLOW_SPEED_MM_S (slow_*, where it ran) does not fail, each by the kind's
    own test."""
    mvt, sense = c["mvt_sense"], c["sense"]
    qs_agrees = {
        # The rules fail on a sense against the MVT's: physics only where the quasi-static
        # engine's sense is the MVT's.
        "band": (sense != mvt) & (c["qs_sense"] == mvt),
        "evt1": (sense != mvt) & (c["qs_sense"] == mvt),
        "evt2": c["qs_initial_sense"] == c["qs_sense"],
        # The MVT fails on the opposite sense: the rerun repeats it only by turning that way too.
        "mvt": c["qs_sense"] != sense,
    }
    none = np.zeros(len(mvt))
    slow = np.asarray(c.get("slow_rerun", none), bool)
    slow_sense = np.asarray(c.get("slow_sense", none))
    slow_initial = np.asarray(c.get("slow_initial_sense", none))
    slow_ok = {
        "band": slow & (slow_sense == mvt),
        "evt1": slow & (slow_sense == mvt),
        "evt2": slow & ((slow_sense == 0) | (slow_initial == 0) | (slow_sense == slow_initial)),
        "mvt": slow & (slow_sense != sense),
    }
    return qs_agrees, slow_ok


def near_a_vertex(
    spec: ObjectSpec, contact: np.ndarray, slid_mm: np.ndarray, radius: float
) -> np.ndarray:
    """(B,) bool: the contact's arc, from where the finger touched to where it ended (slid),
    comes within `radius` of a corner of the outline."""
    corners = spec.corners()
    if not corners.size:
        return np.zeros(len(contact), bool)
    s0, _ = spec.boundary.project(contact)
    s1 = s0 + np.asarray(slid_mm) * 1e-3
    lo, hi = np.minimum(s0, s1)[:, None], np.maximum(s0, s1)[:, None]
    perimeter = spec.perimeter
    gaps = []
    for shift in (-perimeter, 0.0, perimeter):  # the arc may wrap past the outline's start
        c = corners[None, :] + shift
        gaps.append(
            np.where((c >= lo) & (c <= hi), 0.0, np.minimum(np.abs(c - lo), np.abs(c - hi)))
        )
    return np.min(np.minimum.reduce(gaps), axis=1) <= radius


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
        voting.mvt_votes(d.alpha, d.normal_true, actual_contact, actual_direction, d.com)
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
        # The MVT is this engine's physics: nothing to rerun.
        qs_sense=sense,
        qs_initial_sense=sense,
        qs_slid_mm=np.zeros(n),
        qs_broken=np.zeros(n, bool),
    )
    return actual_contact, actual_direction, sense, columns


def _simulated_outcome(study: Study, spec: ObjectSpec, params: dict, d: _Draws):
    """The pushes simulated with the trials' true quantities: the actual contact and direction,
    the observed sense (beyond theta_PT), and the outcome columns. On a MuJoCo engine the same
    pushes also run on the quasi-static engine (qs_* columns): where the two disagree on a
    failed trial, the failure is the simulator's, not the theorem's (failure_causes)."""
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
    theta_pt = math.radians(v["assumed.theta_pt_deg"])

    def run(engine: str) -> tuple:
        outcome = sim_push(scene, physics_params, pushes, engine=engine, config=push_config(v))
        dtheta = np.asarray(outcome.dtheta, dtype=float)
        sense = np.asarray(voting.observed_sense(dtheta, theta_pt))
        return outcome, dtheta, sense

    outcome, dtheta, sense = run(v["physics.engine"])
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
    if v["physics.engine"] == "quasistatic":
        qs, qs_sense = outcome, sense
    else:  # about 1% of a native MuJoCo chunk's time (bench physics: ~250x)
        qs, _, qs_sense = run("quasistatic")
    columns.update(
        qs_sense=qs_sense,
        qs_initial_sense=np.asarray(qs.initial_sense),
        qs_slid_mm=np.asarray(qs.slid) * 1e3,
        qs_broken=np.asarray(qs.broken),
    )
    return np.asarray(outcome.contact, float), np.asarray(outcome.direction, float), sense, columns


def _slow_rerun(
    study: Study, spec: ObjectSpec, params: dict, d: _Draws, causes: dict[str, np.ndarray]
) -> dict:
    """slow_rerun, slow_sense, slow_initial_sense (n,): the first SLOW_RERUNS failures whose
    cause is physics_unnamed, pushed again at SLOW_SPEED_MM_S on native MuJoCo with everything
    else as drawn (a MuJoCo engine's studies only; native MuJoCo takes any batch, so the
    chunk's shapes stay as they are)."""
    n = len(d.com)
    out = dict(
        slow_rerun=np.zeros(n, bool),
        slow_sense=np.zeros(n, np.int8),
        slow_initial_sense=np.zeros(n, np.int8),
    )
    v = study.values
    if v["physics.engine"] not in MUJOCO_ENGINES:
        return out
    unnamed = np.any([c == "physics_unnamed" for c in causes.values()], axis=0)
    idx = np.flatnonzero(unnamed)[:SLOW_RERUNS]
    if idx.size == 0:
        return out
    sub = {name: np.asarray(column)[idx] for name, column in params.items()}
    sub["physics_speed_mm_s"] = np.full(idx.size, SLOW_SPEED_MM_S)
    physics_params = trial_physics_params(study, spec, sub, d.com[idx], d.config[idx])
    pushes = finger_pushes(
        d.contact[idx],
        d.commanded[idx],
        distance=v["physics.distance_mm"] * 1e-3,
        contact_offset=d.offset[idx],
        direction_error=d.direction_error[idx],
    )
    scene = cached_scene(spec, v["physics.pressure"])
    outcome = sim_push(scene, physics_params, pushes, engine="mujoco", config=push_config(v))
    theta_pt = math.radians(v["assumed.theta_pt_deg"])
    out["slow_rerun"][idx] = ~np.asarray(outcome.broken, bool)
    out["slow_sense"][idx] = np.asarray(voting.observed_sense(np.asarray(outcome.dtheta), theta_pt))
    out["slow_initial_sense"][idx] = np.asarray(outcome.initial_sense)
    return out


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
        # C_p stays sound down to alpha >= delta - theta_e (docs/theory.md, "The CoM region"), for a
        # push along the estimated normal; one commanded phi off it is within |phi| + delta of
        # the true normal, so both bounds grow by |phi|.
        evt1_provable=d.alpha > np.abs(d.push_angle) + d.delta + d.theta_e,
        evt1_sound=d.alpha >= np.abs(d.push_angle) + d.delta - d.theta_e,
    )


EXPERIMENT = Experiment(
    name="single_push",
    description="one push per trial: does the update rule for the observed sense keep the true CoM "
    "(band variant +C_n and EVT 1 variant C_p)?",
    fields=fields(),
    run_chunk=_run_single_push,
    validate=_validate_single_push,
    conditions=("object", "category"),
    # The push itself; on a MuJoCo engine the quasi-static check of the same push is quick.
    pushes_per_trial=lambda study: 1.0,
)
