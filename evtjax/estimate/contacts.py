"""Candidate contacts with exact normals: the contact source of tests, and of studies that set the
normal error directly instead of perceiving."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.errors import EvtjaxError
from evtjax.objects import ObjectSpec
from evtjax.types import Contacts


def outline_contacts(
    spec: ObjectSpec,
    m: int = 64,
    delta: float = 0.0,
    corner_margin: float = 10e-3,
    d_e: float = 0.0,
) -> Contacts:
    """m candidates evenly spaced by arc length along the true outline, clear of corners, with
    the true normal as the estimate and a synthetic bound delta (rad): the "exact normals"
    source of tests, and of studies that set the normal error directly instead of perceiving.
    On a curve the normal turns within the d_e (m) an executed contact may be off, so each
    bound is at least that turn: the true normal at the actual contact stays inside it."""
    arc = spec.admissible_arc(corner_margin)
    if arc.size == 0:
        raise EvtjaxError(
            f"{spec.name}: no contact {corner_margin * 1e3:g} mm clear of its corners"
        )
    pick = arc[np.linspace(0, arc.size, m, endpoint=False).astype(int)]
    p, n, segment = spec.boundary.at(pick)
    window = np.linspace(-d_e, d_e, 41)
    _, n_near, _ = spec.boundary.at((pick[:, None] + window[None]).ravel())
    n_near = n_near.reshape(m, len(window), 2)
    turn = np.abs(
        np.arctan2(geometry.cross(n[:, None], n_near), np.sum(n[:, None] * n_near, axis=-1))
    ).max(axis=1)
    delta = np.maximum(float(delta), turn)
    return Contacts(
        p=jnp.asarray(p, jnp.float32),
        n=jnp.asarray(n, jnp.float32),
        n_l=jnp.asarray(geometry.rotate(jnp.asarray(n), jnp.asarray(delta)), jnp.float32),
        n_r=jnp.asarray(geometry.rotate(jnp.asarray(n), -jnp.asarray(delta)), jnp.float32),
        delta=jnp.asarray(delta, jnp.float32),
        edge_id=jnp.asarray(spec.segment_edge[segment], jnp.int32),
        valid=jnp.ones(m, bool),
    )
