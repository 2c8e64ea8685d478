"""A single-finger push's contact history, updated at every step, and the outcome fields it gives
at the end (the definitions of docs/physics.md, "Outcome of a push")."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from evtjax.sim.config import OutcomeThresholds


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactRecord:
    """What a step's contact search saw (per trial): gap () m, the finger's distance from the
    outline minus its radius (negative while it overlaps); arc () m, the contact's arc length;
    stretches () int32, how many separate stretches of the outline are within touch_tol."""

    arc: jax.Array
    gap: jax.Array
    stretches: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class History:
    """The contact history of a push (each field () per trial).

    touched: the finger has touched; s_first, theta_first, arc_first: the finger travel (m), the
    slider's turn (rad) and the contact's arc length (m) at the first touch; arc_last: the arc
    length at the last touch; sense_turn, sense_set: the turn over the first sense_travel after
    the touch, once read; last_touch: the travel at the last step within lost_tol; lost: the
    finger lost the contact while moving; overlap: the deepest overlap (m); stretches: the most
    separate stretches of outline touched at once.
    """

    arc_first: jax.Array
    arc_last: jax.Array
    last_touch: jax.Array
    lost: jax.Array
    overlap: jax.Array
    s_first: jax.Array
    sense_set: jax.Array
    sense_turn: jax.Array
    stretches: jax.Array
    theta_first: jax.Array
    touched: jax.Array


def untouched() -> History:
    """The contact history of a push before the finger touches."""
    zero = jnp.zeros(())
    return History(
        touched=jnp.zeros((), bool),
        s_first=zero,
        theta_first=zero,
        arc_first=zero,
        arc_last=zero,
        sense_turn=zero,
        sense_set=jnp.zeros((), bool),
        last_touch=jnp.full((), -jnp.inf),
        lost=jnp.zeros((), bool),
        overlap=jnp.full((), -jnp.inf),
        stretches=jnp.zeros((), jnp.int32),
    )


def track(
    st: History, rec: ContactRecord, s, moving, pose, pose_new, th: OutcomeThresholds
) -> History:
    """The contact history after a step at finger travel s (m) that moved the slider from pose to
    pose_new (3,), with the step's contact record; moving: the finger still moves there."""
    contact = rec.gap <= th.touch_tol
    first = contact & ~st.touched
    touched = st.touched | contact
    s_first = jnp.where(first, s, st.s_first)
    theta_first = jnp.where(first, pose[2], st.theta_first)
    window = touched & ~st.sense_set & (s >= s_first + th.sense_travel)
    last_touch = jnp.where(rec.gap <= th.lost_tol, s, st.last_touch)
    return History(
        touched=touched,
        s_first=s_first,
        theta_first=theta_first,
        arc_first=jnp.where(first, rec.arc, st.arc_first),
        arc_last=jnp.where(contact, rec.arc, st.arc_last),
        sense_turn=jnp.where(window, pose_new[2] - theta_first, st.sense_turn),
        sense_set=st.sense_set | window,
        last_touch=last_touch,
        lost=st.lost | (touched & moving & (s - last_touch > th.lost_travel)),
        overlap=jnp.maximum(st.overlap, -rec.gap),
        stretches=jnp.maximum(st.stretches, rec.stretches),
    )


def finger_outcome(pose, st: History, residual, size, perimeter, th: OutcomeThresholds) -> dict:
    """The PushOutcome fields the physics decides, from the final pose (3,) and the contact
    history; residual: the loads' `load_residual` (m); size, perimeter: the slider's (m)."""
    turn = jnp.where(st.sense_set, st.sense_turn, pose[2] - st.theta_first)
    sense = jnp.where(st.touched & (jnp.abs(turn) >= th.sense_min), jnp.sign(turn), 0.0)
    slid = st.arc_last - st.arc_first
    slid = jnp.mod(slid + perimeter / 2, perimeter) - perimeter / 2
    penetration = jnp.maximum(st.overlap, 0.0)  # the overlap a step closes, under one step
    broken = (
        ~jnp.all(jnp.isfinite(pose))
        | (penetration > th.broken_penetration)
        | (residual > 1e-3 * size)  # no loads put the centre of pressure at this CoM
    )
    return dict(
        dtheta=pose[2],
        displacement=pose[:2],
        initial_sense=sense.astype(jnp.int32),
        slid=jnp.where(st.touched, slid, 0.0),
        touched=st.touched,
        contact_lost=st.lost | ~st.touched,
        max_penetration=penetration,
        broken=broken,
        at_rest=jnp.ones((), bool),  # quasi-static: nothing moves once the finger stops
        finger_lag=jnp.zeros(()),
        finger_off_line=jnp.zeros(()),
        finger_contacts=st.stretches,
        # The quasi-static model loads the ground and the touching finger at every step.
        ground_contact_frac=jnp.ones(()),
        finger_contact_frac=jnp.ones(()),
    )
