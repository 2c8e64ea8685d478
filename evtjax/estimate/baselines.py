"""The QP baselines for the CoM (Sec. VI-B QP-uniform, Sec. VI-D QP-EVT), after Lynch [14].

S hypothesis support points x_i are drawn uniformly inside the object's outline; non-negative
weights w (S,) summing to one stand for the normalised ground pressure, and the estimate is the
pressure centroid sum_i w_i x_i. Push k moved the object by a planar rigid motion about the
O origin at its start pose (dtheta_k, displacement d_k), so support point x_i moved by
u_ik = R(dtheta_k) x_i + d_k - x_i and its friction force points along f_ik = -u_ik / |u_ik|.
Quasi-statically the ground friction has no moment about the pusher contact p_k, so

    minimise  sum_k (sum_i w_i m_ik)^2,   m_ik = (x_i - p_k) x f_ik,   w >= 0,  sum_i w_i = 1,

the quadratic form of [14]'s linear programme that Sec. VI-B uses. QP-EVT adds the CoM region of
Algorithm 1 as linear inequalities on the weighted point: the region's convex hull as D
half-planes (its support function in D fixed directions), so every problem has the same rows and
a batch of trials is built as one vmapped call.

The problem matrices are built jit-compiled and vmapped over trials and push counts; each problem is
solved by Clarabel (an interior-point conic solver, through qpsolvers) on the host. Two terms make each problem well posed: a small Tikhonov term
on w (with few pushes the weights are not identifiable; the term picks the most uniform weights
among the optimal ones, so solvers agree and an uninformed estimate falls back to the support
points' mean), and a slack on the region rows with a quadratic penalty (a region may poke outside
the hull of the support points, which would make the hard-constrained problem infeasible).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry, region
from evtjax.errors import EvtjaxError
from evtjax.estimate.algorithm1 import EstimateRecord, PushFn
from evtjax.objects import ObjectSpec
from evtjax.types import Contacts, Region, RegionGrid

# A region row whose h is this (in units of the problem's length scale) never binds: it stands
# in for "no constraint" (empty region, padding) without the inf handling of the solver.
_FREE_ROW = 1e3


@dataclasses.dataclass(frozen=True)
class QPConfig:
    """How the QP baselines run (Sec. VI-B settings as defaults). SI units.

    n_support: hypothesis support points per trial (the paper: more than 20, after [14]).
    pushes: QP-uniform pushes per trial, at contacts evenly spaced around the perimeter.
    distance: m, each push's finger travel. d_e (m), theta_e (rad): execution errors are drawn
        uniformly within these bounds, as for Algorithm 1.
    min_motion: m, a push in which no support point moved this far carries no direction
        information and is left out of the QP.
    direction_eps: m, the unit friction direction is u / sqrt(|u|^2 + eps^2): a support point at
        the centre of rotation is in static friction and contributes no directed force.
    regularization: Tikhonov weight on w, relative to the normalised moment term (O(1)).
    hull_directions: D, rows of the region constraint in QP-EVT.
    slack_penalty: weight of the squared region violation (in units of the length scale).
    """

    n_support: int = 32
    pushes: int = 25
    distance: float = 0.05
    d_e: float = 2e-3
    theta_e: float = math.radians(3.0)
    min_motion: float = 1e-3
    direction_eps: float = 1e-4
    regularization: float = 1e-3
    hull_directions: int = 32
    slack_penalty: float = 1e3

    def __post_init__(self):
        if self.n_support < 3:
            raise EvtjaxError(f"n_support: expected at least 3, got {self.n_support}")
        if self.pushes < 1:
            raise EvtjaxError(f"pushes: expected at least 1, got {self.pushes}")
        if self.hull_directions < 3:
            raise EvtjaxError(f"hull_directions: expected at least 3, got {self.hull_directions}")


@dataclasses.dataclass(frozen=True)
class PushHistory:
    """The pushes of B trials (B, K, ...) numpy: contact, direction (commanded; (B, K, 2) m and
    unit), actual_contact, actual_direction, dtheta (B, K) rad, displacement (B, K, 2) m of the
    O origin, broken (B, K). The estimators' records extend it."""

    contact: np.ndarray
    direction: np.ndarray
    actual_contact: np.ndarray
    actual_direction: np.ndarray
    dtheta: np.ndarray
    displacement: np.ndarray
    broken: np.ndarray


@dataclasses.dataclass(frozen=True)
class QPRecord(PushHistory):
    """Per trial and push count (B, K, ...) numpy arrays; index k uses k + 1 pushes.

    estimate: (B, K, 2) m, the weighted support point. error: (B, K) m, to the true CoM.
    weights: (B, K, S). n_used: (B, K) pushes that entered the QP (pushed, not broken, moved).
    slack: (B, K) m, how far the estimate lies outside the region's hull (QP-EVT; 0 otherwise).
    converged: (B, K) bool, Clarabel found a solution (else the estimate is the support mean).
    support: (B, S, 2) m. The pushes (PushHistory): QP-uniform's in perimeter order, QP-EVT's
    Algorithm 1's rounds.
    """

    estimate: np.ndarray
    error: np.ndarray
    weights: np.ndarray
    n_used: np.ndarray
    slack: np.ndarray
    converged: np.ndarray
    support: np.ndarray


# ---------------------------------------------------------------------------------------------
# Hypothesis support points


@functools.partial(jax.jit, static_argnames=("n", "oversample"))
def _draw_support(key, vertices, n: int, oversample: int):
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    candidates = lo + jax.random.uniform(key, (oversample * n, 2)) * (hi - lo)
    inside = geometry.point_in_polygon(candidates, vertices)
    # Stable order of the inside candidates first: the first n of them are n uniform draws.
    order = jnp.argsort(~inside, stable=True)[:n]
    return candidates[order], jnp.sum(inside)


def support_points(key: jax.Array, outline: np.ndarray, n: int = 32) -> jax.Array:
    """(n, 2) m, hypothesis support points uniform inside the outline (V, 2) m (the mask), by
    rejection from its bounding box. vmap-free: call per trial key, or see `support_batch`."""
    vertices = jnp.asarray(outline, jnp.float32)
    lo, hi = np.min(outline, axis=0), np.max(outline, axis=0)
    fill = abs(geometry.signed_area(outline)) / float(np.prod(hi - lo))
    # Enough candidates that fewer than n inside has a probability far below 1e-9.
    oversample = int(math.ceil(4.0 / fill)) + 2
    points, count = _draw_support(key, vertices, n, oversample)
    if int(count) < n:
        raise EvtjaxError(f"support points: drew {int(count)} inside the outline, needed {n}")
    return points


def support_batch(key: jax.Array, outline: np.ndarray, batch: int, n: int = 32) -> jax.Array:
    """(B, n, 2) m, independent support points per trial (keys split from `key`)."""
    keys = jax.random.split(key, batch)
    return jnp.stack([support_points(k, outline, n) for k in keys])


# ---------------------------------------------------------------------------------------------
# The QP of one problem (device side)


def friction_moments(
    support, dtheta, displacement, contact, direction_eps
) -> tuple[jax.Array, jax.Array]:
    """Lynch's moment matrix: m_ik = (x_i - p_k) x f_ik, (K, S) m.

    support: (S, 2) m; dtheta: (K,) rad; displacement: (K, 2) m, of the O origin; contact: (K, 2)
    m, the actual pusher contact in O at the push start. Also returns (K,) m, the largest support
    point displacement of each push (how much direction information it carries).
    """
    c, s = jnp.cos(dtheta)[:, None], jnp.sin(dtheta)[:, None]
    x, y = support[None, :, 0], support[None, :, 1]
    u = jnp.stack([c * x - s * y - x, s * x + c * y - y], axis=-1) + displacement[:, None, :]
    length = jnp.sqrt(jnp.sum(u * u, axis=-1, keepdims=True) + direction_eps**2)
    f = -u / length
    r = support[None] - contact[:, None]
    m = geometry.cross(r, f)
    return m, jnp.max(jnp.linalg.norm(u, axis=-1), axis=1)


def qp_problem(
    support, dtheta, displacement, contact, used, region_g, region_h, config: QPConfig
) -> tuple[tuple[jax.Array, ...], jax.Array, jax.Array]:
    """The QP of one trial and push set, min 1/2 z'Qz + q'z s.t. Az = b, Gz <= h, over
    z = [w (S), t]: t >= 0 is the
    region slack (m / L).

    used: (K,) bool, the pushes to include. region_g (R, 2), region_h (R,) m: the weighted point
    c must satisfy region_g c <= region_h (R may be 0). Moments and distances are divided by L,
    the support points' RMS radius, so the problem is O(1) whatever the object's size.
    Returns (Q, q, A, b, G, h), the push mask (K,) that entered, and L.
    """
    finite = jnp.isfinite(dtheta) & jnp.all(jnp.isfinite(displacement), axis=-1)
    finite &= jnp.all(jnp.isfinite(contact), axis=-1)
    dtheta = jnp.where(finite, dtheta, 0.0)
    displacement = jnp.where(finite[:, None], displacement, 0.0)
    contact = jnp.where(finite[:, None], contact, 0.0)
    m, motion = friction_moments(support, dtheta, displacement, contact, config.direction_eps)
    mask = used & finite & (motion >= config.min_motion)
    n_s = support.shape[0]
    centre = jnp.mean(support, axis=0)
    scale = jnp.sqrt(jnp.mean(jnp.sum((support - centre) ** 2, axis=-1)))
    mm = jnp.where(mask[:, None], m / scale, 0.0)
    # Divided by the regularisation weight, so the objective is O(1) or larger (well scaled for
    # an interior point: one in float32 stalls on an objective of 1e-5).
    moment_term = mm.T @ mm / (jnp.maximum(jnp.sum(mask), 1) * config.regularization)
    big_q = jnp.zeros((n_s + 1, n_s + 1)).at[:n_s, :n_s].set(moment_term + jnp.eye(n_s))
    big_q = big_q.at[n_s, n_s].set(config.slack_penalty / config.regularization)
    q = jnp.zeros(n_s + 1)
    a = jnp.concatenate([jnp.ones((1, n_s)), jnp.zeros((1, 1))], axis=1)
    b = jnp.ones(1)
    # Rows: -w <= 0, -t <= 0, and g (X^T w) / L - t <= h / L for each region row.
    g_nonneg = -jnp.eye(n_s + 1)
    g_region = jnp.concatenate(
        [(region_g @ support.T) / scale, -jnp.ones((region_g.shape[0], 1))], axis=1
    )
    g = jnp.concatenate([g_nonneg, g_region], axis=0)
    h = jnp.concatenate([jnp.zeros(n_s + 1), region_h / scale])
    return (big_q, q, a, b, g, h), mask, scale


@functools.partial(jax.jit, static_argnames=("config",))
def _problems(support, dtheta, displacement, contact, used, region_g, region_h, config):
    return jax.vmap(qp_problem, in_axes=(0, 0, 0, 0, 0, 0, 0, None))(
        support, dtheta, displacement, contact, used, region_g, region_h, config
    )


def solve_batch(
    support, dtheta, displacement, contact, used, region_g, region_h, config
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """P problems: the matrices are built in one jitted, vmapped call, then each is solved on
    the host by Clarabel (through qpsolvers) in float64. support (P, S, 2), dtheta (P, K),
    displacement and contact (P, K, 2), used (P, K), region_g (P, R, 2), region_h (P, R).
    Returns estimate (P, 2) m, weights (P, S), n_used (P,), slack (P,) m, converged (P,).

    Why the host: qpax (the same interior point in JAX, vmapped) agreed with Clarabel within
    0.012 mm, but its batched XLA solve froze now and then on this CPU (about one study run in
    three, with or without multi-threaded Eigen); Clarabel takes under 1 ms a problem here.
    """
    import qpsolvers
    from scipy import sparse

    problems, mask, scale = _problems(
        support, dtheta, displacement, contact, used, region_g, region_h, config
    )
    big_q, q, a, b, g, h = (np.asarray(x, dtype=np.float64) for x in problems)
    support = np.asarray(support, dtype=np.float64)
    total, n_s = support.shape[:2]
    z = np.full((total, n_s + 1), np.nan)
    for i in range(total):
        solution = qpsolvers.solve_qp(
            sparse.csc_matrix(big_q[i]),
            q[i],
            sparse.csc_matrix(g[i]),
            h[i],
            sparse.csc_matrix(a[i]),
            b[i],
            solver="clarabel",
        )
        if solution is not None:
            z[i] = solution
    converged = np.all(np.isfinite(z), axis=1)
    z = np.where(converged[:, None], z, np.concatenate([np.ones(n_s), [0.0]])[None])
    w = np.clip(z[:, :-1], 0.0, None)
    w = w / w.sum(axis=1, keepdims=True)
    estimate = np.einsum("ps,psd->pd", w, support)
    return estimate, w, np.asarray(mask).sum(axis=1), z[:, -1] * np.asarray(scale), converged


# ---------------------------------------------------------------------------------------------
# The CoM region as linear inequalities


def hull_directions(n: int) -> jax.Array:
    """(n, 2) unit outward normals of the region rows, evenly spaced in angle."""
    angle = 2.0 * jnp.pi * jnp.arange(n) / n
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)


@functools.partial(jax.jit, static_argnames=("n_directions",))
def region_halfplanes(
    grid: RegionGrid, a_com: Region, n_directions: int = 32
) -> tuple[jax.Array, jax.Array]:
    """The region's hull as rows G c <= h: G (D, 2) unit, h (D,) m, its support function over the
    set cells' corners. The polygon holds the convex hull of the set cells and lies within
    R (1 / cos(pi / D) - 1) of it (R: the hull's radius; 0.14 mm for R = 30 mm, D = 32).
    An empty region gives rows that never bind."""
    mask = region.to_mask(a_com)  # (N, N), [row j (y), column i (x)]
    n = mask.shape[0]
    occupied = jnp.any(mask, axis=1)
    first = jnp.argmax(mask, axis=1)
    last = n - 1 - jnp.argmax(mask[:, ::-1], axis=1)
    x_lo = grid.origin[0] + first * grid.h
    x_hi = grid.origin[0] + (last + 1) * grid.h
    rows = jnp.arange(n)
    y_lo = grid.origin[1] + rows * grid.h
    y_hi = y_lo + grid.h
    g = hull_directions(n_directions)
    gx, gy = g[:, 0:1], g[:, 1:2]
    corner = jnp.maximum(gx * x_lo, gx * x_hi) + jnp.maximum(gy * y_lo, gy * y_hi)  # (D, N)
    h = jnp.max(jnp.where(occupied[None], corner, -jnp.inf), axis=1)
    return g, jnp.where(jnp.any(occupied), h, _FREE_ROW)


# ---------------------------------------------------------------------------------------------
# Runners


def _subset_masks(k: int) -> np.ndarray:
    """(K, K) bool: row n uses n + 1 of K pushes, evenly spread over the perimeter order."""
    masks = np.zeros((k, k), bool)
    for n in range(1, k + 1):
        masks[n - 1, (np.arange(n) * k) // n] = True
    return masks


def uniform_push_indices(contacts: Contacts, pushes: int, key: jax.Array) -> np.ndarray:
    """(B, K) candidate indices: K = `pushes` contacts evenly spaced over each trial's valid
    candidates (which perception spreads evenly along the contour), from a random start."""
    valid = np.asarray(contacts.valid, bool)
    batch = valid.shape[0]
    phase = np.asarray(jax.random.uniform(key, (batch,)))
    out = np.zeros((batch, pushes), np.int64)
    for b in range(batch):
        idx = np.flatnonzero(valid[b])
        if idx.size == 0:
            raise EvtjaxError(f"contacts: trial {b} has no valid candidate")
        pick = np.floor((np.arange(pushes) + phase[b]) * idx.size / pushes).astype(int)
        out[b] = idx[np.minimum(pick, idx.size - 1)]
    return out


def uniform_pushes(
    contacts: Contacts,
    push_fn: PushFn,
    key_phase: jax.Array,
    key_errors: jax.Array,
    k: int,
    d_e: float,
    theta_e: float,
) -> dict[str, np.ndarray]:
    """K pushes per trial as QP-uniform (and PushNet) makes them: contacts evenly spaced around
    the perimeter from a random phase, along the estimated normals, execution errors uniform
    within d_e (m) and theta_e (rad). Returns (B, K, ...) arrays: contact, direction (commanded),
    actual_contact, actual_direction, dtheta, displacement, broken."""
    batch = np.asarray(contacts.valid).shape[0]
    index = uniform_push_indices(contacts, k, key_phase)
    rows = np.arange(batch)[:, None]
    out = {"contact": np.asarray(contacts.p)[rows, index]}
    out["direction"] = np.asarray(contacts.n)[rows, index]
    shapes = {"actual_contact": (2,), "actual_direction": (2,), "dtheta": (), "displacement": (2,)}
    out |= {name: np.zeros((batch, k, *shape)) for name, shape in shapes.items()}
    out["broken"] = np.zeros((batch, k), bool)
    for j in range(k):
        key_offset, key_turn = jax.random.split(jax.random.fold_in(key_errors, j))
        offset = d_e * np.asarray(jax.random.uniform(key_offset, (batch,), minval=-1))
        turn = theta_e * np.asarray(jax.random.uniform(key_turn, (batch,), minval=-1))
        result = push_fn(out["contact"][:, j], out["direction"][:, j], offset, turn)
        out["actual_contact"][:, j] = result.contact
        out["actual_direction"][:, j] = result.direction
        out["dtheta"][:, j] = result.dtheta
        out["displacement"][:, j] = result.displacement
        out["broken"][:, j] = np.asarray(result.broken, bool)
    return out


def _no_region(batch: int) -> tuple[jax.Array, jax.Array]:
    return jnp.zeros((batch, 0, 2)), jnp.zeros((batch, 0))


def _record(solved, support, com, pushes, shape):
    estimate, weights, n_used, slack, converged = (np.asarray(x) for x in solved)
    batch, k = shape
    estimate = estimate.reshape(batch, k, 2)
    return QPRecord(
        estimate=estimate,
        error=np.linalg.norm(estimate - np.asarray(com)[:, None, :], axis=-1),
        weights=weights.reshape(batch, k, -1),
        n_used=n_used.reshape(batch, k),
        slack=np.maximum(slack.reshape(batch, k), 0.0),
        converged=converged.reshape(batch, k).astype(bool),
        support=np.asarray(support),
        **pushes,
    )


def run_qp_uniform(
    spec: ObjectSpec,
    contacts: Contacts,
    com: np.ndarray,
    push_fn: PushFn,
    key: jax.Array,
    config: QPConfig = QPConfig(),
) -> QPRecord:
    """QP-uniform (Sec. VI-B) for B trials: K pushes at contacts evenly spaced around the
    perimeter along the estimated normals, then the QP on n + 1 of them (evenly spread) for every
    n < K, the estimate against the number of pushes of Fig. 12.

    contacts: (B, M) candidates (perception or estimate.outline_contacts). com: (B, 2) m, the true
    CoM (for the error only). push_fn: as for Algorithm 1 (one call per push index, batch B).
    """
    com = np.asarray(com, dtype=float)
    batch, k = com.shape[0], config.pushes
    key_support, key_phase, key_errors = jax.random.split(key, 3)
    support = support_batch(key_support, spec.outline, batch, config.n_support)
    pushes = uniform_pushes(contacts, push_fn, key_phase, key_errors, k, config.d_e, config.theta_e)
    fields = {n: pushes[n] for n in ("dtheta", "displacement", "actual_contact")}
    broken = pushes["broken"]
    used = _subset_masks(k)[None] & ~broken[:, None, :]  # (B, K counts, K pushes)
    g, h = _no_region(batch * k)
    solved = solve_batch(
        jnp.repeat(support, k, axis=0),
        jnp.asarray(np.repeat(fields["dtheta"], k, axis=0), jnp.float32),
        jnp.asarray(np.repeat(fields["displacement"], k, axis=0), jnp.float32),
        jnp.asarray(np.repeat(fields["actual_contact"], k, axis=0), jnp.float32),
        jnp.asarray(used.reshape(batch * k, k)),
        g,
        h,
        config,
    )
    return _record(solved, support, com, pushes, (batch, k))


class RegionHistory:
    """An `on_round` callback for run_algorithm1 that keeps every round's regions; `stacked(T)`
    gives them as one Region (B, T, N, N // 32), the last repeated when Algorithm 1 stopped
    early."""

    def __init__(self):
        self.rounds: list[Region] = []

    def __call__(self, t: int, regions: Region) -> None:
        self.rounds.append(regions)

    def stacked(self, rounds: int) -> Region:
        if not self.rounds:
            raise EvtjaxError("region history: no round recorded")
        bits = [r.bits for r in self.rounds]
        bits += [bits[-1]] * (rounds - len(bits))
        return Region(jnp.stack(bits[:rounds], axis=1))


@functools.partial(jax.jit, static_argnames=("n_directions",))
def _round_halfplanes(grid, regions: Region, n_directions: int):
    """(B, D, 2), (B, D): the rows of B regions (one round: B unpacked masks at a time)."""
    return jax.vmap(region_halfplanes, in_axes=(None, 0, None))(grid, regions, n_directions)


def _history_halfplanes(grid, history: Region, n_directions: int):
    """(B * T, D, 2), (B * T, D) in trial-major order, from (B, T, N, N // 32) regions."""
    rows = [
        _round_halfplanes(grid, Region(history.bits[:, t]), n_directions)
        for t in range(history.bits.shape[1])
    ]
    g = jnp.stack([r[0] for r in rows], axis=1)
    h = jnp.stack([r[1] for r in rows], axis=1)
    return g.reshape(-1, *g.shape[2:]), h.reshape(-1, h.shape[-1])


def qp_evt(
    record: EstimateRecord,
    history: Region,
    grid: RegionGrid,
    spec: ObjectSpec,
    com: np.ndarray,
    key: jax.Array,
    config: QPConfig = QPConfig(),
) -> QPRecord:
    """QP-EVT (Sec. VI-D): after each round t of Algorithm 1, the QP on its pushes 1..t with the
    weighted point constrained to the region after round t.

    record: (B, T) from run_algorithm1. history: (B, T, N, N // 32) regions after each round
    (RegionHistory.stacked(T)). com: (B, 2) m, the true CoM. key: draws the support points.
    """
    com = np.asarray(com, dtype=float)
    batch, k = record.pushed.shape
    support = support_batch(key, spec.outline, batch, config.n_support)
    upto = np.tril(np.ones((k, k), bool))  # count t uses rounds 0..t
    entered = record.pushed & ~record.broken
    used = upto[None] & entered[:, None, :]
    g, h = _history_halfplanes(grid, history, config.hull_directions)
    solved = solve_batch(
        jnp.repeat(support, k, axis=0),
        jnp.asarray(np.repeat(record.dtheta, k, axis=0), jnp.float32),
        jnp.asarray(np.repeat(record.displacement, k, axis=0), jnp.float32),
        jnp.asarray(np.repeat(record.actual_contact, k, axis=0), jnp.float32),
        jnp.asarray(used.reshape(batch * k, k)),
        g,
        h,
        config,
    )
    pushes = dict(
        contact=record.contact,
        direction=record.direction,
        actual_contact=record.actual_contact,
        actual_direction=record.actual_direction,
        dtheta=record.dtheta,
        displacement=record.displacement,
        broken=record.broken,
    )
    return _record(solved, support, com, pushes, (batch, k))
