"""The slider's supports and their loads: where it stands on the ground (the scene's pads, the
outline's corners or a uniform grid) and the least-norm non-negative loads that put the centre of
pressure at the trial's CoM; and the supports padded for the device, so that objects share a
compile."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from shapely.geometry import Point, Polygon

from evtjax import geometry
from evtjax.sim.scene import Scene


def support_points(scene: Scene, uniform_n: int) -> np.ndarray:
    """(S, 2) m, the support points in O for the scene's pressure model: the pad centres
    (`pads`), the physics outline's vertices (`corners`: the prisms stand on their corners) or
    the centres of a uniform_n x uniform_n grid over the bounding box that lie inside the outline
    (`uniform`)."""
    if scene.config.pressure == "pads":
        return np.asarray(scene.pads, dtype=float)
    if scene.config.pressure == "corners":
        return np.asarray(scene.outline, dtype=float)
    polygon = Polygon(scene.outline)
    lo, hi = scene.outline.min(0), scene.outline.max(0)
    cell = (hi - lo) / uniform_n
    xs = lo[0] + cell[0] * (np.arange(uniform_n) + 0.5)
    ys = lo[1] + cell[1] * (np.arange(uniform_n) + 0.5)
    grid = np.array([(x, y) for y in ys for x in xs])
    return grid[[polygon.contains(Point(p)) for p in grid]]


# The step search's lengths: halvings down to 2^-24, and none.
_STEP_SIZES = jnp.array([*(2.0 ** -np.arange(25)), 0.0], dtype=jnp.float32)
_LOAD_TOL = 1e-6  # |A w - b| (the CoM / the points' size, and the load sum) to stop at


def support_loads(
    points: jax.Array, com: jax.Array, iterations: int = 100, valid: jax.Array | None = None
) -> jax.Array:
    """(S,) load fractions w >= 0 with sum w = 1 and sum w p = com, of least norm: the dual
    (w = max(0, A^T y) for the three balance equations A w = b, moments taken about the CoM)
    solved by semismooth Newton, its step searched over three dampings and 26 lengths.
    points: (S, 2) m; com: (2,) m. Equal loads when the CoM is the points' mean. When the CoM
    is outside the points' hull no loads exist; `load_residual` then stays large. valid: (S,)
    bool, the rows of points that are supports (None: all); the others get no load and no part
    in the balance (padding, so that support sets of several sizes share one shape)."""
    if valid is None:
        mean = jnp.mean(points, axis=0)
        scale = jnp.max(jnp.linalg.norm(points - mean, axis=1))
    else:
        mean = jnp.sum(jnp.where(valid[:, None], points, 0.0), axis=0) / jnp.sum(valid)
        scale = jnp.max(jnp.where(valid, jnp.linalg.norm(points - mean, axis=1), 0.0))
    # Moments about the CoM, not the points' mean: near the hull's rim the dual then balances
    # O(1) terms instead of cancelling ones of order size / depth. Over 800 CoMs 10 um-1 mm
    # inside the c-ring's pads' hull the loads were up to 7e-4 off about the mean, 1.6e-5 here.
    a = jnp.concatenate([jnp.ones((1, points.shape[0])), ((points - com) / scale).T])
    if valid is not None:
        a = jnp.where(valid[None], a, 0.0)
    b = jnp.concatenate([jnp.ones(1), jnp.zeros(2, points.dtype)])
    eye = jnp.eye(3)

    def dual_and_balance(y):
        """The dual's value and the balance residual |A w - b|, from one w = max(0, A^T y)."""
        w = jnp.maximum(0.0, a.T @ y)
        return jnp.nan_to_num(0.5 * w @ w - b @ y, nan=jnp.inf), jnp.linalg.norm(a @ w - b)

    def newton(y):
        z = a.T @ y
        active = (z > 0).astype(z.dtype)
        residual = a @ jnp.maximum(0.0, z) - b
        jacobian = (a * active) @ a.T
        norm = jnp.linalg.norm(residual)
        # Three Levenberg dampings, vanishing with the residual (near the solution the step
        # must be Newton's) or not (nearly the dual's gradient): with two supports loaded the
        # Jacobian is singular but for the damping, and no one step serves both its range and
        # its null space (one damping and four lengths left a rectangle CoM 0.14 mm inside the
        # pads' hull at a fixed point, its loads 0.13 off).
        steps = jax.vmap(lambda mu: jnp.linalg.solve(jacobian + mu * eye, residual))(
            1e-7 + jnp.stack([norm**1.5, norm, jnp.ones_like(norm)])
        )
        candidates = (y - _STEP_SIZES[:, None, None] * steps[None]).reshape(-1, 3)
        # The lowest dual; among candidates the dual's float32 resolution cannot tell apart,
        # the best balance. Near the hull's rim the dual is flat in float32 long before the
        # loads are the least-norm ones (a c-ring CoM 0.03 mm inside: loads 0.002 off).
        duals, balances = jax.vmap(dual_and_balance)(candidates)
        best = jnp.min(duals)
        tied = duals <= best + 8 * jnp.finfo(duals.dtype).eps * (1 + jnp.abs(best))
        pick = jnp.argmin(jnp.where(tied, balances, jnp.inf))
        return candidates[pick], norm

    # Stop at a fixed point (the step search sees no lower dual: with few supports loaded the
    # dual's float32 resolution ends the descent at residuals up to about 2e-5), or one
    # iteration after the balance holds to _LOAD_TOL: with all supports loaded y drifts in its
    # last bits for ever (residuals 1e-9 to 2e-8), and waiting for a fixed point ran all
    # `iterations`, as long as a whole push. Under vmap a group stops when all its CoMs have.
    def go_on(state):
        k, y, y_last, residual = state
        return (k < iterations) & jnp.any(y != y_last) & (residual > _LOAD_TOL)

    def iterate(state):
        k, y, _, _ = state
        y_new, residual = newton(y)
        return k + 1, y_new, y, residual

    y0 = jnp.linalg.solve(a @ a.T + 1e-7 * eye, b)
    nan, inf = jnp.full_like(y0, jnp.nan), jnp.full((), jnp.inf, y0.dtype)
    _, y, _, _ = jax.lax.while_loop(go_on, iterate, (0, y0, nan, inf))
    return jnp.maximum(0.0, a.T @ y)


def load_residual(
    points: jax.Array, loads: jax.Array, com: jax.Array, size: jax.Array
) -> jax.Array:
    """() m: how far the loads' centre of pressure is from the CoM, plus how far their sum is
    from 1 (in m per unit of missing load, scaled by the points' size () m)."""
    return jnp.linalg.norm(loads @ points - com) + size * jnp.abs(jnp.sum(loads) - 1.0)


# Supports are padded to a multiple of this many rows (without load; the library's pads number
# 18-55), so that objects share a compile.
SUPPORT_ROWS = 32


class Supports(NamedTuple):
    """A slider's supports on the device. points: (S, 2) m, padded (`device_supports`); valid: (S,)
    bool, the rows that are supports (`support_loads`); size: () m, their largest distance from
    their mean."""

    points: jax.Array
    valid: jax.Array
    size: jax.Array


def device_supports(points: np.ndarray, rows: int | None = None) -> Supports:
    """Supports (S, 2) m for the device, padded to a multiple of `rows` (default SUPPORT_ROWS)
    by repeating the last."""
    points = np.asarray(points, dtype=float)
    padded = geometry.repeat_last(points, rows or SUPPORT_ROWS)
    size = np.max(np.linalg.norm(points - points.mean(0), axis=1))
    valid = jnp.asarray(np.arange(len(padded)) < len(points))
    return Supports(jnp.asarray(padded, jnp.float32), valid, jnp.asarray(size, jnp.float32))
