"""Mason's Voting Theorem and its extensions (EVT 1, Sec. III-C/E): the vote, the bands of rays
that may decide it, and the CoM-region update rules derived from the vote.

Conventions (DESIGN.md): the moment of a ray (p, d) about c is m = (p - c) x d; m > 0 turns the body
counter-clockwise about c, and then c lies on the ray's left. So an observed counter-clockwise
rotation puts the CoM left of the deciding ray, a clockwise one right of it, and a pure
translation on it. Every function here works on single rays and points; vmap adds trials.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from evtjax import region
from evtjax.types import Band, Line, Region, RegionGrid

CCW, TRANSLATION, CW = 1, 0, -1


def rotate(v: jax.Array, angle: jax.Array) -> jax.Array:
    """(..., 2) vectors rotated counter-clockwise by `angle` (rad)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def left_normal(v: jax.Array) -> jax.Array:
    """(..., 2) `v` turned 90 deg counter-clockwise: the direction 'to the left' of a ray along v."""
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


def cross(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def moment(point: jax.Array, direction: jax.Array, c: jax.Array) -> jax.Array:
    """m = (p - c) x d: positive when a force along the ray turns the body CCW about c. For a unit
    direction it is the signed distance of c from the ray's line (positive on the left)."""
    return cross(point - c, direction)


def deciding_direction(alpha: jax.Array, normal: jax.Array, push: jax.Array) -> jax.Array:
    """The MVT's deciding ray: the middle one of R_fl, R_p, R_fr (all from the contact).

    alpha: friction half angle (rad); normal: (2,) true inward normal; push: (2,) actual push
    direction, within 90 deg of the normal. Returns (2,) the middle direction: R_p inside the
    friction cone, else the cone edge on R_p's side.
    """
    offset = jnp.arctan2(cross(normal, push), jnp.dot(normal, push))  # push angle from normal
    return rotate(normal, jnp.clip(offset, -alpha, alpha))


def mvt_vote(
    alpha: jax.Array,
    normal: jax.Array,
    contact: jax.Array,
    push: jax.Array,
    com: jax.Array,
    tolerance: float = 1e-6,
) -> jax.Array:
    """The sense of rotation the MVT predicts: +1 CCW, -1 CW, 0 undecided (the deciding ray passes
    within `tolerance` metres of the CoM, the pure-translation case). int32 scalar."""
    m = moment(contact, deciding_direction(alpha, normal, push), com)
    return jnp.where(jnp.abs(m) <= tolerance, TRANSLATION, jnp.sign(m)).astype(jnp.int32)


def band(
    contact: jax.Array,
    direction: jax.Array,
    half_angle: jax.Array,
    d_e: jax.Array,
    right_angle: jax.Array | None = None,
) -> Band:
    """All rays with a base point within d_e of `contact` and a direction from `right_angle`
    clockwise to `half_angle` counter-clockwise of `direction` (right_angle defaults to
    half_angle), bounded by two lines: the left edge runs along the most counter-clockwise
    direction from the contact shifted d_e to its left, the right edge mirrors it.

    Shifting perpendicular to each edge (not along the boundary) keeps every such ray on the inner
    side of both edges ahead of the contact, whatever the boundary's curvature.
    """
    d_left = rotate(direction, half_angle)
    d_right = rotate(direction, -(half_angle if right_angle is None else right_angle))
    left = Line(contact + d_e * left_normal(d_left), d_left)
    right = Line(contact - d_e * left_normal(d_right), d_right)
    return Band(left, right)


def push_band(contact, direction, d_e, theta_e) -> Band:
    """C_p: every actual push ray, given the commanded contact and direction (EVT 1 variant)."""
    return band(contact, direction, theta_e, d_e)


def normal_band(contact, normal_est, delta, d_e, theta_e, push_angle=0.0) -> Band:
    """+C_n: every ray that can decide when R_p may lie outside the friction cone. The deciding
    ray lies between the true normal (within delta of the estimate) and R_p (within theta_e of
    the commanded direction, `push_angle` counter-clockwise of the estimate; Alg. 1 pushes along
    the estimate, angle 0), so its direction is within max(delta, theta_e) of the estimate."""
    left = jnp.maximum(delta, push_angle + theta_e)
    right = jnp.maximum(delta, theta_e - push_angle)
    return band(contact, normal_est, left, d_e, right)


def observed_sense(dtheta: jax.Array, theta_pt: float) -> jax.Array:
    """+1 / -1 for a rotation beyond theta_PT (rad), 0 for a pure translation. int32."""
    return jnp.where(jnp.abs(dtheta) <= theta_pt, TRANSLATION, jnp.sign(dtheta)).astype(jnp.int32)


def keeps_point(b: Band, sense: jax.Array, c: jax.Array) -> jax.Array:
    """Whether the update rule for `sense` keeps point c (the exact, polygon-free form).

    CCW: (band ∩ A) ∪ (the part of A left of the band) = A ∩ (left of L ∪ left of R);
    CW: the mirror; translation: band ∩ A (the deciding ray passed through the CoM).
    """
    left_of_l = moment(b.left.point, b.left.direction, c) >= 0
    left_of_r = moment(b.right.point, b.right.direction, c) >= 0
    right_of_l = moment(b.left.point, b.left.direction, c) <= 0
    right_of_r = moment(b.right.point, b.right.direction, c) <= 0
    return jnp.where(
        sense == CCW,
        left_of_l | left_of_r,
        jnp.where(sense == CW, right_of_l | right_of_r, right_of_l & left_of_r),
    )


# ---------------------------------------------------------------------------------------------
# The same rules on raster regions (conservative: the exact kept set lies inside the raster)


def update_region(grid: RegionGrid, a_com: Region, b: Band, sense: jax.Array) -> Region:
    """A_CoM after a push with band `b` and observed `sense` (the rule of `keeps_point`)."""
    side = jnp.where(sense == CW, -1.0, 1.0)
    beside = region.union(
        region.half_plane(grid, b.left.point, b.left.direction, side),
        region.half_plane(grid, b.right.point, b.right.direction, side),
    )
    inside = region.band(grid, b.left.point, b.left.direction, b.right.point, b.right.direction)
    keep = jnp.where(sense == TRANSLATION, inside.bits, beside.bits)
    return region.intersect(a_com, Region(keep))


def split_areas(grid: RegionGrid, a_com: Region, prefix: jax.Array, b: Band) -> jax.Array:
    """(3,) m^2: the parts of A_CoM wholly left of the band (A_l, cut away by a clockwise
    observation), in it (kept whatever happens) and wholly right of it (A_r, cut away by a
    counter-clockwise one), as the raster update would cut them. prefix: A_CoM's
    `region.word_prefix`, shared by all candidates of a round."""
    return region.band_split_areas(
        grid, a_com, prefix, b.left.point, b.left.direction, b.right.point, b.right.direction
    )


def split_score(areas: jax.Array) -> jax.Array:
    """Eq. 2 / Eq. 3: 2 A_l A_r / (A_l^2 + A_r^2 + A_band^2), 1 for equal sides and an empty band
    (to be maximised). areas: (3,) from `split_areas`."""
    left, inside, right = areas[0], areas[1], areas[2]
    denom = left**2 + right**2 + inside**2
    return jnp.where(denom > 0, 2 * left * right / jnp.where(denom > 0, denom, 1.0), 0.0)


def direction_score(direction: jax.Array, minor_axis: jax.Array) -> jax.Array:
    """Eq. 4: |ñ · V_minor|, 1 when the push runs along the region's minor axis (its cut then
    splits the long axis)."""
    return jnp.abs(jnp.dot(direction, minor_axis))
