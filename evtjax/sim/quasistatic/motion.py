"""The slider's motion along a twist: the exponential map over a finger travel, the scaled
CoM-frame twist as the body twist of the object frame O, and the travel that closes the pushing
contacts' overlaps."""

from __future__ import annotations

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
