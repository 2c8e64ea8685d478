"""Limit surfaces: the wrench (in units of mu_g m g) that keeps a twist of the slider going, its
Jacobian and the dissipation it minimises, on the exact surface of the supports or the
ellipsoid of Lynch et al. (1992); and one trial's slider in the scaled CoM frame."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from evtjax import geometry
from evtjax.sim.config import QuasistaticConfig
from evtjax.sim.quasistatic import supports


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Slider:
    """One trial's slider in the scaled CoM frame (lengths divided by the slider's size L).

    r: (S, 2) support points relative to the CoM, / L. w: (S,) load fractions.
    m2: () the ellipsoid's squared pure-rotation moment, (sum_i w_i |r_i|)^2.
    limit_surface: "exact" or "ellipsoid". smoothing: the exact surface's |v| smoothing.
    """

    r: jax.Array
    w: jax.Array
    m2: jax.Array
    limit_surface: str = dataclasses.field(metadata=dict(static=True))
    smoothing: float = dataclasses.field(metadata=dict(static=True))


def resistance(slider: Slider, xi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The wrench (3,) [fx, fy, moment about the CoM / L] a pusher must apply to keep the slider
    moving with twist xi (3,) [vx, vy, omega L] at the CoM, in units of mu_g m g, and its
    Jacobian (3, 3)."""
    if slider.limit_surface == "ellipsoid":
        k = jnp.stack([jnp.ones(()), jnp.ones(()), slider.m2])
        return k * xi, jnp.diag(k)
    rx, ry = slider.r[:, 0], slider.r[:, 1]
    vx, vy = xi[0] - xi[2] * ry, xi[1] + xi[2] * rx  # (S,) each support's velocity
    q = vx * vx + vy * vy + slider.smoothing**2
    speed = jnp.sqrt(q)
    ux, uy = vx / speed, vy / speed
    w = slider.w
    wrench = jnp.stack([w @ ux, w @ uy, w @ (rx * uy - ry * ux)])
    # d u / d v = M = (q I - v v^T) / q^(3/2) and d v / d xi = [[1, 0, -r_y], [0, 1, r_x]], so
    # the Jacobian is sum_i w_i J_i^T M_i J_i, written out entry by entry (cheap under vmap).
    cube = q * speed
    mxx, mxy, myy = (q - vx * vx) / cube, -vx * vy / cube, (q - vy * vy) / cube
    h02 = w @ (mxy * rx - mxx * ry)
    h12 = w @ (myy * rx - mxy * ry)
    h22 = w @ (mxx * ry * ry - 2 * mxy * rx * ry + myy * rx * rx)
    h00, h01, h11 = w @ mxx, w @ mxy, w @ myy
    hessian = jnp.array([[h00, h01, h02], [h01, h11, h12], [h02, h12, h22]])
    return wrench, hessian


def dissipation(slider: Slider, xi: jax.Array) -> jax.Array:
    """() the power the ground friction takes from twist xi (3,), in units of mu_g m g x speed:
    the exact surface's sum_i w_i |v_i| (smoothed), or the ellipsoid's sqrt(xi^T K xi)."""
    if slider.limit_surface == "ellipsoid":
        return jnp.sqrt(xi[0] ** 2 + xi[1] ** 2 + slider.m2 * xi[2] ** 2)
    vx = xi[0] - xi[2] * slider.r[:, 1]
    vy = xi[1] + xi[2] * slider.r[:, 0]
    return slider.w @ jnp.sqrt(vx * vx + vy * vy + slider.smoothing**2)


# Newton step lengths tried per iteration; the one with the least dissipation is taken (0 keeps
# the point, so an iteration never makes it worse). The short ones matter beside a support's
# kink, where a Newton step from the flat side overshoots it by far.
STEP_LENGTHS = jnp.array([1.0, 0.5, 0.25, 0.1, 0.03, 0.01, 0.0])


def minimize(slider, origin, basis, z, iterations):
    """Minimises the dissipation over the affine set origin (3,) + basis (3, k) z, k = 1 or 2,
    by Newton's method with a step-length search, from z (k,). The dissipation is convex, so
    this is the twist the quasi-static balance picks on that set."""

    def newton(z, _):
        g, h = resistance(slider, origin + basis @ z)
        grad, hess = basis.T @ g, basis.T @ h @ basis
        if z.shape[0] == 1:
            step = grad / jnp.maximum(hess[0], 1e-12)
        else:
            # Cramer's rule for the 2 x 2 system.
            det = jnp.maximum(geometry.cross(hess[:, 0], hess[:, 1]), 1e-12)
            step = jnp.stack([geometry.cross(grad, hess[:, 1]), geometry.cross(hess[:, 0], grad)])
            step = step / det
        # A trust radius: near a support point's kink the curvature is high and falls away.
        step = step * jnp.minimum(1.0, 0.5 / jnp.maximum(jnp.linalg.norm(step), 1e-30))
        candidates = z - STEP_LENGTHS[:, None] * step
        power = jax.vmap(lambda zz: dissipation(slider, origin + basis @ zz))(candidates)
        return candidates[jnp.argmin(power)], None

    z, _ = jax.lax.scan(newton, z, None, length=iterations)
    return origin + basis @ z


def stiffness(slider: Slider) -> jax.Array:
    """(3,) the ellipsoid's diagonal K (wrench = K xi)."""
    return jnp.stack([jnp.ones(()), jnp.ones(()), slider.m2])


def make_slider(points, com, size, qs: QuasistaticConfig, valid=None) -> tuple[Slider, jax.Array]:
    """One trial's slider on supports points (S, 2) m (valid: the rows that are supports, as
    for `support_loads`) of size `size` () m, and its `load_residual` (m)."""
    loads = supports.support_loads(points, com, valid=valid)
    r = (points - com) / size
    m_max = loads @ jnp.linalg.norm(r, axis=1)
    slider = Slider(r, loads, m_max**2, qs.limit_surface, qs.smoothing)
    return slider, supports.load_residual(points, loads, com, size)
