"""Where Algorithm 1's pushes come from (a PushFn): the MVT itself (ideal quasi-static pushing, no
simulation) or pushes simulated on a scene (evtjax.sim)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from evtjax import geometry, voting
from evtjax.estimate.algorithm1 import PushFn, PushResult
from evtjax.objects import ObjectSpec
from evtjax.sim.push import finger_pushes, push


def mvt_push_fn(spec: ObjectSpec, com: np.ndarray, mu_p: np.ndarray) -> PushFn:
    """Pushes decided by the MVT itself (ideal quasi-static pushing, no simulation): the sense is
    the vote of the true friction cone at the actual contact of the true outline."""
    boundary = spec.boundary
    alpha = np.arctan(np.asarray(mu_p, dtype=float))

    def push(contact, direction, offset, turn) -> PushResult:
        s, _ = boundary.project(np.asarray(contact, dtype=float))
        actual, normal, _ = boundary.at(s + offset)
        actual_dir = np.asarray(geometry.rotate(jnp.asarray(direction), jnp.asarray(turn)))
        sense = np.asarray(voting.mvt_votes(alpha, normal, actual, actual_dir, com))
        nan = np.full(len(s), np.nan)
        return PushResult(
            actual,
            actual_dir,
            nan,
            sense,
            np.zeros(len(s), bool),
            np.full((len(s), 2), np.nan),
            predicted=sense,
            finger_contacts=np.ones(len(s), np.int32),
        )

    return push


def physics_push_fn(
    scene, params, distance: float, theta_pt: float, engine: str | None, config=None
) -> PushFn:
    """Pushes simulated on `scene` with per-trial true parameters `params` ((B,) PushParams);
    config: the sim.config.PushConfig (default PushConfig())."""
    boundary = geometry.Outline(scene.outline)
    alpha = np.arctan(np.asarray(params.mu_p, dtype=float))
    com = np.asarray(params.com, dtype=float)

    def run(contact, direction, offset, turn) -> PushResult:
        pushes = finger_pushes(
            contact, direction, distance=distance, contact_offset=offset, direction_error=turn
        )
        out = push(scene, params, pushes, engine=engine, config=config)
        dtheta = np.asarray(out.dtheta, dtype=float)
        sense = np.asarray(voting.observed_sense(jnp.asarray(dtheta), theta_pt))
        actual = np.asarray(out.contact, dtype=float)
        actual_dir = np.asarray(out.direction, dtype=float)
        _, normal, _ = boundary.at(boundary.project(actual)[0])
        predicted = voting.mvt_votes(alpha, normal, actual, actual_dir, com)
        return PushResult(
            actual,
            actual_dir,
            dtheta,
            sense,
            np.asarray(out.broken, bool),
            np.asarray(out.displacement, dtype=float),
            predicted=np.asarray(predicted),
            finger_contacts=np.asarray(out.finger_contacts, np.int32),
        )

    return run
