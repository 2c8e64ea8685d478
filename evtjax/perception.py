"""Perception: a synthetic overhead camera → object mask → contour → contact normals with the
error bounds of Eq. 1 (Sec. III-B, VI-A-1), returned as `Contacts` in the object frame O.

The pipeline, host side (numpy, shapely, OpenCV) except the Eq. 1 solver, which is jitted:

    render_mask      the object's outline at a pose and scale, with optional segmentation noise
                     (blur + threshold, boundary jitter) standing in for the CascadePSP refinement
    extract_contour  all outer-boundary pixels (OpenCV, CHAIN_APPROX_NONE), counter-clockwise
    analyse_contour  turning angles; sharp points and their neighbours removed; the local sense
                     (convex or concave) of every window; covariance normals from k pixels
    normal_bounds    Eq. 1 for all windows at once (jit, vmap): box-corner searches and a line
                     through all boxes as starts, refined by projected gradient (optax)
    contacts_from_mask / perceive
                     the bisector ñ of ñ_l and ñ_r and δ, converted to O, with edge ids; all
                     kept contour pixels, or m evenly spaced ones (static shape)

Frames. The image frame (u right, v down, pixel centres at integers) and the right-handed pixel
frame q = (u, -v) never leave this module; `Camera` holds the one transform between q and O.
Since q → O is a rotation and a scale, "counter-clockwise" means the same in q and in O, so the
solver works in q, where the ±0.5 px boxes of Eq. 1 are axis-aligned. (Eq. 1 is written in the
image frame, where y points down and a literal port would swap left and right.)
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import optax
import shapely

from evtjax import geometry
from evtjax.errors import EvtjaxError, input_error
from evtjax.objects import ObjectSpec
from evtjax.types import Contacts, NormalBounds

DEFAULT_PX_PER_M = 2000.0  # 2 px/mm: an overhead camera over a table-top scene
# Windows are solved in padded chunks of these sizes (the smallest that holds them all, else
# the largest, repeated), so each k compiles the solver at most twice.
SOLVER_CHUNKS = (64, 256)
# A perturbed window counts as satisfying the convexity constraint within this many pixels.
FEASIBLE_TOL_PX = 1e-3
# fillPoly takes vertices as fixed-point numbers with this many fractional bits.
_FILL_SHIFT = 8


# ---------------------------------------------------------------------------------------------
# Camera and noise


@dataclasses.dataclass(frozen=True)
class Camera:
    """An overhead camera looking straight down at the object.

    The object's pose in the camera: rotated by `theta` (rad, counter-clockwise in O as seen from
    above), its origin at pixel `origin_px` = (u0, v0) (sub-pixel). Scale `px_per_m`.
    Image size `shape` = (rows, cols). The right-handed pixel frame is q = (u, -v), and
    q = px_per_m R(theta) p + (u0, -v0) for a point p in O.
    """

    px_per_m: float
    theta: float
    origin_px: tuple[float, float]
    shape: tuple[int, int]

    @staticmethod
    def fit(
        spec: ObjectSpec,
        px_per_m: float = DEFAULT_PX_PER_M,
        theta: float = 0.0,
        offset_px: tuple[float, float] = (0.0, 0.0),
        margin_px: int = 16,
    ) -> Camera:
        """A camera whose image holds `spec` at pose (theta, sub-pixel offset) with a margin."""
        if not (math.isfinite(px_per_m) and px_per_m > 0):
            raise input_error("camera", "px_per_m", "a positive scale", px_per_m)
        c, s = math.cos(theta), math.sin(theta)
        rotated = spec.outline @ np.array([[c, s], [-s, c]]) * px_per_m  # rows R(theta) p
        lo, hi = rotated.min(axis=0), rotated.max(axis=0)
        cols = int(math.ceil(hi[0] - lo[0])) + 2 * margin_px + 2
        rows = int(math.ceil(hi[1] - lo[1])) + 2 * margin_px + 2
        u0 = margin_px - math.floor(lo[0]) + offset_px[0]
        v0 = margin_px + math.ceil(hi[1]) + offset_px[1]  # v grows downwards, so the top is max y
        return Camera(float(px_per_m), float(theta), (float(u0), float(v0)), (rows, cols))

    def _rotation(self) -> np.ndarray:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return np.array([[c, -s], [s, c]])

    def object_to_q(self, p: np.ndarray) -> np.ndarray:
        """(N, 2) m in O → (N, 2) px in the right-handed pixel frame."""
        u0, v0 = self.origin_px
        return self.px_per_m * p @ self._rotation().T + np.array([u0, -v0])

    def q_to_object(self, q: np.ndarray) -> np.ndarray:
        """(N, 2) px in the right-handed pixel frame → (N, 2) m in O."""
        u0, v0 = self.origin_px
        return (q - np.array([u0, -v0])) @ self._rotation() / self.px_per_m

    def q_direction_to_object(self, d: np.ndarray) -> np.ndarray:
        """(N, 2) directions in q → (N, 2) in O (a pure rotation: senses are kept)."""
        return d @ self._rotation()

    @staticmethod
    def image_to_q(uv: np.ndarray) -> np.ndarray:
        """(N, 2) image pixels (u right, v down) → right-handed pixel frame (y up)."""
        return uv * np.array([1.0, -1.0])

    def object_to_image(self, p: np.ndarray) -> np.ndarray:
        """(N, 2) m in O → (N, 2) image pixels (u, v)."""
        return self.image_to_q(self.object_to_q(p))  # the flip is its own inverse


@dataclasses.dataclass(frozen=True)
class SegmentationNoise:
    """Segmentation noise standing in for the CascadePSP refinement of the paper.

    jitter_px: std of a smooth random displacement of the boundary along its normal, px.
    jitter_corr_px: correlation length of that displacement (std of its Gaussian filter), px.
    blur_px: std of the Gaussian blur applied to the soft mask before thresholding at 0.5, px;
        it leaves straight edges in place and rounds corners, as a refinement network does.
    """

    jitter_px: float = 0.0
    jitter_corr_px: float = 3.0
    blur_px: float = 0.0

    def __post_init__(self):
        for name in ("jitter_px", "blur_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise input_error("segmentation noise", name, "a non-negative number", value)
        if not (math.isfinite(self.jitter_corr_px) and self.jitter_corr_px > 0):
            raise input_error(
                "segmentation noise", "jitter_corr_px", "a positive number", self.jitter_corr_px
            )

    @property
    def none(self) -> bool:
        return self.jitter_px == 0 and self.blur_px == 0


@dataclasses.dataclass(frozen=True)
class PerceptionParams:
    """Settings of the contour analysis and of Eq. 1 (the paper's values as defaults).

    k: odd window size for the covariance normal and Eq. 1.
    sharp_angle: rad, a contour point is sharp when the turning angle between the chords to its
        (k - 1)/2-th neighbours on either side exceeds this.
    sharp_neighbours: contour points removed on each side of a sharp point.
    box_px: each window pixel may move within ±box_px in x and y (Eq. 1: sub-pixel accuracy).
    sense_chord: contour steps of the chords whose turning angle decides a window's sense.
    solver_steps: projected-gradient steps per refined start.
    solver_refine: how many of the best starts the gradient refines.
    corner_moves: best-improvement moves of each box-corner search.
    """

    k: int = 7
    sharp_angle: float = math.radians(30.0)
    sharp_neighbours: int = 10
    box_px: float = 0.5
    sense_chord: int = 14
    solver_steps: int = 150
    solver_refine: int = 2
    corner_moves: int = 4

    def __post_init__(self):
        if not (isinstance(self.k, int) and self.k >= 3 and self.k % 2 == 1):
            raise input_error("perception", "k", "an odd window size of at least 3", self.k)
        if not 0 < self.sharp_angle < math.pi:
            raise input_error(
                "perception", "sharp_angle", "an angle in (0, pi) rad", self.sharp_angle
            )
        counts = (self.sense_chord, self.solver_steps, self.solver_refine, self.corner_moves)
        if self.sharp_neighbours < 0 or min(counts) < 1:
            raise input_error(
                "perception",
                "sharp_neighbours, sense_chord, solver_*",
                "neighbours >= 0 and positive chord, steps, refine, moves",
            )
        if not self.box_px > 0:
            raise input_error("perception", "box_px", "a positive half-width", self.box_px)


# ---------------------------------------------------------------------------------------------
# Mask


def render_mask(
    spec: ObjectSpec,
    camera: Camera,
    key: jax.Array | None = None,
    noise: SegmentationNoise = SegmentationNoise(),
) -> np.ndarray:
    """(rows, cols) uint8 mask, 1 where a pixel centre lies inside the object.

    Without noise the inside test at pixel centres is exact (shapely). With noise, the signed
    distance d (px, inside positive) to the outline is displaced by a smooth random field,
    turned into a one-pixel soft ramp clip(0.5 + d, 0, 1), blurred, and thresholded at 0.5.
    `key` draws the jitter field; it may be None only without jitter.
    """
    rows, cols = camera.shape
    uv = camera.object_to_image(spec.outline)
    mask = np.zeros((rows, cols), np.uint8)
    cv2.fillPoly(
        mask,
        [np.round(uv * (1 << _FILL_SHIFT)).astype(np.int32)],
        1,
        lineType=cv2.LINE_8,
        shift=_FILL_SHIFT,
    )
    # fillPoly is within a pixel of the truth; redo the pixels near its boundary exactly.
    radius = 2 + int(math.ceil(4 * noise.jitter_px + 3 * noise.blur_px))
    square = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    band = cv2.dilate(mask, square) > cv2.erode(mask, square)
    v, u = np.nonzero(band)
    polygon = shapely.Polygon(uv)
    inside = shapely.contains_xy(polygon, u.astype(float), v.astype(float))
    if noise.none:
        mask[v, u] = inside
        return mask

    points = shapely.points(np.stack([u, v], axis=1).astype(float))
    distance = shapely.distance(polygon.exterior, points)
    sdf = np.where(mask > 0, float(radius), -float(radius)).astype(np.float32)
    sdf[v, u] = np.where(inside, distance, -distance)
    if noise.jitter_px > 0:
        if key is None:
            raise EvtjaxError("render_mask: segmentation noise with jitter needs a PRNG key")
        # The key seeds numpy's generator: a jax draw of the image's shape would compile anew
        # for every image size.
        seed = np.asarray(jax.random.bits(key, (4,), jnp.uint32))
        white = np.random.default_rng(seed).standard_normal((rows, cols), np.float32)
        sigma = noise.jitter_corr_px
        field = cv2.GaussianBlur(white, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        kernel = cv2.getGaussianKernel(2 * int(math.ceil(4 * sigma)) + 1, sigma)
        # The 2-D kernel is separable, so the filtered white noise has std sum(k1**2).
        sdf = sdf + noise.jitter_px * field / float(np.sum(kernel**2))
    soft = np.clip(0.5 + sdf, 0.0, 1.0)
    if noise.blur_px > 0:
        soft = cv2.GaussianBlur(soft, (0, 0), noise.blur_px, borderType=cv2.BORDER_REPLICATE)
    return (soft > 0.5).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# Contour


def extract_contour(mask: np.ndarray) -> np.ndarray:
    """(N, 2) px, every pixel of the largest outer contour in the right-handed pixel frame,
    counter-clockwise (so the object lies to the left of the direction of travel)."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise EvtjaxError("perception: the mask is empty; expected the object in the image")
    largest = max(contours, key=cv2.contourArea)
    q = Camera.image_to_q(largest[:, 0, :].astype(float))
    if geometry.signed_area(q) < 0:
        q = q[::-1].copy()
    return q


def _cyclic_dilate(flags: np.ndarray, width: int) -> np.ndarray:
    """(N,) bool: True where a True lies within `width` steps along a closed contour."""
    if width == 0:
        return flags.copy()
    n = len(flags)
    padded = np.concatenate([flags[-width:], flags, flags[:width]]) if n > width else flags
    hits = np.convolve(padded.astype(int), np.ones(2 * width + 1, int), mode="same")
    return (hits[width : width + n] if n > width else hits) > 0


def windows(q: np.ndarray, k: int) -> np.ndarray:
    """(N, k, 2) px, the k consecutive contour pixels centred on each pixel, minus the centre."""
    h = (k - 1) // 2
    index = (np.arange(len(q))[:, None] + np.arange(-h, h + 1)[None, :]) % len(q)
    return q[index] - q[:, None, :]


def covariance_normals(w: np.ndarray) -> np.ndarray:
    """(N, 2) unit inward normals of windows w (N, k, 2): the eigenvector of the smallest
    eigenvalue of the window's covariance [41], turned to the left of the contour's travel."""
    centred = w - w.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / w.shape[1]
    _, vectors = np.linalg.eigh(cov)
    n = vectors[:, :, 0]
    travel = w[:, -1] - w[:, 0]
    left = np.stack([-travel[:, 1], travel[:, 0]], axis=1)
    return n * np.where(np.sum(n * left, axis=1) < 0, -1.0, 1.0)[:, None]


@dataclasses.dataclass(frozen=True)
class ContourAnalysis:
    """Host-side results for one contour of N pixels (right-handed pixel frame).

    q: (N, 2) px. turning: (N,) rad over chords of (k - 1)/2 steps. sharp: (N,) bool.
    sense: (N,) int, +1 convex, -1 concave, 0 neither (an inflection inside the window).
    keep: (N,) bool, neither sharp nor near a sharp point, and of known sense.
    normal: (N, 2) unit covariance normals (inward).
    """

    q: np.ndarray
    turning: np.ndarray
    sharp: np.ndarray
    sense: np.ndarray
    keep: np.ndarray
    normal: np.ndarray


def analyse_contour(
    q: np.ndarray, params: PerceptionParams = PerceptionParams()
) -> ContourAnalysis:
    """Sharp-point removal (Sec. VI-A-1) and the local sense that the convexity constraint of
    Eq. 1 keeps.

    The sense comes from the turning angle over longer chords (`sense_chord` steps), since over
    k pixels a digital straight edge turns by up to about 2 atan(1/(k-1)) either way. Below that
    pixel-noise floor a window is straight: a straight chain satisfies both senses' constraints,
    so it is given the convex one. A window is "neither" when the sense turns clearly one way at
    its start and the other way at its end; those points are excluded.
    """
    k, h = params.k, (params.k - 1) // 2
    if len(q) < 2 * (params.sharp_neighbours + k):
        raise EvtjaxError(
            f"perception: the contour has {len(q)} pixels; expected at least "
            f"{2 * (params.sharp_neighbours + k)} (raise px_per_m)"
        )
    turning = geometry.turning_angles(q, h)
    sharp = np.abs(turning) > params.sharp_angle
    near_sharp = _cyclic_dilate(sharp, params.sharp_neighbours)

    chord = min(params.sense_chord, len(q) // 4)
    wide = geometry.turning_angles(q, chord)
    floor = 2 * math.atan(1 / (2 * chord))  # a digital straight edge's turning noise
    sense = np.where(wide < -floor, -1, 1)
    start, end = np.roll(wide, h), np.roll(wide, -h)
    inflection = ((start > floor) & (end < -floor)) | ((start < -floor) & (end > floor))
    sense = np.where(inflection, 0, sense)

    keep = ~near_sharp & (sense != 0)
    normal = covariance_normals(windows(q, k))
    return ContourAnalysis(q, turning, sharp, sense, keep, normal)


# ---------------------------------------------------------------------------------------------
# Eq. 1


def _major_axis_angle(v: jax.Array, t: jax.Array, n: jax.Array) -> jax.Array:
    """Signed angle (rad, CCW) from t to the major axis of the covariance Q_v of points v (k, 2);
    the normal (eigenvector of the smaller eigenvalue) turns by the same angle."""
    c = v - v.mean(axis=0)
    a, b = c @ t, c @ n
    return 0.5 * jnp.arctan2(2 * jnp.mean(a * b), jnp.mean(a * a) - jnp.mean(b * b))


def _convexity_violation(v: jax.Array, n: jax.Array, sense: jax.Array) -> jax.Array:
    """(k - 2,) px: how far each inner pixel breaks p_v^j ≤ (≥) ½(p_v^{j-1} + p_v^{j+1}),
    measured along the window's inward normal n (convex: the midpoint lies inward)."""
    g = ((v[:-2] + v[2:]) / 2 - v[1:-1]) @ n
    return jax.nn.relu(-sense * g)


def _score(v, t, n, sense, direction):
    """What the solver maximises: direction * psi where the constraint holds, and below any
    feasible value (by the total violation) where it does not."""
    violation = _convexity_violation(v, n, sense)
    return jnp.where(
        jnp.max(violation) <= FEASIBLE_TOL_PX,
        direction * _major_axis_angle(v, t, n),
        -10.0 - jnp.sum(violation),
    )


def _corner_search(w, t, n, sense, direction, box, e0, moves: int):
    """(k, 2) px: box corners for the pixels, improved by best-improvement moves that put a run
    of consecutive pixels j0..j1 on one corner. Maximal rotations of Eq. 1 tend to sit at box
    corners, in runs (a run keeps the bends of the pixels inside it), which a gradient path
    through the interior of the box reaches slowly."""
    k = w.shape[0]
    corners = box * jnp.array([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])
    runs = [(j0, j1) for j0 in range(k) for j1 in range(j0, k)]
    index = np.arange(k)
    in_run = np.array([(index >= j0) & (index <= j1) for j0, j1 in runs])  # (R, k)
    in_run = jnp.asarray(np.repeat(in_run, 4, axis=0))  # (4R, k), each run with each corner
    corner_of = jnp.tile(corners, (len(runs), 1))  # (4R, 2)
    score = jax.vmap(lambda e: _score(w + e, t, n, sense, direction))

    def move(e, _):
        trials = jnp.where(in_run[:, :, None], corner_of[:, None, :], e[None])
        scores = score(trials)
        better = jnp.max(scores) > _score(w + e, t, n, sense, direction)
        return jnp.where(better, trials[jnp.argmax(scores)], e), None

    e, _ = jax.lax.scan(move, e0, None, length=moves)
    return e


def _stabbing_line(w, t, n, direction, box):
    """(k, 2) px offsets that put every pixel on one straight line through all the boxes, the
    line turned as far as possible in `direction` from the tangent t. A straight chain meets the
    convexity constraint either way, so this is a feasible start, and its covariance axis is the
    line itself. The line's angle is found on a grid, then on a finer one around the best."""

    def stabs(angle):
        m = geometry.rotate(n, angle)
        proj = w @ m
        return jnp.max(proj) - jnp.min(proj) <= 2 * box * jnp.sum(jnp.abs(m))

    def furthest(grid):
        ok = jax.vmap(stabs)(grid)
        return jnp.where(jnp.any(ok), jnp.max(jnp.where(ok, direction * grid, -jnp.inf)), 0.0)

    coarse = furthest(jnp.linspace(-math.pi / 4, math.pi / 4, 181))
    angle = direction * furthest(direction * (coarse + jnp.linspace(0.0, math.pi / 360, 26)))
    m, d = geometry.rotate(n, angle), geometry.rotate(t, angle)
    proj = w @ m
    offset = (jnp.max(proj) + jnp.min(proj)) / 2  # the middle of the lines of this direction
    # Each pixel goes to the point of the line nearest to it that is still inside its box.
    s0 = w @ d
    safe_d = jnp.where(jnp.abs(d) < 1e-9, 1e-9, d)
    a = (w - box - offset * m) / safe_d
    b = (w + box - offset * m) / safe_d
    lo = jnp.max(jnp.minimum(a, b), axis=1)
    hi = jnp.min(jnp.maximum(a, b), axis=1)
    s = jnp.clip(s0, lo, jnp.maximum(lo, hi))
    return jnp.clip(offset * m + s[:, None] * d - w, -box, box)


def _starts(
    w, t, n, sense, direction, box: float, key: jax.Array, moves: int, n_random: int = 1
) -> jax.Array:
    """(S, k, 2) px offsets to start from: none; the covariance line; the furthest-turned line
    through all boxes; and corner searches from the tilting corners (pixels ahead of the centre
    moved to the side the normal should turn to, those behind to the other, optionally pulled
    towards the centre, which lowers the spread along the tangent), from the whole window on
    one corner, and from `n_random` random corners."""
    k = w.shape[0]
    centre = w.mean(axis=0)
    projected = centre + ((w - centre) @ t)[:, None] * t
    lines = [
        jnp.zeros_like(w),
        jnp.clip(projected - w, -box, box),
        _stabbing_line(w, t, n, direction, box),
    ]
    ahead = jnp.sign((w - centre) @ t)[:, None]
    tilting = [box * jnp.sign(ahead * (direction * n - pull * t) + 1e-6) for pull in (0.0, 1.0)]
    # A common shift changes neither the angle nor the bends, so one shifted copy of the
    # window per pair of opposite corners is enough.
    same = [jnp.broadcast_to(box * jnp.array(c), (k, 2)) for c in ((1.0, 1.0), (1.0, -1.0))]
    random = box * jnp.sign(jax.random.uniform(key, (n_random, k, 2), minval=-1.0, maxval=1.0))
    corner_starts = jnp.concatenate([jnp.stack(tilting + same), random])
    searched = jax.vmap(lambda e: _corner_search(w, t, n, sense, direction, box, e, moves))(
        corner_starts
    )
    return jnp.concatenate([jnp.stack(lines), searched])


def _solve_window(w, n, sense, key, direction, box: float, steps: int, refine: int, moves: int):
    """Eq. 1 for one window w (k, 2) px: the perturbed pixels within ±box that turn the normal
    furthest in `direction` (+1 counter-clockwise, -1 clockwise) under the convexity constraint.

    Projected gradient (adam, the box kept by projection, the convexity constraint as a penalty
    whose weight grows over the steps) from the `refine` best starts; the answer is the best
    feasible point among the starts and the end points, else the least infeasible one.
    Returns (psi, offsets (k, 2), violation).
    """
    t = jnp.array([n[1], -n[0]])
    schedule = optax.cosine_decay_schedule(0.05 * box, steps, alpha=0.01)
    optimiser = optax.adam(schedule)
    weights = jnp.geomspace(1e1, 1e5, steps)

    def loss(e, weight):
        v = w + e
        violation = _convexity_violation(v, n, sense)
        return -direction * _major_axis_angle(v, t, n) + weight * jnp.sum(violation**2)

    def run(e0):
        def step(carry, weight):
            e, state = carry
            grad = jax.grad(loss)(e, weight)
            updates, state = optimiser.update(grad, state, e)
            e = jnp.clip(optax.apply_updates(e, updates), -box, box)  # projection onto the box
            return (e, state), None

        (e, _), _ = jax.lax.scan(step, (e0, optimiser.init(e0)), weights)
        return e

    score = jax.vmap(lambda e: _score(w + e, t, n, sense, direction))
    starts = _starts(w, t, n, sense, direction, box, key, moves)
    _, best = jax.lax.top_k(score(starts), refine)
    candidates = jnp.concatenate([starts, jax.vmap(run)(starts[best])])
    e = candidates[jnp.argmax(score(candidates))]
    v = w + e
    return _major_axis_angle(v, t, n), e, jnp.max(_convexity_violation(v, n, sense))


@partial(jax.jit, static_argnames=("box", "steps", "refine", "moves"))
def _normal_bounds_chunk(
    w, n, sense, key, box: float, steps: int, refine: int, moves: int
) -> NormalBounds:
    keys = jax.random.split(key, (2, w.shape[0]))
    solve = partial(_solve_window, box=box, steps=steps, refine=refine, moves=moves)
    # Left (+1) and right (-1) in one batch: one compiled program serves both.
    both = jax.vmap(jax.vmap(solve, in_axes=(0, 0, 0, 0, None)), in_axes=(None, None, None, 0, 0))
    psi, e, violation = both(w, n, sense, keys, jnp.array([1.0, -1.0]))
    feasible = jnp.all(violation <= FEASIBLE_TOL_PX, axis=0) & (psi[0] >= psi[1])
    return NormalBounds(psi[0], psi[1], w + e[0], w + e[1], feasible)


def normal_bounds(
    w: np.ndarray,
    n: np.ndarray,
    sense: np.ndarray,
    key: jax.Array,
    params: PerceptionParams = PerceptionParams(),
) -> NormalBounds:
    """Eq. 1 for P windows at once: the left and right limits of the normal of each window.

    w: (P, k, 2) px window pixels relative to the centre pixel, right-handed pixel frame.
    n: (P, 2) unit inward covariance normals. sense: (P,) +1 convex, -1 concave.
    key: the random starts. Windows go through the jitted solver in padded chunks of one of
    SOLVER_CHUNKS, so a new contour length never recompiles.
    """
    count = len(w)
    chunk = next((c for c in SOLVER_CHUNKS if count <= c), SOLVER_CHUNKS[-1])
    pad = -count % chunk
    w_p = np.concatenate([w, np.repeat(w[:1], pad, axis=0)]).astype(np.float32)
    n_p = np.concatenate([n, np.repeat(n[:1], pad, axis=0)]).astype(np.float32)
    s_p = np.concatenate([sense, np.ones(pad)]).astype(np.float32)
    settings = dict(
        box=float(params.box_px),
        steps=params.solver_steps,
        refine=params.solver_refine,
        moves=params.corner_moves,
    )
    chunks = []
    for i, key_chunk in zip(
        range(0, len(w_p), chunk), jax.random.split(key, len(w_p) // chunk), strict=True
    ):
        part = slice(i, i + chunk)
        chunks.append(_normal_bounds_chunk(w_p[part], n_p[part], s_p[part], key_chunk, **settings))
    return jax.tree.map(lambda *xs: np.concatenate(xs)[:count], *chunks)


# ---------------------------------------------------------------------------------------------
# Contacts


def nearest_edge(spec: ObjectSpec, p: np.ndarray) -> np.ndarray:
    """(M,) int32, the ObjectSpec edge whose outline segment is nearest each point p (M, 2) m."""
    best = np.empty(len(p), np.int64)
    for i in range(0, len(p), 2048):  # bounds the (chunk, V, 2) temporaries
        best[i : i + 2048], _, _ = geometry.nearest_segment(spec.outline, p[i : i + 2048])
    return spec.segment_edge[best].astype(np.int32)


def evenly_spaced(q: np.ndarray, candidates: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of m candidates evenly spaced by arc length along a closed polyline.

    q: (N, 2) points in order. candidates: (N,) bool, the points that may be picked. Each of m
    targets, spaced L/m apart along the polyline, takes the candidate nearest it in arc length.
    Returns (index (m,) in polyline order, first (m,) bool: False where a target picked the same
    point as the one before it, which happens when fewer candidates than m lie in a stretch).
    """
    pool = np.flatnonzero(candidates)
    if len(pool) == 0:
        raise EvtjaxError("perception: no contact candidates left on the contour")
    contour = geometry.Outline(q)
    s_all, length = contour.starts, contour.perimeter
    s = s_all[pool]
    targets = s[0] + np.arange(m) * length / m
    gap = np.abs(((s[None, :] - targets[:, None]) + length / 2) % length - length / 2)
    pick = np.argmin(gap, axis=1)
    pick = np.sort(pick)  # keep contour order when a target wraps past the end
    first = np.concatenate([[True], pick[1:] != pick[:-1]])
    return pool[pick], first


def contacts_from_mask(
    mask: np.ndarray,
    camera: Camera,
    spec: ObjectSpec,
    key: jax.Array,
    params: PerceptionParams = PerceptionParams(),
    m: int | None = None,
) -> Contacts:
    """Contact candidates on the mask's contour with their Eq. 1 bounds, in O.

    m None: every kept contour pixel (variable length, contour order). m given: m kept pixels
    evenly spaced along the contour (static shape for later stages), picked before solving.
    A row is valid when both Eq. 1 problems ended feasible (and, with m, it is not a repeat).
    Each point is the contour pixel centre moved half a pixel's reach outwards: the pixels of an
    8-connected inner border lie between 0 and |n|_inf px inside a straight edge.
    `spec` only names the edges (edge ids); the geometry comes from the mask alone.
    """
    analysis = analyse_contour(extract_contour(mask), params)
    if m is None:
        rows = np.flatnonzero(analysis.keep)
        first = np.ones(len(rows), bool)
    else:
        rows, first = evenly_spaced(analysis.q, analysis.keep, m)
    w = windows(analysis.q, params.k)[rows]
    n0 = analysis.normal[rows]
    bounds = normal_bounds(w, n0, analysis.sense[rows], key, params)
    valid = np.asarray(bounds.feasible) & first
    # Invalid rows keep finite values (no rotation) so that later stages can mask them out.
    psi_l = np.where(valid, np.asarray(bounds.psi_l), 0.0)
    psi_r = np.where(valid, np.asarray(bounds.psi_r), 0.0)

    n_l = camera.q_direction_to_object(geometry.rotate(n0, psi_l))
    n_r = camera.q_direction_to_object(geometry.rotate(n0, psi_r))
    n = camera.q_direction_to_object(geometry.rotate(n0, (psi_l + psi_r) / 2))  # the bisector
    reach = 0.5 * np.max(np.abs(n0), axis=1, keepdims=True)
    p = camera.q_to_object(analysis.q[rows] - reach * n0)
    return Contacts(
        p=jnp.asarray(p, jnp.float32),
        n=jnp.asarray(n, jnp.float32),
        n_l=jnp.asarray(n_l, jnp.float32),
        n_r=jnp.asarray(n_r, jnp.float32),
        delta=jnp.asarray((psi_l - psi_r) / 2, jnp.float32),
        edge_id=jnp.asarray(nearest_edge(spec, p)),
        valid=jnp.asarray(valid),
    )


def perceive(
    spec: ObjectSpec,
    camera: Camera,
    key: jax.Array,
    noise: SegmentationNoise = SegmentationNoise(),
    params: PerceptionParams = PerceptionParams(),
    m: int | None = None,
) -> Contacts:
    """The whole stage: render the object, find its contour, and return contact candidates with
    their Eq. 1 bounds in O: every kept contour pixel (m None) or m evenly spaced ones."""
    key_noise, key_starts = jax.random.split(key)
    mask = render_mask(spec, camera, key_noise, noise)
    return contacts_from_mask(mask, camera, spec, key_starts, params, m)


def select_contacts(contacts: Contacts, m: int = 64) -> Contacts:
    """m of the valid candidates, evenly spaced by arc length along the contour (contour order
    kept), so later stages see static shapes. A target that picks the same point as the one
    before it gives a row that is not valid."""
    index, first = evenly_spaced(np.asarray(contacts.p), np.asarray(contacts.valid), m)
    taken = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[index]), contacts)
    return dataclasses.replace(taken, valid=jnp.asarray(first))
