"""Quasi-static planar pushing in JAX: at every step the ground friction of the slider's motion (its
limit surface) balances the finger's force, which lies inside the finger's friction cone while the
contact sticks and on its edge while it slides (docs/physics.md, "Requirements" and "The
quasi-static engine").

The slider rests on support points (the scene's pads, the outline's corners, or a uniform grid) with
the least-norm non-negative loads that put the centre of pressure at the trial's CoM. Quasi-static
motion is rate independent and scales with neither mass nor ground friction mu_g, so a twist is
solved per unit of finger travel and forces are in units of mu_g m g. Limit surfaces:

- "exact": the dissipation D(xi) = sum_i w_i |v_i(xi)| of the supports (|v| smoothed by
  `QuasistaticConfig.smoothing` so a centre of rotation on a support point has a gradient); the
  applied wrench that keeps a twist xi going is grad D(xi).
- "ellipsoid": the approximation of Lynch et al. (1992): wrench = diag(1, 1, m_max^2) xi about the
  CoM, with m_max = sum_i w_i |r_i| the exact surface's pure-rotation moment.

One step: move the finger by `step` along its line, find the contact on the outline (nearest
segment point, so vertices and curved polylines need no special case), solve the sticking twist
(the one that moves the contact point with the finger and puts no moment about it), keep it when its
force lies in the friction cone (the motion cone test), else solve the sliding twist on the violated
cone edge; then move the slider along that twist (exponential map) by the travel that resolves the
overlap, by the midpoint rule (`finger_rollout`). Twists are solved in the CoM frame scaled by the
slider's size, so all unknowns are O(1). A finger in a concave corner pushes on both walls.

The two-finger jaw adds: both fingers sticking or one sliding without slip (a translation; its
forces exist when the translation's wrench lies in the cone of the four cone-edge wrenches), one
finger pushing while the other falls behind, and both sliding.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from shapely.geometry import Point, Polygon

from evtjax import geometry
from evtjax.sim.compiled import TRACE_COUNTS, compiled_call
from evtjax.sim.config import PushConfig, QuasistaticConfig
from evtjax.sim.scene import Scene

_EXECUTABLES: dict = {}  # compiled rollouts, by static arguments and input signature


# ---------------------------------------------------------------------------------------------
# The slider: supports and their loads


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


# ---------------------------------------------------------------------------------------------
# Limit surfaces: the wrench that keeps a twist going, and its derivative


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["r", "w", "m2"],
    meta_fields=["limit_surface", "smoothing"],
)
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
    limit_surface: str
    smoothing: float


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


def _point_jacobian(c: jax.Array) -> jax.Array:
    """(2, 3): twist [vx, vy, omega L] at the CoM → velocity of the point c (2,) (scaled)."""
    return jnp.array([[1.0, 0.0, -c[1]], [0.0, 1.0, c[0]]])


def _force_wrench(c: jax.Array, force: jax.Array) -> jax.Array:
    """(3,) the wrench of a force (2,) at point c (2,) (scaled CoM frame)."""
    return jnp.array([force[0], force[1], geometry.cross(c, force)])


def _edge(n: jax.Array, t: jax.Array, mu: jax.Array, side: jax.Array) -> jax.Array:
    """(2,) unit force on the friction cone's edge on `side` (+1: towards t)."""
    e = n + side * mu * t
    return e / jnp.linalg.norm(e)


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
_STEP_LENGTHS = jnp.array([1.0, 0.5, 0.25, 0.1, 0.03, 0.01, 0.0])


def _minimize(slider, origin, basis, z, iterations):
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
        candidates = z - _STEP_LENGTHS[:, None] * step
        power = jax.vmap(lambda zz: dissipation(slider, origin + basis @ zz))(candidates)
        return candidates[jnp.argmin(power)], None

    z, _ = jax.lax.scan(newton, z, None, length=iterations)
    return origin + basis @ z


def _stiffness(slider: Slider) -> jax.Array:
    """(3,) the ellipsoid's diagonal K (wrench = K xi)."""
    return jnp.stack([jnp.ones(()), jnp.ones(()), slider.m2])


def stick_twist(slider, c, v_p, t0, iterations):
    """The sticking twist: the contact point c (2,) moves with the finger's velocity v_p (2,)
    and the wrench puts no moment about c, i.e. the least dissipation on the line
    xi = (v_p, 0) + t (c_y, -c_x, 1), from t0 (NaN: the ellipsoid's t, exact for the
    ellipsoid). Returns xi (3,) and the contact force (2,) (units of mu_g m g)."""
    base = jnp.array([v_p[0], v_p[1], 0.0])
    about_c = jnp.array([c[1], -c[0], 1.0])
    k = _stiffness(slider)
    t_ellipsoid = -(about_c @ (k * base)) / (about_c @ (k * about_c))
    if slider.limit_surface == "ellipsoid":
        xi = base + t_ellipsoid * about_c
        return xi, (k * xi)[:2]
    t = _line_minimum(slider, c, v_p, jnp.where(jnp.isfinite(t0), t0, t_ellipsoid), iterations)
    xi = base + t * about_c
    vx = v_p[0] + t * (c[1] - slider.r[:, 1])
    vy = v_p[1] + t * (slider.r[:, 0] - c[0])
    inv = jax.lax.rsqrt(vx * vx + vy * vy + slider.smoothing**2)
    return xi, jnp.stack([slider.w @ (vx * inv), slider.w @ (vy * inv)])


def _line_minimum(slider, c, v_p, t, iterations):
    """() the t of least exact dissipation on the sticking line of `stick_twist`, by Newton's
    method from t with the step-length search of `_minimize`. Along the line each support's
    velocity is v_i = v_p + t a_i, a_i = (c_y - r_iy, r_ix - c_x), so the slope and curvature
    are sums over the supports, with no 3 x 3 Hessian."""
    ax, ay = c[1] - slider.r[:, 1], slider.r[:, 0] - c[0]  # (S,)
    w, s2 = slider.w, slider.smoothing**2
    # The curvature's numerator w_i (|a_i|^2 |v_i|^2 - (a_i . v_i)^2 + |a_i|^2 s^2) is
    # constant along the line (Lagrange's identity: the cross product a_i x v_i is).
    bend = w * ((ax * v_p[1] - ay * v_p[0]) ** 2 + (ax * ax + ay * ay) * s2)

    def newton(t, _):
        vx, vy = v_p[0] + t * ax, v_p[1] + t * ay
        inv = jax.lax.rsqrt(vx * vx + vy * vy + s2)
        slope = w @ ((ax * vx + ay * vy) * inv)
        step = slope / jnp.maximum(bend @ (inv * inv * inv), 1e-12)
        candidates = t - _STEP_LENGTHS * jnp.clip(step, -0.5, 0.5)  # (K,) as in `_minimize`
        cx = v_p[0] + candidates[:, None] * ax
        cy = v_p[1] + candidates[:, None] * ay
        power = jnp.sqrt(cx * cx + cy * cy + s2) @ w
        return candidates[jnp.argmin(power)], None

    t, _ = jax.lax.scan(newton, t, None, length=iterations)
    return t


def plane_twist(slider, w, xi0, iterations):
    """The twist (3,) whose wrench is parallel to w (3,): the least dissipation on the plane
    w . xi = 1, from xi0 (3,) brought onto that plane or, where it is not usable, from the
    ellipsoid's answer (exact for the ellipsoid)."""
    k = _stiffness(slider)
    xi = (w / k) / (w @ (w / k))
    if slider.limit_surface == "exact":
        on_plane = w @ xi0
        usable = jnp.all(jnp.isfinite(xi0)) & (on_plane > 1e-6)
        xi = jnp.where(usable, xi0 / jnp.where(usable, on_plane, 1.0), xi)
        a1 = jnp.array([w[1], -w[0], 0.0])  # w x z: never zero, since a force's w is not
        a1 = a1 / jnp.linalg.norm(a1)
        a2 = jnp.cross(w, a1)
        basis = jnp.stack([a1, a2 / jnp.linalg.norm(a2)], 1)
        origin = w / (w @ w)
        xi = _minimize(slider, origin, basis, basis.T @ (xi - origin), iterations)
    return xi


def slide_twist(slider, c, n, e, v_p, xi0, iterations):
    """The sliding twist: its wrench is parallel to the wrench of the unit force e (2,) at c (2,)
    (`plane_twist`), scaled so that the contact point's normal velocity matches the finger's.
    Returns the unscaled twist (3,) (the next step's start) and the scaled one."""
    xi = plane_twist(slider, _force_wrench(c, e), xi0, iterations)
    normal_speed = n @ _point_jacobian(c) @ xi
    return xi, xi * (n @ v_p) / jnp.maximum(normal_speed, 1e-9)


def stick_test(slider, c, n, v_p, mu, t0, iterations):
    """The sticking twist (3,) for one finger contact at c (2,) with inward normal n (2,), finger
    velocity v_p (2,) (all scaled CoM frame) and friction mu, from t0 (`stick_twist`); whether
    its force lies in the cone (the motion cone test) and, where not, the violated cone edge
    (2,) a sliding contact pushes along."""
    t_dir = geometry.left_normal(n)
    xi_stick, force = stick_twist(slider, c, v_p, t0, iterations)
    fn, ft = force @ n, force @ t_dir
    sticks = (fn > 0) & (jnp.abs(ft) <= mu * fn)
    return xi_stick, sticks, _edge(n, t_dir, mu, jnp.where(ft >= 0, 1.0, -1.0))


def finger_twist(slider, c, n, v_p, mu, warm, iterations):
    """The slider's twist (3,) for one finger contact (the arguments of `stick_test`): sticking
    when its force lies in the cone, else sliding on the violated edge. warm: the last
    solutions (dict t, slide), NaN where there are none; returns the new ones (a sticking
    contact's twist starts the next sliding solve: the two meet on the cone's edge) and
    whether it sticks."""
    xi_stick, sticks, e = stick_test(slider, c, n, v_p, mu, warm["t"], iterations)
    plane, xi_slide = slide_twist(slider, c, n, e, v_p, warm["slide"], iterations)
    solved = dict(t=xi_stick[2], slide=jnp.where(sticks, xi_stick, plane))
    return jnp.where(sticks, xi_stick, xi_slide), solved, sticks


# ---------------------------------------------------------------------------------------------
# Contact geometry and slider motion


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["vertices", "edges", "inv_length2", "starts", "lengths", "perimeter", "count"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class _Outline:
    """The physics outline for contact search (device side, all of it data, so that one compile
    serves every object).

    vertices, edges: (V, 2) m, each segment's start and its vector to the next vertex, padded to
    a multiple of _OUTLINE_ROWS rows (never searched). inv_length2: (V,) 1/m^2. starts, lengths:
    (V,) m, arc length at each vertex, segment lengths. perimeter: () m. count: () int32, the
    segments that are the outline's.
    """

    vertices: jax.Array
    edges: jax.Array
    inv_length2: jax.Array
    starts: jax.Array
    lengths: jax.Array
    perimeter: jax.Array
    count: jax.Array


# Segments searched on each side of the last contact's: a step moves the finger at most 1-2 mm
# along the outline, under one curved segment. An outline of up to 2 _WINDOW + 1 segments is
# searched whole.
_WINDOW = 4
# The library's outlines have 3-91 vertices: one padded shape for all of them.
_OUTLINE_ROWS = 128


def _outline(scene: Scene) -> _Outline:
    b = geometry.Outline(scene.outline)
    edges = np.roll(scene.outline, -1, axis=0) - scene.outline
    f32 = lambda x: jnp.asarray(geometry.repeat_last(x, _OUTLINE_ROWS), jnp.float32)  # noqa: E731
    return _Outline(
        f32(scene.outline),
        f32(edges),
        f32(1.0 / np.sum(edges**2, axis=1)),
        f32(b.starts),
        f32(b.lengths),
        jnp.asarray(b.perimeter, jnp.float32),
        jnp.asarray(len(scene.outline), jnp.int32),
    )


def _contact(outline: _Outline, finger: jax.Array, k_prev: jax.Array, radius: float, tol: float):
    """A round finger (centre (2,) in O, outside the outline) against the outline, searched
    around segment k_prev. Its two nearest walls: the nearest outline point and the nearest
    one at least half a radius from it (a second wall in a concave corner): points (2, 2), the
    inward normals there (2, 2) (from the finger centre to them, so vertices need no special
    case), the overlaps radius - distance (2,) m (> 0 when pushing; -inf where there is no
    second wall). Then the first point's arc length, how many separate stretches of the
    searched segments lie within tol, and the nearest segment's index."""
    n_seg = outline.count
    offsets = jnp.arange(-_WINDOW, _WINDOW + 1)
    # A short outline is searched whole, each segment once and in its cyclic order.
    lo = jnp.minimum(_WINDOW, (n_seg - 1) // 2)
    hi = jnp.minimum(_WINDOW, n_seg - 1 - lo)
    searched = (offsets >= -lo) & (offsets <= hi)
    idx = jnp.mod(k_prev + offsets, n_seg)
    a, ab = outline.vertices[idx], outline.edges[idx]
    rel = finger - a
    t = jnp.clip(jnp.sum(rel * ab, -1) * outline.inv_length2[idx], 0.0, 1.0)
    nearest = a + t[:, None] * ab  # (W, 2) each segment's nearest point
    off = finger - nearest
    d2 = jnp.where(searched, jnp.sum(off * off, -1), jnp.inf)
    j = jnp.argmin(d2)
    k = idx[j]
    far = searched & (jnp.sum((nearest - nearest[j]) ** 2, -1) > (0.5 * radius) ** 2)
    j2 = jnp.argmin(jnp.where(far, d2, jnp.inf))
    points = jnp.stack([nearest[j], nearest[j2]])
    dist = jnp.sqrt(jnp.stack([d2[j], d2[j2]]))
    normals = (points - finger) / jnp.maximum(dist, 1e-12)[:, None]
    overlaps = jnp.stack([radius - dist[0], jnp.where(jnp.any(far), radius - dist[1], -jnp.inf)])
    arc = outline.starts[k] + t[j] * outline.lengths[k]
    near = searched & (d2 <= (radius + tol) ** 2)
    runs = geometry.count_runs(near, cyclic=False)
    # On a whole outline the last searched segment is next to the first: a run over that join
    # is one stretch, counted twice above (all segments near is a single run already).
    whole = n_seg <= 2 * _WINDOW + 1
    joined = whole & near[_WINDOW - lo] & near[_WINDOW + hi] & (runs > 1)
    return points, normals, overlaps, arc, runs - joined.astype(jnp.int32), k


_MAX_TURN = 0.05  # rad per move
_CORNER_TOL = 5e-5  # m, a second wall this close counts as touching (`_finger_geometry`)
# A one-wall twist this large (per unit travel, scaled) has no scale: `slide_twist` divided by a
# normal speed of about zero. Real ones stay under about 60 (a slider pivoting next to a
# frictionless finger).
_NO_SCALE = 1e3
_STEP_TURN = 0.02  # rad, the turn per step above which a finger step is split (`_finger_group`)
_MAX_SUBSTEPS = 16


def _move(pose: jax.Array, xi_o: jax.Array, tau: jax.Array) -> jax.Array:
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


def _to_body(xi: jax.Array, com: jax.Array, size: float) -> jax.Array:
    """A scaled CoM-frame twist (3,) → the body twist of O (3,) [v of O's origin in O, omega]."""
    omega = xi[2] / size
    return jnp.array([xi[0] + omega * com[1], xi[1] - omega * com[0], omega])


def _finger_geometry(outline, com, size, pose, finger_w, u_w, k_prev, ahead, *, radius, qs, th):
    """The finger at world position finger_w (2,) moving along u_w (2,) against the slider at
    pose (3,): its two nearest walls (scaled CoM frame: contacts (2, 2), normals (2, 2)), their
    overlaps (2,) m once the finger has moved `ahead` m further (to first order), approaches
    (2,) (normal speed per unit travel), whether the second wall takes part, the finger
    velocity in O (2,), the nearest segment and the contact record."""
    finger_o = geometry.rotate(finger_w - pose[:2], -pose[2])
    point, n, overlap, arc, stretches, k = _contact(outline, finger_o, k_prev, radius, th.touch_tol)
    v_p = geometry.rotate(u_w, -pose[2])
    approach = n @ v_p
    overlap = overlap + ahead * approach
    record = dict(gap=-jnp.max(overlap), arc=arc, stretches=stretches)
    # In a concave corner the nearest wall may be the one the finger leaves while it pushes
    # into the other: then the other is the pushing wall.
    swap = (approach[0] <= 1e-6) & (overlap[1] > 0) & (approach[1] > 1e-6)
    point, n, overlap, approach = (
        jnp.where(swap, x[::-1], x) for x in (point, n, overlap, approach)
    )
    # A second wall may take part where it touches. On a convex stretch the next-nearest point
    # (half a radius or more along the outline) sits at least 0.13 r less deep than the first,
    # so it never does at the engine's penetrations (under 0.3 mm).
    second = overlap[1] > -_CORNER_TOL
    return (point - com) / size, n, overlap, approach, second, v_p, k, record


def _one_wall(sliders, c, n, v_p, mu, warm, matters, iterations, cold_iterations):
    """The twists (G, 3) (scaled CoM frame) of a group of G fingers each on its first wall, the
    closing speeds (G, 2) of their two walls and the warm state. The sliding solve runs only
    when one of the trials whose twist `matters` (G,) slides (most contacts stick, and the
    solve costs as much as the sticking one), and a trial without a previous solution gets
    cold_iterations (the extra solve runs only at steps where one has none). Each trial's
    answer depends on its own data alone, so a trial's outcome does not depend on its group."""
    cold = ~jnp.isfinite(warm["t"]) & matters
    xi_stick, sticks, e = _by_warmth(
        stick_test,
        cold,
        (sliders, c[:, 0], n[:, 0], v_p, mu, warm["t"]),
        iterations,
        cold_iterations,
    )
    slides = ~sticks & matters

    def sliding(_):
        args = (sliders, c[:, 0], n[:, 0], e, v_p, warm["slide"])
        cold_slide = ~jnp.all(jnp.isfinite(warm["slide"]), 1) & slides
        plane, xi_slide = _by_warmth(slide_twist, cold_slide, args, iterations, cold_iterations)
        return jnp.where(slides[:, None], xi_slide, xi_stick), jnp.where(
            slides[:, None], plane, xi_stick
        )

    xi, plane = jax.lax.cond(jnp.any(slides), sliding, lambda _: (xi_stick, xi_stick), None)
    approach = jnp.sum(n[:, 0] * v_p, -1)
    closing = jnp.stack([approach, jnp.einsum("bi,bij,bj->b", n[:, 1], _jacobians(c[:, 1]), xi)], 1)
    return xi, closing, dict(t=xi_stick[:, 2], slide=plane)


def _by_warmth(solve, cold, args, iterations, cold_iterations):
    """solve(*args, iterations) vmapped over a group, redone with cold_iterations for the trials
    that are `cold` (G,) (`_where_needed`), only at steps where some trial is."""
    warm_solve = jax.vmap(functools.partial(solve, iterations=iterations))
    if cold_iterations == iterations:
        return warm_solve(*args)
    cold_solve = jax.vmap(functools.partial(solve, iterations=cold_iterations))
    warm = warm_solve(*args)
    return jax.lax.cond(
        jnp.any(cold), lambda: _where_needed(cold_solve, cold, args, warm), lambda: warm
    )


def _jacobians(c: jax.Array) -> jax.Array:
    """(G, 2, 3) `_point_jacobian` of each point of c (G, 2)."""
    return jax.vmap(_point_jacobian)(c)


def _two_walls(slider, c, n, v_p, mu, warm, second, iterations):
    """One finger on its two walls (c, n (2, 2)) at once, as a rigid two-point pusher
    (`jaw_twist`; `second`: whether the second wall pushes): the twist (3,), the closing speeds
    (2,) of the two walls and the warm state."""
    pair = dict(
        t=jnp.stack([warm["t"], jnp.nan]),
        slide=jnp.stack([warm["slide"], jnp.full(3, jnp.nan)]),
    )
    over = jnp.stack([jnp.ones((), bool), second])
    xi, closing, solved = jaw_twist(slider, c, n, v_p, mu, over, pair, iterations)
    return xi, closing, dict(t=solved["t"][0], slide=solved["slide"][0])


def _close(overlap, closing, limit):
    """How far to move along a twist so that every pushing contact's overlap closes (0 when
    none pushes)."""
    need = jnp.where((overlap > 0) & (closing > 1e-6), overlap / jnp.maximum(closing, 1e-6), 0.0)
    return jnp.minimum(jnp.max(need), limit)


# ---------------------------------------------------------------------------------------------
# Rollouts


def _slider(points, com, size, qs: QuasistaticConfig, valid=None) -> tuple[Slider, jax.Array]:
    """One trial's slider on supports points (S, 2) m (valid: the rows that are supports, as
    for `support_loads`) of size `size` () m, and its `load_residual` (m)."""
    loads = support_loads(points, com, valid=valid)
    r = (points - com) / size
    m_max = loads @ jnp.linalg.norm(r, axis=1)
    slider = Slider(r, loads, m_max**2, qs.limit_surface, qs.smoothing)
    return slider, load_residual(points, loads, com, size)


def _cold(k) -> dict:
    return dict(t=jnp.full((), jnp.nan), slide=jnp.full(3, jnp.nan), k=k)


# Trials per group of `finger_rollout`: the two-wall solve runs for a whole group at the steps
# where one of its trials needs it, so smaller groups run it less. On 5000 pushes on the U
# (2 CPU devices): one group 596 pushes/s, groups of 512 956/s, of 128 2076/s, of 64 2386/s
# (the ellipse, which never needs it: 1655-1871/s for all three).
_GROUP = 64


def finger_rollout(
    supports, com, mu_p, start, direction, travel, segment, outline, steps, *, radius, qs, th
):
    """Outcomes of B single-finger pushes (the fields of types.PushOutcome the physics decides),
    the slider starting at the canonical pose. supports: `_Supports`; com: (B, 2) m;
    mu_p: (B,); start: (B, 2) m finger centre at t = 0; direction: (B, 2) unit; travel: (B,) m;
    segment: (B,) int32, the outline segment of the contact (where the search starts);
    steps: the step, its cap and the step count (`run_finger`; data, so that none compiles anew).

    Groups of _GROUP trials run one after another (lax.map); within a group the steps run over
    all its trials (scan outside, vmap inside), so that the two-wall solve, which a finger in a
    concave corner needs, runs only at steps where one of the group's trials has a second wall
    (a group-level lax.cond)."""
    TRACE_COUNTS["quasistatic_finger"] += 1
    batch = com.shape[0]
    group = min(batch, _GROUP)
    padded = group * -(-batch // group)
    idx = jnp.minimum(jnp.arange(padded), batch - 1)
    grouped = [
        x[idx].reshape(padded // group, group, *x.shape[1:])
        for x in (com, mu_p, start, direction, travel, segment)
    ]
    run = functools.partial(_finger_group, supports, outline, steps, radius=radius, qs=qs, th=th)
    out = jax.lax.map(lambda g: run(*g), tuple(grouped))
    return {k: v.reshape(padded, *v.shape[2:])[:batch] for k, v in out.items()}


# Trials per call of the two-wall solve: a finger in a concave corner is rare in a group, and
# that solve (a bisection over both sliding forces) costs some twenty single-wall ones.
_FEW = 8


def _where_needed(solve, needed, args, current):
    """`current` (a pytree of (G, ...) arrays) with solve(*args) put in where `needed` (G,): the
    needed trials gathered _FEW at a time, so the solve's cost follows their number."""
    batch = needed.shape[0]
    few = min(_FEW, batch)
    slots = few * -(-batch // few)
    lanes = jnp.nonzero(needed, size=slots, fill_value=batch)[0]  # batch: no trial (dropped)

    def chunk(j, out):
        take = jax.lax.dynamic_slice(lanes, (j * few,), (few,))
        got = solve(*jax.tree_util.tree_map(lambda x: x[jnp.minimum(take, batch - 1)], args))
        return jax.tree_util.tree_map(lambda o, g: o.at[take].set(g, mode="drop"), out, got)

    return jax.lax.fori_loop(0, -(-jnp.sum(needed) // few), chunk, current)


def _group_twists(one, two, args, near, approach, matters):
    """The twists (G, 3), closing speeds (G, 2) and warm state of a group's fingers (args: the
    sliders, contacts, normals, finger velocities, frictions and warm state), and which used
    both walls: the one-wall answer, the two-wall one where a finger's second wall is `near`
    (G,) and the one-wall twist would drive it in (approach (G, 2): the finger's normal speeds),
    and zero twists with the warm state kept where its twist does not matter; no solve at all
    when none matters."""
    solved = args[-1]

    def solve():
        xi, closing, new = one(*args, matters)
        # The finger approaches the second wall or the slider turns it into the finger, or the
        # one-wall answer has no scale (sliding on the first wall alone would not move its
        # contact along the normal: then the second wall must push). The others keep the
        # one-wall answer, so that their outcomes do not depend on their group.
        stalled = ~jnp.all(jnp.abs(xi) < _NO_SCALE, axis=1)
        walls = near & ((approach[:, 1] - closing[:, 1] > 1e-6) | stalled) & matters
        xi, closing, new = jax.lax.cond(
            jnp.any(walls),
            lambda: _where_needed(two, walls, (*args, walls), (xi, closing, new)),
            lambda: (xi, closing, new),
        )
        keep = lambda x, y: jnp.where(matters.reshape(-1, *[1] * (x.ndim - 1)), x, y)  # noqa: E731
        return (
            keep(xi, 0.0),
            keep(closing, 0.0),
            jax.tree_util.tree_map(keep, new, solved),
            walls,
        )

    def idle():
        batch = matters.shape[0]
        return jnp.zeros((batch, 3)), jnp.zeros((batch, 2)), solved, jnp.zeros(batch, bool)

    return jax.lax.cond(jnp.any(matters), solve, idle)


def _finger_group(
    supports, outline, steps, com, mu_p, start, direction, travel, segment, *, radius, qs, th
):
    """`finger_rollout` for one group of trials (the same arguments, batched)."""
    step = steps["length"]
    batch = com.shape[0]
    size = supports.size
    points, valid = supports.points, supports.valid
    sliders, residual = jax.vmap(lambda c: _slider(points, c, size, qs, valid))(com)
    geometry_at = jax.vmap(
        functools.partial(_finger_geometry, outline, radius=radius, qs=qs, th=th),
        in_axes=(0, None, 0, 0, 0, 0, 0),
    )
    move = jax.vmap(_move)
    body = jax.vmap(_to_body, in_axes=(0, 0, None))
    close = jax.vmap(_close)
    iterations = dict(iterations=qs.newton_iterations, cold_iterations=qs.cold_iterations)
    one = functools.partial(_one_wall, **iterations)
    two = jax.vmap(functools.partial(_two_walls, iterations=qs.cold_iterations))

    def stage(pose, finger_w, warm, ahead):
        c, n, overlap, approach, second, v_p, k, record = geometry_at(
            com, size, pose, finger_w, direction, warm["k"], ahead
        )
        solved = dict(t=warm["t"], slide=warm["slide"])
        # A trial's twist moves it only where its finger overlaps within this step; the others
        # keep their warm state and get a zero twist, so a group with none of those (the
        # approach, after contact loss) skips the solves.
        matters = overlap[:, 0] > -step

        xi, closing, solved, walls = _group_twists(
            one, two, (sliders, c, n, v_p, mu_p, solved), second, approach, matters
        )
        corner = dict(c=c, n=n, walls=walls)
        return body(xi, com, size), overlap, approach, closing, dict(solved, k=k), record, corner

    close_both = functools.partial(_close_both, move, lambda d: body(d, com, size))

    track = jax.vmap(functools.partial(_track, th=th))

    substep = functools.partial(
        _substep, stage, move, close, close_both, track, steps, (start, direction, travel)
    )

    warm0 = jax.vmap(_cold)(segment)
    st0 = jax.vmap(lambda _: _untouched())(jnp.arange(batch))
    carry0 = (jnp.zeros((batch, 3)), warm0, st0, jnp.zeros(batch))
    advance = functools.partial(_split_step, substep)
    pose, _, st, _ = jax.lax.fori_loop(0, steps["count"], advance, carry0)
    outcome = functools.partial(_finger_outcome, size=size, perimeter=outline.perimeter, th=th)
    return jax.vmap(outcome)(pose, st, residual)


def _close_both(move, body, pose, corner, target, closing, tau):
    """The poses (G, 3) after a move along the twist by tau (G,) that left `target` - closing tau
    of the overlaps (G, 2) open: where a finger pushes on two walls (corner: the stage's contacts,
    normals and which used both), corrected by the least twist that closes both to first order.
    One move along the twist cannot close both overlaps, and closing the deeper lifts the other
    off (the midpoint stage would then solve on one wall and turn the slider back in).
    body: a scaled CoM-frame twist (G, 3) to the body twist of O."""
    both = corner["walls"] & jnp.all(target > 0, 1) & jnp.all(closing > 1e-6, 1)

    def correct():
        rows = jnp.einsum("gwi,gwij->gwj", corner["n"], jax.vmap(_jacobians)(corner["c"]))
        residual = target - closing * tau[:, None]
        gram = jnp.einsum("gwj,gvj->gwv", rows, rows)
        # Cramer's rule on the symmetric 2 x 2 (cheaper than a batched LU).
        det = geometry.cross(gram[:, 0], gram[:, 1])
        det = jnp.where(jnp.abs(det) > 1e-12, det, 1e-12)
        lam = jnp.stack(
            [geometry.cross(residual, gram[:, 1]), geometry.cross(gram[:, 0], residual)], 1
        )
        delta = jnp.where(both[:, None], jnp.einsum("gw,gwj->gj", lam / det[:, None], rows), 0.0)
        return move(pose, body(delta), jnp.ones_like(tau))

    return jax.lax.cond(jnp.any(both), correct, lambda: pose)


def _split_step(substep, k, carry):
    """Step k of a group (carry: poses, warm state, contact history and each trial's turn over
    its last step), in n sub-steps for a trial whose slider turned fast in its last step, so
    that no move turns it by much more than _STEP_TURN: a slider pivoting about a pad near its
    CoM turns several degrees per step, and its outline then sweeps under the finger faster than
    the midpoint rule closes the overlap (penetration over 2 mm: broken)."""
    # One loop, not a cond with a separate whole-step branch: that branch cost 5.5 s more of
    # compile (26.4 s against 20.9 s for this rollout) for a speed-up the bench could not resolve.
    n = jnp.clip(jnp.ceil(carry[3] / _STEP_TURN), 1, _MAX_SUBSTEPS)
    return jax.lax.fori_loop(
        0,
        jnp.max(n).astype(jnp.int32),
        lambda j, c: substep(j, n, k, c),
        (*carry[:3], jnp.zeros_like(n)),
    )


def _substep(stage, move, close, close_both, track, steps, path, j, n, k, carry):
    """Sub-step j of step k for the trials that split it into n (G,) > j (path: their finger
    starts, directions and travels); the others keep their state, so that a trial's outcome
    does not depend on its group."""
    start, direction, travel = path
    step = steps["length"]
    pose, warm, st, turn = carry
    s0 = jnp.minimum((k + j / n) * step, travel)
    s = jnp.minimum((k + (j + 1) / n) * step, travel)
    moving = (k + 1) * step <= travel + 0.5 * step
    half = 0.5 * (s - s0)
    fingers = (start + s0[:, None] * direction, start + (s0 + half)[:, None] * direction)
    limits = (steps["limit"] / n, 2 * step / n)
    pose_new, warm2, first = _midpoint(
        stage, move, close, close_both, pose, warm, fingers, half, limits
    )
    keep = first["overlap"] > 0  # solutions carry over only while in contact
    warm_new = dict(
        t=jnp.where(keep, warm2["t"], jnp.nan),
        slide=jnp.where(keep[:, None], warm2["slide"], jnp.nan),
        k=warm2["k"],
    )
    new = (
        pose_new,
        warm_new,
        track(st, first["record"], s, moving, pose, pose_new),
        jnp.maximum(turn, jnp.abs(pose_new[:, 2] - pose[:, 2]) * n),  # per whole step
    )
    active = j < n
    pick = lambda a, b: jnp.where(active.reshape(-1, *[1] * (a.ndim - 1)), a, b)  # noqa: E731
    return jax.tree_util.tree_map(pick, new, carry)


def _midpoint(stage, move, close, close_both, pose, warm, fingers, half, limits):
    """One step of the midpoint rule for a group: the slider's pose (G, 3) after the finger
    moves over 2 `half` (G,) from fingers[0] (G, 2) through fingers[1], the warm state and the first
    stage's overlap and contact record. First an Euler half step: the contact where the finger
    is (the material point it touches, not one found after it has moved on, which would creep
    along the edge), closed along its twist by the overlap half a step further. Then the twist
    at that half-way state moves the slider from `pose` over the whole step. A residual overlap
    is closed by the next step's first stage, so penetration never accumulates. The two stages
    run as one scan body, so their solves are compiled once. limits: how far the second and the
    first stage may move the slider (3 and 2 steps). close_both: after either stage's move, the
    correction that closes both walls of a finger in a concave corner."""
    finger, mid = fingers

    def half_step(carry, second):
        pose_at, warm_at, first = carry
        pick = lambda a, b: jnp.where(second, a, b)  # noqa: E731
        xi, overlap, approach, closing, warm_new, record, corner = stage(
            pose_at, pick(mid, finger), warm_at, pick(0.0, half)
        )
        # The whole step is closed by the first stage's overlap carried half a step on.
        reach = overlap + half[:, None] * jnp.maximum(approach, 0.0)
        first = jax.tree_util.tree_map(
            pick,
            first,
            dict(reach=reach, overlap=overlap[:, 0], record=record, xi=xi, closing=closing),
        )
        # A slider that spins fast about a pivot can turn out of the finger's way by the
        # half-way state; its twist there closes nothing, and the finger would tunnel in. Such
        # a step falls back to Euler: the first stage's twist.
        stalled = second & (first["overlap"] > 0) & (jnp.max(closing, axis=1) <= 1e-6)
        xi = jnp.where(stalled[:, None], first["xi"], xi)
        closing = jnp.where(stalled[:, None], first["closing"], closing)
        target = pick(first["reach"], overlap)
        tau = close(target, closing, pick(*limits))
        moved = close_both(move(pose, xi, tau), corner, target, closing, tau)
        return (moved, warm_new, first), None

    zero = jnp.zeros_like(half)
    first0 = dict(
        reach=jnp.zeros_like(finger),
        overlap=zero,
        record=dict(gap=zero, arc=zero, stretches=jnp.zeros(half.shape, jnp.int32)),
        xi=jnp.zeros((*half.shape, 3)),
        closing=jnp.zeros_like(finger),
    )
    (pose_new, warm_new, first), _ = jax.lax.scan(
        half_step, (pose, warm, first0), jnp.array([False, True])
    )
    return pose_new, warm_new, first


def contact_twist(points, valid, size, com, contact, normal, direction, mu_p, *, qs):
    """The slider's body twist (B, 3) [v of O's origin in O, omega] per unit finger travel and
    whether the contact sticks (B,), for a finger touching at contact (B, 2) m with inward normal
    (B, 2) and moving along direction (B, 2), from a cold start: the first step of a push.
    points: (S, 2) m supports, valid (S,) bool the rows that are supports (`support_loads`);
    size: () m, the supports' size; com: (B, 2) m; mu_p: (B,)."""

    def one(com, c, n, u, mu):
        slider, _ = _slider(points, com, size, qs, valid)
        warm = _cold(jnp.zeros((), jnp.int32))
        xi, _, sticks = finger_twist(slider, (c - com) / size, n, u, mu, warm, qs.cold_iterations)
        return _to_body(xi, com, size), sticks

    return jax.vmap(one)(com, contact, normal, direction, mu_p)


def first_twist(scene, com, contact, normal, direction, mu_p, qs: QuasistaticConfig):
    """Host entry for `contact_twist` on a scene's supports (numpy in, numpy out)."""
    points = support_points(scene, qs.uniform_n)
    return _twist_on(points, com, contact, normal, direction, mu_p, qs)


def _twist_on(points, com, contact, normal, direction, mu_p, qs, rows=None):
    """`first_twist` on supports points (S, 2) m, padded as `_supports` pads them."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    trials = (f32(x) for x in (com, contact, normal, direction, mu_p))
    args = (*_supports(points, rows), *trials)
    xi, sticks = compiled_call(_EXECUTABLES, "quasistatic_twist", contact_twist, dict(qs=qs), args)
    return np.asarray(xi), np.asarray(sticks)


def _untouched() -> dict:
    """The contact history of a push before the finger touches."""
    zero = jnp.zeros(())
    return dict(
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


def _track(st, rec, s, moving, pose, pose_new, th) -> dict:
    """The contact history after a step at finger travel s (m) that moved the slider from pose to
    pose_new, with the step's contact record (the outcome definitions of docs/physics.md,
    "Outcome of a push")."""
    contact = rec["gap"] <= th.touch_tol
    first = contact & ~st["touched"]
    touched = st["touched"] | contact
    s_first = jnp.where(first, s, st["s_first"])
    theta_first = jnp.where(first, pose[2], st["theta_first"])
    window = touched & ~st["sense_set"] & (s >= s_first + th.sense_travel)
    last_touch = jnp.where(rec["gap"] <= th.lost_tol, s, st["last_touch"])
    return dict(
        touched=touched,
        s_first=s_first,
        theta_first=theta_first,
        arc_first=jnp.where(first, rec["arc"], st["arc_first"]),
        arc_last=jnp.where(contact, rec["arc"], st["arc_last"]),
        sense_turn=jnp.where(window, pose_new[2] - theta_first, st["sense_turn"]),
        sense_set=st["sense_set"] | window,
        last_touch=last_touch,
        lost=st["lost"] | (touched & moving & (s - last_touch > th.lost_travel)),
        overlap=jnp.maximum(st["overlap"], -rec["gap"]),
        stretches=jnp.maximum(st["stretches"], rec["stretches"]),
    )


def _finger_outcome(pose, st, residual, size, perimeter, th) -> dict:
    """The PushOutcome fields from the final pose (3,) and the contact history."""
    turn = jnp.where(st["sense_set"], st["sense_turn"], pose[2] - st["theta_first"])
    sense = jnp.where(st["touched"] & (jnp.abs(turn) >= th.sense_min), jnp.sign(turn), 0.0)
    slid = st["arc_last"] - st["arc_first"]
    slid = jnp.mod(slid + perimeter / 2, perimeter) - perimeter / 2
    penetration = jnp.maximum(st["overlap"], 0.0)  # the overlap a step closes, under one step
    broken = (
        ~jnp.all(jnp.isfinite(pose))
        | (penetration > th.broken_penetration)
        | (residual > 1e-3 * size)  # no loads put the centre of pressure at this CoM
    )
    return dict(
        dtheta=pose[2],
        displacement=pose[:2],
        initial_sense=sense.astype(jnp.int32),
        slid=jnp.where(st["touched"], slid, 0.0),
        touched=st["touched"],
        contact_lost=st["lost"] | ~st["touched"],
        max_penetration=penetration,
        broken=broken,
        at_rest=jnp.ones((), bool),  # quasi-static: nothing moves once the finger stops
        finger_lag=jnp.zeros(()),
        finger_off_line=jnp.zeros(()),
        finger_contacts=st["stretches"],
        # The quasi-static model loads the ground and the touching finger at every step.
        ground_contact_frac=jnp.ones(()),
        finger_contact_frac=jnp.ones(()),
    )


def run_finger(
    scene: Scene,
    host: dict,
    start: np.ndarray,
    direction: np.ndarray,
    travel: np.ndarray,
    config: PushConfig,
) -> dict:
    """Host entry: B single-finger pushes on the quasi-static engine: the trials' com and mu_p
    from host (numpy, as sim.push checks them), the finger's start (B, 2) m, direction (B, 2)
    and travel (B,) m in O. Compiled once per batch bucket and configuration (`_run`: the
    object, the step and the push length are data). Returns the PushOutcome fields the physics
    decides."""
    qs = config.quasistatic
    segment = geometry.nearest_segment(scene.outline, start)[0]
    trials = (host["com"], host["mu_p"], start, direction, travel)
    steps = dict(
        length=jnp.asarray(qs.step, jnp.float32),
        limit=jnp.asarray(3 * qs.step, jnp.float32),  # the second stage's cap, as in f32
        count=jnp.asarray(_steps(travel, qs), jnp.int32),
    )
    # The step travels as data: configurations that differ in it alone share a compile.
    static_qs = dataclasses.replace(qs, step=1.0)
    return _run(
        "quasistatic_finger", finger_rollout, scene, config, trials, segment, steps, static_qs
    )


# ---------------------------------------------------------------------------------------------
# The two-finger jaw


def _in_cone(g: jax.Array, generators: jax.Array) -> jax.Array:
    """Whether the wrench g (3,) is a non-negative combination of generators (4, 3): then three
    of them hold it (Caratheodory)."""
    ok = jnp.zeros((), bool)
    for triple in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)):
        m = generators[jnp.array(triple)].T
        det = jnp.linalg.det(m)
        lam = jnp.linalg.solve(m + 1e-9 * jnp.eye(3), g)
        ok = ok | ((jnp.abs(det) > 1e-9) & jnp.all(lam >= -1e-6 * jnp.linalg.norm(g)))
    return ok


def both_slide_twist(slider, c, n, e, v_p, iterations, bisections: int = 16):
    """Both contacts sliding: the wrench is (1 - b) w_0 + b w_1 of the two edge forces e (2, 2)
    at c (2, 2), b in [0, 1] found by bisection so that one scale of its twist meets both
    contacts' normal velocities (n (2, 2), finger velocity v_p (2,)). Returns the twist (3,)
    and whether such a b exists."""
    w = jnp.stack([_force_wrench(c[0], e[0]), _force_wrench(c[1], e[1])])
    rows = jnp.stack([n[0] @ _point_jacobian(c[0]), n[1] @ _point_jacobian(c[1])])
    approach = n @ v_p

    cold = jnp.full(3, jnp.nan)  # b moves far between evaluations: start each from the ellipsoid

    def mismatch(b):
        xi = plane_twist(slider, (1 - b) * w[0] + b * w[1], cold, iterations + 2)
        speed = rows @ xi
        return geometry.cross(speed, approach), xi  # zero when one scale meets both

    f0, xi0 = mismatch(0.0)
    f1, _ = mismatch(1.0)

    def bisect(carry, _):
        lo, hi, f_lo, _ = carry
        mid = 0.5 * (lo + hi)
        f_mid, xi = mismatch(mid)
        same = jnp.sign(f_mid) == jnp.sign(f_lo)
        lo, hi = jnp.where(same, mid, lo), jnp.where(same, hi, mid)
        return (lo, hi, jnp.where(same, f_mid, f_lo), xi), None

    (_, _, _, xi), _ = jax.lax.scan(bisect, (0.0, 1.0, f0, xi0), None, length=bisections)
    speed = rows @ xi
    scale = approach[0] / jnp.maximum(speed[0], 1e-9)
    exists = (jnp.sign(f0) != jnp.sign(f1)) & (speed[0] > 1e-9) & (scale > 0)
    return xi * scale, exists


def jaw_twist(slider, c, n, v_p, mu, over, warm, iterations):
    """The slider's twist (3,) under the jaw's two fingers (contacts c (2, 2), inward normals
    n (2, 2), common velocity v_p (2,), all scaled CoM frame; over (2,): which push). With both:
    a translation with the jaw when its wrench lies in the cone of the four edge wrenches
    (both stick, or one slides without slip), else one finger pushing while the other falls
    behind, else both sliding (on the sides the translation's force leans to)."""
    t_dir = geometry.left_normal(n)
    singles, warms = [], []
    for k in range(2):
        own = dict(t=warm["t"][k], slide=warm["slide"][k])
        xi, solved, _ = finger_twist(slider, c[k], n[k], v_p, mu, own, iterations)
        singles.append(xi)
        warms.append(solved)
    rows = jnp.stack([n[k] @ _point_jacobian(c[k]) for k in range(2)])
    approach = n @ v_p
    # One finger pushing, the other falling behind; a single twist without scale (its contact
    # barely moves along the normal) would leave any other wall behind and holds nothing.
    behind = [
        (rows[1 - k] @ singles[k] >= approach[1 - k] - 1e-4)
        & jnp.all(jnp.abs(singles[k]) < _NO_SCALE)
        for k in range(2)
    ]
    translation = jnp.array([v_p[0], v_p[1], 0.0])
    g, _ = resistance(slider, translation)
    edges = jnp.stack([_edge(n[k], t_dir[k], mu, side) for k in range(2) for side in (1.0, -1.0)])
    generators = jnp.stack([_force_wrench(c[k // 2], edges[k]) for k in range(4)])
    # Both sliding: first on the sides the translation's force leans to, else on any sides
    # whose slips the friction forces oppose (a finger in a concave corner, where the lean
    # can be wrong on one wall), and never with a twist that has no scale.
    lean = jnp.where(jnp.sum(t_dir * g[:2], -1) >= 0, 1.0, -1.0)
    xi_both, both_slide = jnp.zeros(3), jnp.zeros((), bool)
    for flip in ((-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)):
        sides = lean * jnp.array(flip)
        e = jnp.stack([_edge(n[k], t_dir[k], mu, sides[k]) for k in range(2)])
        xi_k, ok = both_slide_twist(slider, c, n, e, v_p, iterations)
        slip = jnp.stack([t_dir[k] @ (v_p - _point_jacobian(c[k]) @ xi_k) for k in range(2)])
        ok = ok & jnp.all(sides * slip > 0) & jnp.all(jnp.abs(xi_k) < _NO_SCALE)
        xi_both = jnp.where(ok, xi_k, xi_both)
        both_slide = both_slide | ok
    deeper = jnp.where(approach[0] >= approach[1], singles[0], singles[1])
    xi_two = jnp.where(
        _in_cone(g, generators),
        translation,
        jnp.where(
            behind[0],
            singles[0],
            jnp.where(behind[1], singles[1], jnp.where(both_slide, xi_both, deeper)),
        ),
    )
    xi = jnp.where(over[0] & over[1], xi_two, jnp.where(over[0], singles[0], singles[1]))
    warm = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *warms)
    return xi, rows @ xi, warm


def _jaw_stage(slider, outline, com, size, mu, pose, fingers_w, u_w, warm, radius, qs, th):
    """The jaw's fingers at world positions fingers_w (2, 2) moving along u_w (2,) against the
    slider at pose (3,): the body twist (3,), the overlaps (2,), the approaches and closing
    speeds (2,) per unit travel, the warm state and the contact records."""
    fingers_o = geometry.rotate(fingers_w - pose[:2], -pose[2])
    found = [_contact(outline, fingers_o[k], warm["k"][k], radius, th.touch_tol) for k in range(2)]
    point, n, overlap, _, _, seg = (jnp.stack(x) for x in zip(*found, strict=True))
    point, n, overlap = point[:, 0], n[:, 0], overlap[:, 0]  # each finger's first wall
    v_p = geometry.rotate(u_w, -pose[2])
    approach = n @ v_p
    # A finger that reaches the outline within this step takes part: deciding on the overlap
    # alone would push with one finger for a step, turn the slider and then with the other.
    over = (overlap > -qs.step * approach) & (approach > 1e-6)
    xi, closing, solved = jaw_twist(
        slider, (point - com) / size, n, v_p, mu, over, warm, qs.newton_iterations
    )
    return _to_body(xi, com, size), overlap, approach, closing, dict(solved, k=seg)


def _jaw_step(slider, outline, com, size, mu, pose, body0, body1, offsets, u_w, warm, r, qs, th):
    """One step of the jaw's body from world position body0 to body1 (2,), by the midpoint rule
    of `_finger_step`."""
    stage = functools.partial(_jaw_stage, slider, outline, com, size, mu)
    mid = 0.5 * (body0 + body1) + offsets
    half = 0.5 * jnp.linalg.norm(body1 - body0)
    xi1, overlap1, approach1, closing1, warm1 = stage(pose, mid, u_w, warm, r, qs, th)
    pose_half = _move(pose, xi1, _close(overlap1, closing1, 2 * qs.step))
    xi2, _, _, closing2, warm2 = stage(pose_half, mid, u_w, warm1, r, qs, th)
    reach = overlap1 + half * jnp.maximum(approach1, 0.0)
    new_pose = _move(pose, xi2, _close(reach, closing2, 3 * qs.step))
    keep = overlap1 > 0
    warm = dict(
        t=jnp.where(keep, warm2["t"], jnp.nan),
        slide=jnp.where(keep[:, None], warm2["slide"], jnp.nan),
        k=warm2["k"],
    )
    return new_pose, overlap1, warm


def jaw_rollout(
    supports,
    com,
    mu_p,
    pose0,
    start,
    direction,
    offsets,
    travel,
    segments,
    outline,
    steps,
    *,
    radius,
    qs,
    th,
):
    """Outcomes of B parallel-jaw pushes (the fields of types.JawOutcome). supports: `_Supports`;
    com: (B, 2) m in O; mu_p: (B,); pose0: (B, 3) the slider's world pose; start: (B, 2) m the
    jaw body (finger 0) at t = 0; direction: (B, 2) unit, world; offsets: (B, 2, 2) m, each
    finger from the body, world; travel: (B,) m; segments: (B, 2) int32 search starts; steps:
    the step count and the (K,) frames to keep (`run_jaw`; data, so that neither the push length
    nor the frames compile anew)."""
    TRACE_COUNTS["quasistatic_jaw"] += 1
    frames = steps["frames"]
    size = supports.size

    def one(com, mu, p0, b0, u, off, total, seg0):
        slider, residual = _slider(supports.points, com, size, qs, supports.valid)

        def step(k, carry):
            pose, warm, st = carry
            s0 = jnp.minimum(k * qs.step, total)
            s = jnp.minimum((k + 1) * qs.step, total)
            pose_new, overlap, warm = _jaw_step(
                slider,
                outline,
                com,
                size,
                mu,
                pose,
                b0 + s0 * u,
                b0 + s * u,
                off,
                u,
                warm,
                radius,
                qs,
                th,
            )
            contact = -overlap <= th.touch_tol
            first = contact & ~st["touched"]
            at = frames == k  # the frames that are this step
            st = dict(
                touched=st["touched"] | contact,
                touch_travel=jnp.where(first, s, st["touch_travel"]),
                overlap=jnp.maximum(st["overlap"], jnp.max(overlap)),
                finite=st["finite"] & jnp.all(jnp.isfinite(pose_new)),
                poses=jnp.where(at[:, None], pose_new, st["poses"]),
                travel=jnp.where(at, s, st["travel"]),
            )
            return pose_new, warm, st

        warm0 = dict(t=jnp.full(2, jnp.nan), slide=jnp.full((2, 3), jnp.nan), k=seg0)
        st0 = dict(
            touched=jnp.zeros(2, bool),
            touch_travel=jnp.zeros(2),
            overlap=jnp.full((), -jnp.inf),
            finite=jnp.ones((), bool),
            poses=jnp.zeros((frames.shape[0], 3)),
            travel=jnp.zeros(frames.shape[0]),
        )
        pose, _, st = jax.lax.fori_loop(0, steps["count"], step, (p0, warm0, st0))
        return _jaw_outcome(p0, pose, st, residual, size, th)

    return jax.vmap(one)(com, mu_p, pose0, start, direction, offsets, travel, segments)


def _jaw_outcome(p0, pose, st, residual, size, th) -> dict:
    """The JawOutcome fields from the start and final poses (3,) and the contact history (with
    the poses and body travel at the frames)."""
    penetration = jnp.maximum(st["overlap"], 0.0)
    return dict(
        pose_start=p0,
        pose_end=pose,
        poses=st["poses"],
        travel=st["travel"],
        dtheta=pose[2] - p0[2],
        displacement=pose[:2] - p0[:2],
        touched=st["touched"],
        touch_travel=st["touch_travel"],
        max_penetration=penetration,
        broken=~st["finite"] | (penetration > th.broken_penetration) | (residual > 1e-3 * size),
        at_rest=jnp.ones((), bool),  # quasi-static: nothing moves once the jaw stops
    )


def run_jaw(scene, host, pose0, start, direction, offsets, travel, n_frames, config) -> dict:
    """Host entry: B parallel-jaw pushes on the quasi-static engine (numpy, SI; the world frame
    and arguments of sim.push.push_jaw). Returns the JawOutcome fields."""
    qs = config.quasistatic
    n_steps = _steps(travel, qs)
    # n_frames steps spread over the push; on a push of fewer steps the repeats are dropped
    # after the call, as the MuJoCo engines do, so the device arrays keep their shape.
    frames = np.linspace(0, n_steps - 1, n_frames).round().astype(int)
    kept = np.unique(frames, return_index=True)[1]
    fingers = start[:, None, :] + offsets  # world, at t = 0
    local = geometry.rotate(fingers - pose0[:, None, :2], -pose0[:, None, 2])
    segments = geometry.nearest_segment(scene.outline, local.reshape(-1, 2))[0].reshape(-1, 2)
    trials = (host["com"], host["mu_p"], pose0, start, direction, offsets, travel)
    steps = dict(count=jnp.asarray(n_steps, jnp.int32), frames=jnp.asarray(frames, jnp.int32))
    out = _run("quasistatic_jaw", jaw_rollout, scene, config, trials, segments, steps, qs)
    return dict(out, poses=out["poses"][:, kept], travel=out["travel"][:, kept])


def _steps(travel: np.ndarray, qs: QuasistaticConfig) -> int:
    """Steps the longest travel (B,) m takes."""
    return int(np.ceil(float(np.max(travel)) / qs.step)) + 1


# Supports are padded to a multiple of this many rows (without load; the library's pads number
# 18-55), so that objects share a compile.
_SUPPORT_ROWS = 32


class _Supports(NamedTuple):
    """A slider's supports on the device. points: (S, 2) m, padded (`_supports`); valid: (S,)
    bool, the rows that are supports (`support_loads`); size: () m, their largest distance from
    their mean."""

    points: jax.Array
    valid: jax.Array
    size: jax.Array


def _supports(points: np.ndarray, rows: int | None = None) -> _Supports:
    """Supports (S, 2) m for the device, padded to a multiple of `rows` (default _SUPPORT_ROWS)
    by repeating the last."""
    points = np.asarray(points, dtype=float)
    padded = geometry.repeat_last(points, rows or _SUPPORT_ROWS)
    size = np.max(np.linalg.norm(points - points.mean(0), axis=1))
    valid = jnp.asarray(np.arange(len(padded)) < len(points))
    return _Supports(jnp.asarray(padded, jnp.float32), valid, jnp.asarray(size, jnp.float32))


def _batch_rows(batch: int) -> int:
    """The batch a rollout of `batch` trials runs at: 32, 64, then multiples of _GROUP, so that
    a handful of shapes serve every batch size. Nothing smaller than 32: a plan's second pushes
    (a few trials) then share the first pushes' compile (15-30 s for the jaw on 2 CPU cores),
    for 0.01 s more per call (one 50 mm push on the rectangle: 0.025-0.037 s at 16 rows,
    0.034-0.042 s at 32)."""
    if batch > _GROUP:
        return _GROUP * -(-batch // _GROUP)
    return max(32, 1 << (batch - 1).bit_length())


def _run(name, rollout, scene, config, trials, segments, steps, qs) -> dict:
    """The device call of a rollout: the scene's supports and outline (padded, `_supports` and
    `_outline`), the trials' arrays (B, ...) (float32) and their search segments, padded to
    `_batch_rows` by repeating the last trial, and `steps` (data). Compiled once per shape and
    static values (qs: the configuration the rollout sees), so that objects, batch sizes and push
    lengths share compiles."""
    batch = len(trials[0])
    rows = _batch_rows(batch)
    args = (
        _supports(support_points(scene, qs.uniform_n)),
        *(jnp.asarray(geometry.repeat_last(x, rows), jnp.float32) for x in trials),
        jnp.asarray(geometry.repeat_last(segments, rows), jnp.int32),
        _outline(scene),
        steps,
    )
    static = dict(radius=scene.config.finger_radius, qs=qs, th=config.thresholds)
    batched = range(1, len(trials) + 2)  # the trials and their segments
    out = _on_all_devices(name, rollout, static, args, batched=batched)
    return {k: v[:batch] for k, v in out.items()}


def _on_all_devices(name, fn, static, args, batched):
    """fn(*args, **static) compiled once per signature, the arguments at positions `batched`
    (B, ...) split over all local devices (on a CPU, its cores where the command asked XLA
    for one device each) by shard_map, so each device runs its own scan and its own
    batch-level conditions; the batch padded to a multiple of the device count by repeating
    its last trial."""
    devices = jax.local_devices()
    batch = int(args[batched[0]].shape[0])
    if len(devices) == 1:
        return compiled_call(_EXECUTABLES, name, fn, static, args)
    padded = len(devices) * -(-batch // len(devices))
    idx = np.minimum(np.arange(padded), batch - 1)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    split, whole = jax.sharding.PartitionSpec("batch"), jax.sharding.PartitionSpec()
    specs = tuple(
        jax.tree_util.tree_map(lambda _, s=split if i in batched else whole: s, a)
        for i, a in enumerate(args)
    )
    placed = tuple(a[idx] if i in batched else a for i, a in enumerate(args))

    def sharded(*a, **kw):
        return jax.shard_map(
            functools.partial(fn, **kw), mesh=mesh, in_specs=specs, out_specs=split, check_vma=False
        )(*a)

    out = compiled_call(_EXECUTABLES, name + "_sharded", sharded, static, placed)
    return {k: v[:batch] for k, v in out.items()}
