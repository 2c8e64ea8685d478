"""The slider's motion along a twist: the exponential map over a finger travel, the scaled
CoM-frame twist as the body twist of the object frame O, the travel that closes the pushing
contacts' overlaps, and the midpoint rule of a step, which the finger and the jaw share."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from evtjax import geometry

_MAX_TURN = 0.05  # rad per move


def move(pose: jax.Array, xi_o: jax.Array, tau: jax.Array) -> jax.Array:
    """Pose (3,) [x, y, theta] after moving along the body twist xi_o (3,) [v_O in O, omega]
    (per unit travel) for a travel tau: the exponential map (a rotation about the centre of
    rotation, exact for a constant twist). A move turns at most _MAX_TURN: a slider pivoting
    next to a frictionless finger spins hundreds of rad per metre of travel, and one big turn
    would carry its outline past the finger; the overlap left is closed at the next steps."""
    tau = jnp.minimum(tau, _MAX_TURN / jnp.maximum(jnp.abs(xi_o[2]), 1e-9))
    phi = tau * xi_o[2]
    small = jnp.abs(phi) < 1e-6
    phi_safe = jnp.where(small, 1.0, phi)
    sinc = jnp.where(small, 1.0 - phi**2 / 6, jnp.sin(phi_safe) / phi_safe)
    cosc = jnp.where(small, phi / 2, (1.0 - jnp.cos(phi_safe)) / phi_safe)
    v = tau * xi_o[:2]
    d_o = jnp.array([sinc * v[0] - cosc * v[1], cosc * v[0] + sinc * v[1]])
    return jnp.concatenate([pose[:2] + geometry.rotate(d_o, pose[2]), pose[2:] + phi])


def to_body(xi: jax.Array, com: jax.Array, size: float) -> jax.Array:
    """A scaled CoM-frame twist (3,) → the body twist of O (3,) [v of O's origin in O, omega]."""
    omega = xi[2] / size
    return jnp.array([xi[0] + omega * com[1], xi[1] - omega * com[0], omega])


def closing_travel(overlap, closing, limit):
    """How far to move along a twist so that every pushing contact's overlap closes (0 when
    none pushes)."""
    need = jnp.where((overlap > 0) & (closing > 1e-6), overlap / jnp.maximum(closing, 1e-6), 0.0)
    return jnp.minimum(jnp.max(need), limit)


# ---------------------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FirstStage:
    """What the midpoint rule keeps of a step's first stage: the walls' closing speeds (..., 2),
    the overlap (...) m the step's contact is judged by, the overlaps (..., 2) m carried half a
    step on (reach), the pusher's contact record (a pytree, or None) and the body twist
    xi (..., 3)."""

    closing: jax.Array
    overlap: jax.Array
    reach: jax.Array
    record: object
    xi: jax.Array


class Pusher(NamedTuple):
    """How a pusher (a group of fingers, or one jaw) takes part in `midpoint_step`, each for its
    own batch shape. stage(pose, at, warm, ahead): the body twists, the overlaps (..., 2) m (taken
    `ahead` m further), approaches and closing speeds (..., 2), the warm state, the overlap the
    contact is judged by, the contact record and what `correct` needs. move, travel: `move` and
    `closing_travel` for the batch. correct(pose, walls, target, closing, tau): the poses after
    each move. fallback: a stalled second stage falls back to the first stage's twist. first:
    a FirstStage of zeros for the batch."""

    stage: Callable
    move: Callable
    travel: Callable
    correct: Callable
    fallback: bool
    first: FirstStage


def midpoint_step(pusher: Pusher, pose, warm, at, half, limits):
    """One step of the midpoint rule: the slider's pose (..., 3) after the pusher moves over
    2 `half` (...) m from at[0] through at[1] (the pusher's positions at the step's start and
    middle), the warm state and the first stage (FirstStage). First an Euler half step: the
    contact where the pusher is (the material point it touches, not one found after it has
    moved on, which would creep along the edge), closed along its twist by the overlap half a
    step further. Then the twist at that half-way state moves the slider from `pose` over the
    whole step. A residual overlap is closed by the next step's first stage, so penetration
    never accumulates. The two stages run as one scan body, so their solves are compiled once.
    limits: how far the second and the first stage may move the slider (3 and 2 steps)."""
    start, mid = at

    def half_step(carry, second):
        pose_at, warm_at, first = carry
        pick = lambda a, b: jnp.where(second, a, b)  # noqa: E731
        xi, overlap, approach, closing, warm_new, touching, record, walls = pusher.stage(
            pose_at, pick(mid, start), warm_at, pick(0.0, half)
        )
        # The whole step is closed by the first stage's overlap carried half a step on.
        reach = overlap + half[..., None] * jnp.maximum(approach, 0.0)
        stage = FirstStage(reach=reach, overlap=touching, record=record, xi=xi, closing=closing)
        first = jax.tree_util.tree_map(pick, first, stage)
        if pusher.fallback:
            # A slider that spins fast about a pivot can turn out of the pusher's way by the
            # half-way state; its twist there closes nothing, and the pusher would tunnel in.
            # Such a step falls back to Euler: the first stage's twist.
            stalled = second & (first.overlap > 0) & (jnp.max(closing, axis=-1) <= 1e-6)
            xi = jnp.where(stalled[..., None], first.xi, xi)
            closing = jnp.where(stalled[..., None], first.closing, closing)
        target = pick(first.reach, overlap)
        tau = pusher.travel(target, closing, pick(*limits))
        moved = pusher.correct(pusher.move(pose, xi, tau), walls, target, closing, tau)
        return (moved, warm_new, first), None

    (pose_new, warm_new, first), _ = jax.lax.scan(
        half_step, (pose, warm, pusher.first), jnp.array([False, True])
    )
    return pose_new, warm_new, first
