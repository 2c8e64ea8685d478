"""Pytree types shared by the stages. Frozen dataclasses registered with JAX; array fields are
`jax.Array`, static sizes are plain ints (meta fields). Shapes are given per field, without the
leading batch axes that vmap adds."""

from __future__ import annotations

import dataclasses

import jax

# --- region ----------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RegionGrid:
    """Static geometry of the N x N raster that holds a CoM region, in O.

    Cell (j, i) (row j = y index, column i = x index) is the closed square
    [x0 + i h, x0 + (i + 1) h] x [y0 + j h, y0 + (j + 1) h].
    origin: (2,) m, (x0, y0), the lower-left corner of cell (0, 0).
    h: () m, the side of a cell.
    n: cells per side, a multiple of 32 (static: a different n compiles anew).
    """

    origin: jax.Array
    h: jax.Array
    n: int = dataclasses.field(metadata=dict(static=True))

    @property
    def words(self) -> int:
        """uint32 words per row of a Region's bit mask."""
        return self.n // 32


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Region:
    """A CoM region A_CoM as a bit-packed conservative raster on a RegionGrid.

    bits: (N, N // 32) uint32; bit b of word k in row j is cell (j, 32 k + b), set when the
    region touches that cell's closed square. A 256 x 256 region is 8 KB.
    """

    bits: jax.Array


# --- perception ------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Contacts:
    """Contact candidates seen by the camera, in O, SI units (Sec. III-B, Eq. 1).

    p: (M, 2) m, contact points on the perceived outline.
    n: (M, 2) unit, the estimated inward contact normal ñ, the bisector of n_l and n_r.
    n_l: (M, 2) unit, ñ_l: ñ rotated counter-clockwise (in O) by delta.
    n_r: (M, 2) unit, ñ_r: ñ rotated clockwise by delta.
    delta: (M,) rad, half the angle between n_r and n_l.
    edge_id: (M,) int32, the ObjectSpec edge whose segment is nearest to p.
    valid: (M,) bool, False where Eq. 1 ended infeasible, and for repeats when fewer candidates
        exist than asked.
    """

    p: jax.Array
    n: jax.Array
    n_l: jax.Array
    n_r: jax.Array
    delta: jax.Array
    edge_id: jax.Array
    valid: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class NormalBounds:
    """Solutions of Eq. 1 for P contour windows of k pixels, in the right-handed pixel frame
    (image axes, y up), which perception keeps to itself.

    psi_l: (P,) rad, the largest counter-clockwise rotation of the window's normal.
    psi_r: (P,) rad, the largest clockwise rotation, as a signed angle (<= 0 when solved).
    v_l: (P, k, 2) px, the perturbed window pixels that give psi_l, relative to the centre pixel.
    v_r: (P, k, 2) px, the same for psi_r.
    feasible: (P,) bool, both problems ended inside the box and the convexity constraint.
    """

    psi_l: jax.Array
    psi_r: jax.Array
    v_l: jax.Array
    v_r: jax.Array
    feasible: jax.Array


# --- physics ---------------------------------------------------------------------------------
# The true quantities of a trial (what the simulation uses, never what an algorithm assumes), the
# pushes, and their outcomes. evtjax.sim.push takes and returns them with a leading batch axis (B,).


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PushParams:
    """True physical parameters of one trial, in O.

    com: (2,) m, the CoM in the support plane (becomes the slider's body ipos).
    com_height: () m, the CoM's height above the support plane.
    mass: () kg. inertia: (3, 3) kg m^2 about the CoM, axes of O.
    mu_p: () pusher-object friction coefficient (α = atan μ_p). mu_g: () object-ground.
    speed: () m/s, the finger's commanded speed (30-150 mm/s in the paper's setting).
    """

    com: jax.Array
    com_height: jax.Array
    mass: jax.Array
    inertia: jax.Array
    mu_p: jax.Array
    mu_g: jax.Array
    speed: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FingerPush:
    """One single-finger straight-line push, commanded in O from the canonical pose, with the
    execution errors actually applied.

    contact: (2,) m, the commanded contact point on the outline.
    direction: (2,) unit, the commanded push direction.
    distance: () m, finger travel after it reaches the contact (default 50 mm).
    contact_offset: () m, actual minus commanded contact, along the boundary (counter-clockwise
        positive; the d_e draw). direction_error: () rad, actual minus commanded direction
        (counter-clockwise positive; the θ_e draw).
    """

    contact: jax.Array
    direction: jax.Array
    distance: jax.Array
    contact_offset: jax.Array
    direction_error: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JawPush:
    """One parallel-jaw (two-finger) push for the modified ZMTEP.

    contacts: (2, 2) m, the two fingers' contact points in O.
    direction: (2,) unit, the common push direction n_d in O.
    distance: () m, travel of finger 0 after it reaches its contact.
    asynchrony: () m, how much later (in finger travel) finger 1 reaches its contact than finger
        0 (negative: earlier); the fingers are rigidly offset by this much along n_d.
    pose: (3,) [x m, y m, θ rad], the object's initial pose in the world (the canonical pose is
        zero; a plan's second push starts where the first left the object).
    """

    contacts: jax.Array
    direction: jax.Array
    distance: jax.Array
    asynchrony: jax.Array
    pose: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PushOutcome:
    """Outcome of a single-finger push (docs/physics.md "Outcome of a push"; thresholds in
    sim.config.OutcomeThresholds), read at the end of the rollout, after the finger has stopped.

    dtheta: () rad, the object's rotation (counter-clockwise positive, unwrapped).
    displacement: (2,) m, motion of the object-frame origin (in O at the start pose).
    initial_sense: () int32, sign of the rotation over the first 2 mm of finger travel after
        first contact; 0 when below 0.05 deg (or never touched).
    slid: () m, how far the contact point moved along the boundary from first to last contact,
        in O (counter-clockwise positive).
    touched: () bool, the finger touched the object. contact_lost: () bool, no contact for more
        than 5 mm of travel after first touch while the finger moved (or never touched).
    max_penetration: () m, deepest finger or ground penetration over the rollout.
    broken: () bool, NaN/inf in the state or penetration over 2 mm: count these, never drop them.
    at_rest: () bool, the object's speed at the end is below the rest threshold.
    contact: (2,) m, the actual contact point in O. direction: (2,) unit, the actual direction.
    finger_lag: () m, the finger's largest lag behind its commanded position along the line.
    finger_off_line: () m, its largest perpendicular distance from the commanded line.
    finger_contacts: () int32, the largest number of separate finger contacts at any one step
        (the MVT assumes one; a finger in a concave corner touches two walls).
    ground_contact_frac / finger_contact_frac: () float32, the fraction of the steps from the
        finger's first load to its stop in which the slider's ground contacts carry at least 1%
        of its weight, and the finger at least 1% of the push's mean finger normal force
        (sim.outcome.contact_fractions; 1 on the quasi-static engine, which holds both).
    The trajectory, kept only when sim.push.push is asked for n_frames = K > 0 (else None):
    poses: (K, 3) [x m, y m, θ rad] of the object frame in the world (= O at the start pose;
    θ unwrapped), the first the start pose, the last the final one. fingers: (K, 2) m, the
    finger centre. times: (K,) s since the start.
    """

    dtheta: jax.Array
    displacement: jax.Array
    initial_sense: jax.Array
    slid: jax.Array
    touched: jax.Array
    contact_lost: jax.Array
    max_penetration: jax.Array
    broken: jax.Array
    at_rest: jax.Array
    contact: jax.Array
    direction: jax.Array
    finger_lag: jax.Array
    finger_off_line: jax.Array
    finger_contacts: jax.Array
    ground_contact_frac: jax.Array
    finger_contact_frac: jax.Array
    poses: jax.Array | None = None
    fingers: jax.Array | None = None
    times: jax.Array | None = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JawOutcome:
    """Outcome of a parallel-jaw push, in the world frame.

    pose_start, pose_end: (3,) [x m, y m, θ rad] of the object frame (θ unwrapped).
    poses: (K, 3) the pose at K evenly spaced instants (the last is pose_end).
    travel: (K,) m, the pusher's travel along n_d at those instants (0 at the start).
    fingers: (K, 2, 2) m, the two finger centres at those instants. times: (K,) s, when they
        are (on the quasi-static engine, when the commanded motion has travelled that far).
    dtheta: () rad. displacement: (2,) m, world frame.
    touched: (2,) bool per finger. touch_travel: (2,) m, pusher travel at each finger's first
        contact (0 where never touched): their difference is the asynchrony that happened.
    max_penetration: () m. broken: () bool. at_rest: () bool.
    slid: (2,) m per finger, how far its contact point slid along the outline from its first
        touch to its last (signed arc length; a stable configuration sticks). contact_lost: (2,)
        bool per finger, it lost contact mid-push (sim.outcome.jaw_finger_tracks).
    """

    pose_start: jax.Array
    pose_end: jax.Array
    poses: jax.Array
    travel: jax.Array
    dtheta: jax.Array
    displacement: jax.Array
    touched: jax.Array
    touch_travel: jax.Array
    max_penetration: jax.Array
    broken: jax.Array
    at_rest: jax.Array
    slid: jax.Array
    contact_lost: jax.Array
    fingers: jax.Array
    times: jax.Array


# --- voting ----------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Line:
    """The line of a ray, in O. point: (2,) m; direction: (2,) unit. Left of it is the
    counter-clockwise side: the side where a force along the ray turns a CoM counter-clockwise."""

    point: jax.Array
    direction: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Band:
    """The family of lines that may decide a push's vote (C_p or +C_n of docs/theory.md "The CoM
    region"): a base point within d_e of `contact` and a direction swept counter-clockwise from
    d_right to d_left (less than 180 deg apart). The four lines of its update rules are the two
    edge directions through `contact`, each shifted d_e to either side (voting.rule_lines).

    contact: (2,) m, the commanded contact. d_left, d_right: (2,) unit. d_e: () m.
    """

    contact: jax.Array
    d_left: jax.Array
    d_right: jax.Array
    d_e: jax.Array


# --- translate -------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Configurations:
    """Two-edge-contact configurations of the modified ZMTEP (Sec. IV, Fig. 10), in O.

    contacts: (P, 2, 2) m, the two contact points p^i, p^j. normals: (P, 2, 2) unit, their
        estimated inward normals ñ^i, ñ^j. direction: (P, 2) unit, n_d, from the CoM-region
        centroid through R_ñ^i ∩ R_ñ^j, signed into the cone of the two normals.
    x_left, x_right: (P, 2) m, R_ñl^i ∩ R_ñl^j and R_ñr^i ∩ R_ñr^j; the CoM tolerance range is the
        strip between the lines through them along n_d.
    margin: (P,) m, the least distance from the CoM region to either strip line (negative when
        a line meets the region or the region lies outside the strip).
    width: (P,) m, the distance between the two finger centres (the jaw stroke it needs).
    delta: (P,) rad, the larger of the two normal bounds. spans: (P,) bool, both the left and the
        right limits positively span n_d. covers: (P,) bool, margin > 0. stable: (P,) bool, kept
        but for the stroke (the narrowest of them is what a wider jaw would need). kept: (P,)
        bool, both sufficient conditions hold, the pair fits the stroke, and both fingers press
        into their edges along n_d and reach them without hitting the object
        (zmtep.planner.plan_configurations).
    """

    contacts: jax.Array
    normals: jax.Array
    direction: jax.Array
    x_left: jax.Array
    x_right: jax.Array
    margin: jax.Array
    width: jax.Array
    delta: jax.Array
    spans: jax.Array
    covers: jax.Array
    stable: jax.Array
    kept: jax.Array


# --- replay ----------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RealPushes:
    """Real pushes of one object (evtjax.replay), each in the object frame O at its push start.

    tip_start: (2,) m, the tip centre at the start. gap: () m, its signed distance from the
        outline (positive outside; about the tip radius when the tip starts at contact).
    contact: (2,) m, the tip start projected onto the outline.
    normal: (2,) unit, the inward contact normal (the side's; at a corner, tip centre to vertex).
    corner: () bool, the contact lies within replay.CORNER_RADIUS_M of an outline vertex.
    direction: (2,) unit, the push direction. push_angle: () rad, the direction's angle from the
        normal (counter-clockwise positive). travel: () m, the tip's travel, start to end.
    speed: () m/s, the tip speed (measured median, or the file's nominal speed).
    dtheta: () rad, final minus initial yaw (counter-clockwise positive, unwrapped).
    displacement: (2,) m, motion of the origin of O, in O at the start.
    """

    tip_start: jax.Array
    gap: jax.Array
    contact: jax.Array
    normal: jax.Array
    corner: jax.Array
    direction: jax.Array
    push_angle: jax.Array
    travel: jax.Array
    speed: jax.Array
    dtheta: jax.Array
    displacement: jax.Array
