"""The twists of a group of single-finger trials at one stage of a step, each trial's answer
depending on its own data alone: the one-wall solve (sticking, or sliding where a trial slides),
more iterations where a trial has no warm start, and the two-wall solve for a finger in a
concave corner; the costly solves gathered over only the trials that need them."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from evtjax.sim.config import QuasistaticConfig
from evtjax.sim.quasistatic.twists import (
    NO_SCALE,
    WarmStart,
    jaw_twist,
    point_jacobian,
    slide_twist,
    stick_test,
)


def _one_wall(qs: QuasistaticConfig, sliders, c, n, v_p, mu, warm: WarmStart, matters):
    """The twists (G, 3) (scaled CoM frame) of a group of G fingers each on its first wall, the
    closing speeds (G, 2) of their two walls and the warm state. The sliding solve runs only
    when one of the trials whose twist `matters` (G,) slides (most contacts stick, and the
    solve costs as much as the sticking one), and a trial without a previous solution gets
    qs.cold_iterations, the others qs.newton_iterations (the extra solve runs only at steps
    where one has none). Each trial's
    answer depends on its own data alone, so a trial's outcome does not depend on its group."""
    iterations, cold_iterations = qs.newton_iterations, qs.cold_iterations
    cold = ~jnp.isfinite(warm.t) & matters
    xi_stick, sticks, e = _by_warmth(
        stick_test,
        cold,
        (sliders, c[:, 0], n[:, 0], v_p, mu, warm.t),
        iterations,
        cold_iterations,
    )
    slides = ~sticks & matters

    def sliding(_):
        args = (sliders, c[:, 0], n[:, 0], e, v_p, warm.slide)
        cold_slide = ~jnp.all(jnp.isfinite(warm.slide), 1) & slides
        plane, xi_slide = _by_warmth(slide_twist, cold_slide, args, iterations, cold_iterations)
        return jnp.where(slides[:, None], xi_slide, xi_stick), jnp.where(
            slides[:, None], plane, xi_stick
        )

    xi, plane = jax.lax.cond(jnp.any(slides), sliding, lambda _: (xi_stick, xi_stick), None)
    approach = jnp.sum(n[:, 0] * v_p, -1)
    second = jnp.einsum("bi,bij,bj->b", n[:, 1], point_jacobians(c[:, 1]), xi)
    closing = jnp.stack([approach, second], 1)
    t = xi_stick[:, 2]
    return xi, closing, WarmStart(slide=plane, t=t)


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


def point_jacobians(c: jax.Array) -> jax.Array:
    """(G, 2, 3) `point_jacobian` of each point of c (G, 2)."""
    return jax.vmap(point_jacobian)(c)


def _two_walls(slider, c, n, v_p, mu, warm: WarmStart, second, iterations):
    """One finger on its two walls (c, n (2, 2)) at once, as a rigid two-point pusher
    (`jaw_twist`; `second`: whether the second wall pushes): the twist (3,), the closing speeds
    (2,) of the two walls and the warm state."""
    t = jnp.stack([warm.t, jnp.nan])
    pair = WarmStart(slide=jnp.stack([warm.slide, jnp.full(3, jnp.nan)]), t=t)
    over = jnp.stack([jnp.ones((), bool), second])
    xi, closing, solved = jaw_twist(slider, c, n, v_p, mu, over, pair, iterations)
    t = solved.t[0]
    return xi, closing, WarmStart(slide=solved.slide[0], t=t)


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


def group_twists(qs: QuasistaticConfig, args, near, approach, matters):
    """The twists (G, 3), closing speeds (G, 2) and warm state of a group's fingers (args: the
    sliders, contacts, normals, finger velocities, frictions and warm state), and which used
    both walls: the one-wall answer, the two-wall one where a finger's second wall is `near`
    (G,) and the one-wall twist would drive it in (approach (G, 2): the finger's normal speeds),
    and zero twists with the warm state kept where its twist does not matter; no solve at all
    when none matters."""
    solved = args[-1]
    one = functools.partial(_one_wall, qs)
    two = jax.vmap(functools.partial(_two_walls, iterations=qs.cold_iterations))

    def solve():
        xi, closing, new = one(*args, matters)
        # The finger approaches the second wall or the slider turns it into the finger, or the
        # one-wall answer has no scale (sliding on the first wall alone would not move its
        # contact along the normal: then the second wall must push). The others keep the
        # one-wall answer, so that their outcomes do not depend on their group.
        stalled = ~jnp.all(jnp.abs(xi) < NO_SCALE, axis=1)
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
