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

The modules, bottom to top: `supports` (supports and loads), `limit_surface`, `twists` (one and
two pushing contacts), `contact` (the outline on the device and the contact search), `motion`
(moves, and the midpoint rule the finger and the jaw share), `batching` (the device call),
`history` (a push's contact history and outcome), `finger_solve` (a group's twists), `finger`
(the single-finger rollout) and `jaw`.
"""

from evtjax.sim.quasistatic.finger import (
    contact_twist,
    finger_rollout,
    first_twist,
    run_finger,
    twist_on,
)
from evtjax.sim.quasistatic.jaw import JawPushes, jaw_rollout, run_jaw
from evtjax.sim.quasistatic.limit_surface import Slider, dissipation, make_slider, resistance
from evtjax.sim.quasistatic.supports import load_residual, support_loads, support_points
from evtjax.sim.quasistatic.twists import (
    WarmStart,
    both_slide_twist,
    finger_twist,
    jaw_twist,
    plane_twist,
    slide_twist,
    stick_test,
    stick_twist,
)

__all__ = [
    "JawPushes",
    "Slider",
    "WarmStart",
    "both_slide_twist",
    "contact_twist",
    "dissipation",
    "finger_rollout",
    "finger_twist",
    "first_twist",
    "jaw_rollout",
    "jaw_twist",
    "load_residual",
    "make_slider",
    "plane_twist",
    "resistance",
    "run_finger",
    "run_jaw",
    "slide_twist",
    "stick_test",
    "stick_twist",
    "support_loads",
    "support_points",
    "twist_on",
]
