"""Mason's Voting Theorem and its extensions (EVT 1, Sec. III-C/E): the vote, the bands of rays
that may decide it, and the CoM-region update rules derived from the vote.

Conventions (docs/theory.md): the moment of a ray (p, d) about c is m = (p - c) x d; m > 0 turns the body
counter-clockwise about c, and then c lies on the ray's left. So an observed counter-clockwise
rotation puts the CoM left of the deciding ray, a clockwise one right of it, and a pure
translation on it. Every function here works on single rays and points; vmap adds trials.

The update rules (docs/theory.md "The CoM region") hold on both sides of the contact: the vote says on
which side of the deciding ray's whole line of action the CoM lies, and on a concave object the
CoM can lie behind the contact. The deciding line is one of a family (a base point within d_e of
the contact, a direction between d_r and d_l, types.Band); each rule keeps exactly the points
that some line of the family leaves on the observed side, using four lines: d_l and d_r through
the contact, each shifted d_e to either side.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from evtjax import region
from evtjax.geometry import cross, left_normal, rotate
from evtjax.types import Band, Line, Region, RegionGrid

CCW, TRANSLATION, CW = 1, 0, -1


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


# mvt_vote over (B,) pushes, compiled once per batch size: run eagerly, vmap dispatches each of
# its operations on its own (a tenth of a second per call on a CPU).
mvt_votes = jax.jit(jax.vmap(mvt_vote))


# A family spanning 180 deg or more leaves every point on either side of one of its lines; its
# rules then keep everything, by this stand-in for an unbounded d_e (metres, far outside any grid).
_KEEP_ALL_D_E = 1e3


def band(
    contact: jax.Array,
    direction: jax.Array,
    half_angle: jax.Array,
    d_e: jax.Array,
    right_angle: jax.Array | None = None,
) -> Band:
    """The family of lines with a base point within d_e of `contact` and a direction from
    `right_angle` clockwise to `half_angle` counter-clockwise of `direction` (right_angle
    defaults to half_angle). Angles are taken from the estimated normal, so the span stays
    under 180 deg for any sane bound; a wider one (which the configs refuse) keeps everything,
    never cuts wrongly.
    """
    right = half_angle if right_angle is None else right_angle
    wide = half_angle + right >= jnp.pi
    return Band(
        contact=jnp.asarray(contact),
        d_left=rotate(jnp.asarray(direction), half_angle),
        d_right=rotate(jnp.asarray(direction), -right),
        d_e=jnp.where(wide, _KEEP_ALL_D_E, d_e),
    )


def push_band(contact, direction, d_e, theta_e) -> Band:
    """C_p: every actual push line, given the commanded contact and direction (EVT 1 variant)."""
    return band(contact, direction, theta_e, d_e)


def normal_band(contact, normal_est, delta, d_e, theta_e, push_angle=0.0) -> Band:
    """+C_n: every line that can decide when R_p may lie outside the friction cone. The deciding
    ray lies between the true normal (within delta of the estimate) and R_p (within theta_e of
    the commanded direction, `push_angle` counter-clockwise of the estimate; Alg. 1 pushes along
    the estimate, angle 0), so its direction is within max(delta, theta_e) of the estimate."""
    left = jnp.maximum(delta, push_angle + theta_e)
    right = jnp.maximum(delta, theta_e - push_angle)
    return band(contact, normal_est, left, d_e, right)


def rule_lines(b: Band, sense) -> tuple[Line, Line]:
    """The two lines whose half-planes on the `sense` side (+1 left, -1 right) make up what a
    rotation of that sense keeps: d_l and d_r through the contact, shifted d_e away from the kept
    side (the most generous base point of the disk). For each direction u of the family, "left
    of some line along u" is "left of u's line shifted d_e right"; over the directions in
    between, the left distance |v| sin(angle) of a point is largest at an end of the span
    unless it is positive anyway (span < 180 deg), so the two end lines suffice."""
    shift = -sense * b.d_e
    return (
        Line(b.contact + shift * left_normal(b.d_left), b.d_left),
        Line(b.contact + shift * left_normal(b.d_right), b.d_right),
    )


def observed_sense(dtheta: jax.Array, theta_pt: float) -> jax.Array:
    """+1 / -1 for a rotation beyond theta_PT (rad), 0 for a pure translation. int32."""
    return jnp.where(jnp.abs(dtheta) <= theta_pt, TRANSLATION, jnp.sign(dtheta)).astype(jnp.int32)


def _left_distances(b: Band, c: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distances (m, positive on the left) of c from the lines along d_l and d_r through
    the contact."""
    return moment(b.contact, b.d_left, c), moment(b.contact, b.d_right, c)


def keeps_point(b: Band, sense: jax.Array, c: jax.Array) -> jax.Array:
    """Whether the exact rule for the moment's sign keeps point c: some line of the family has c
    on its left (sense +1: a counter-clockwise rotation), on its right (-1), or through it (0, a
    zero moment: both, a bow tie through the contact open ahead and behind; by continuity a
    point with lines on either side has one through it)."""
    m_left, m_right = _left_distances(b, c)
    ccw = jnp.maximum(m_left, m_right) >= -b.d_e
    cw = jnp.minimum(m_left, m_right) <= b.d_e
    return jnp.where(sense == CCW, ccw, jnp.where(sense == CW, cw, ccw & cw))


def observation_keeps_point(b: Band, observed: jax.Array, c: jax.Array) -> jax.Array:
    """Whether the update after an observed sense keeps c. An observed translation
    (|dtheta| <= theta_PT, sense 0) is undecided and cuts nothing: a small moment arm also turns
    the body little, by an amount that depends on the unknown support pressure, so it is not
    the zero moment of `keeps_point`."""
    return (observed == TRANSLATION) | keeps_point(b, observed, c)


# ---------------------------------------------------------------------------------------------
# The same rules on raster regions (conservative: the exact kept set lies inside the raster)


def _sense_keep(grid: RegionGrid, b: Band, sense) -> Region:
    """The raster of what a rotation of `sense` (+1 or -1) keeps: the union of two half-planes,
    conservative because each half-plane's raster is."""
    first, second = rule_lines(b, sense)
    return region.union(
        region.half_plane(grid, first.point, first.direction, sense),
        region.half_plane(grid, second.point, second.direction, sense),
    )


def update_region(grid: RegionGrid, a_com: Region, b: Band, sense: jax.Array) -> Region:
    """A_CoM after a push whose moment has this sign (the rule of `keeps_point`). The zero
    moment's bow tie is the intersection of the two senses' rasters; it is still conservative,
    because the two exact sets cover the plane, so a cell meeting both meets their intersection."""
    ccw = _sense_keep(grid, b, 1.0)
    cw = _sense_keep(grid, b, -1.0)
    keep = jnp.where(sense == CCW, ccw.bits, jnp.where(sense == CW, cw.bits, ccw.bits & cw.bits))
    return region.intersect(a_com, Region(keep))


def update_from_observation(
    grid: RegionGrid, a_com: Region, b: Band, observed: jax.Array
) -> Region:
    """A_CoM after a push with this observed sense (`observation_keeps_point`'s rule: an
    observed translation cuts nothing)."""
    updated = update_region(grid, a_com, b, observed)
    return Region(jnp.where(observed == TRANSLATION, a_com.bits, updated.bits))


def split_areas(grid: RegionGrid, a_com: Region, prefix: jax.Array, b: Band) -> jax.Array:
    """(3,) m^2: the parts of A_CoM that a clockwise observation cuts away (A_l, left of the
    family), that no rotation cuts, and that a counter-clockwise one cuts away (A_r), counted on
    the same half-plane rasters that `update_region` writes, so what is scored is what is cut.
    prefix: A_CoM's `region.word_prefix`, shared by all candidates of a round."""
    total = prefix[:, -1].sum().astype(jnp.float32) * grid.h**2

    def kept(sense):
        first, second = rule_lines(b, sense)
        return region.area_in_either_half_plane(
            grid, a_com, prefix, first.point, first.direction, second.point, second.direction, sense
        )

    cut_by_cw = total - kept(-1.0)
    cut_by_ccw = total - kept(1.0)
    return jnp.stack([cut_by_cw, total - cut_by_cw - cut_by_ccw, cut_by_ccw])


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
