"""The slider's twist under one pushing contact (sticking when its force lies in the friction
cone, the motion cone test, else sliding on the violated edge) and under two (the jaw's fingers,
or one finger on both walls of a concave corner). Twists [vx, vy, omega L] are per unit of
finger travel at the CoM, in the CoM frame scaled by the slider's size L, so all unknowns are
O(1); forces are in units of mu_g m g."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from evtjax import geometry
from evtjax.sim.quasistatic.limit_surface import STEP_LENGTHS, minimize, resistance, stiffness

# A one-wall twist this large (per unit travel, scaled) has no scale: `slide_twist` divided by a
# normal speed of about zero. Real ones stay under about 60 (a slider pivoting next to a
# frictionless finger).
NO_SCALE = 1e3


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class WarmStart:
    """A contact's last twist solves, which start the next step's (NaN where there are none).

    slide: (..., 3) the last sliding solve's unscaled twist (a sticking contact's twist where it
    stuck: the two meet on the cone's edge). t: (...) the sticking line's parameter.
    """

    slide: jax.Array
    t: jax.Array


def point_jacobian(c: jax.Array) -> jax.Array:
    """(2, 3): twist [vx, vy, omega L] at the CoM → velocity of the point c (2,) (scaled)."""
    return jnp.array([[1.0, 0.0, -c[1]], [0.0, 1.0, c[0]]])


def force_wrench(c: jax.Array, force: jax.Array) -> jax.Array:
    """(3,) the wrench of a force (2,) at point c (2,) (scaled CoM frame)."""
    return jnp.array([force[0], force[1], geometry.cross(c, force)])


def cone_edge(n: jax.Array, t: jax.Array, mu: jax.Array, side: jax.Array) -> jax.Array:
    """(2,) unit force on the friction cone's edge on `side` (+1: towards t)."""
    e = n + side * mu * t
    return e / jnp.linalg.norm(e)


def stick_twist(slider, c, v_p, t0, iterations):
    """The sticking twist: the contact point c (2,) moves with the finger's velocity v_p (2,)
    and the wrench puts no moment about c, i.e. the least dissipation on the line
    xi = (v_p, 0) + t (c_y, -c_x, 1), from t0 (NaN: the ellipsoid's t, exact for the
    ellipsoid). Returns xi (3,) and the contact force (2,) (units of mu_g m g)."""
    base = jnp.array([v_p[0], v_p[1], 0.0])
    about_c = jnp.array([c[1], -c[0], 1.0])
    k = stiffness(slider)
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
    method from t with the step-length search of `minimize`. Along the line each support's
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
        candidates = t - STEP_LENGTHS * jnp.clip(step, -0.5, 0.5)  # (K,) as in `minimize`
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
    k = stiffness(slider)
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
        xi = minimize(slider, origin, basis, basis.T @ (xi - origin), iterations)
    return xi


def slide_twist(slider, c, n, e, v_p, xi0, iterations):
    """The sliding twist: its wrench is parallel to the wrench of the unit force e (2,) at c (2,)
    (`plane_twist`), scaled so that the contact point's normal velocity matches the finger's.
    Returns the unscaled twist (3,) (the next step's start) and the scaled one."""
    xi = plane_twist(slider, force_wrench(c, e), xi0, iterations)
    normal_speed = n @ point_jacobian(c) @ xi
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
    return xi_stick, sticks, cone_edge(n, t_dir, mu, jnp.where(ft >= 0, 1.0, -1.0))


def finger_twist(slider, c, n, v_p, mu, warm: WarmStart, iterations):
    """The slider's twist (3,) for one finger contact (the arguments of `stick_test`): sticking
    when its force lies in the cone, else sliding on the violated edge, from the last solutions
    `warm`; returns the new ones and whether it sticks."""
    xi_stick, sticks, e = stick_test(slider, c, n, v_p, mu, warm.t, iterations)
    plane, xi_slide = slide_twist(slider, c, n, e, v_p, warm.slide, iterations)
    t = xi_stick[2]
    solved = WarmStart(slide=jnp.where(sticks, xi_stick, plane), t=t)
    return jnp.where(sticks, xi_stick, xi_slide), solved, sticks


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
    w = jnp.stack([force_wrench(c[0], e[0]), force_wrench(c[1], e[1])])
    rows = jnp.stack([n[0] @ point_jacobian(c[0]), n[1] @ point_jacobian(c[1])])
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
        own = WarmStart(slide=warm.slide[k], t=warm.t[k])
        xi, solved, _ = finger_twist(slider, c[k], n[k], v_p, mu, own, iterations)
        singles.append(xi)
        warms.append(solved)
    rows = jnp.stack([n[k] @ point_jacobian(c[k]) for k in range(2)])
    approach = n @ v_p
    # One finger pushing, the other falling behind; a single twist without scale (its contact
    # barely moves along the normal) would leave any other wall behind and holds nothing.
    behind = [
        (rows[1 - k] @ singles[k] >= approach[1 - k] - 1e-4)
        & jnp.all(jnp.abs(singles[k]) < NO_SCALE)
        for k in range(2)
    ]
    translation = jnp.array([v_p[0], v_p[1], 0.0])
    g, _ = resistance(slider, translation)
    edges = jnp.stack(
        [cone_edge(n[k], t_dir[k], mu, side) for k in range(2) for side in (1.0, -1.0)]
    )
    generators = jnp.stack([force_wrench(c[k // 2], edges[k]) for k in range(4)])
    # Both sliding: first on the sides the translation's force leans to, else on any sides
    # whose slips the friction forces oppose (a finger in a concave corner, where the lean
    # can be wrong on one wall), and never with a twist that has no scale.
    lean = jnp.where(jnp.sum(t_dir * g[:2], -1) >= 0, 1.0, -1.0)
    xi_both, both_slide = jnp.zeros(3), jnp.zeros((), bool)
    for flip in ((-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)):
        sides = lean * jnp.array(flip)
        e = jnp.stack([cone_edge(n[k], t_dir[k], mu, sides[k]) for k in range(2)])
        xi_k, ok = both_slide_twist(slider, c, n, e, v_p, iterations)
        slip = jnp.stack([t_dir[k] @ (v_p - point_jacobian(c[k]) @ xi_k) for k in range(2)])
        ok = ok & jnp.all(sides * slip > 0) & jnp.all(jnp.abs(xi_k) < NO_SCALE)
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
