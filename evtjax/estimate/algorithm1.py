"""Algorithm 1 (EVT-CoM): narrow the CoM region push by push, batched over trials in lockstep.

Each round, for every trial: score a fixed set of candidate contacts on that trial's own region
(Eq. 2 or 3 with Eq. 4, maximised), pick the best, push along its estimated normal with execution
errors drawn within the assumed bounds, observe the sense of rotation, and update the region by
the rule of evtjax.voting. All pushes of a round run in one physics call. A trial stops when even
its best candidate cannot shrink the region below `stop_fraction` of its area whatever the sense
of rotation, or after `pushes` rounds. An observed translation is undecided (evtjax.voting): it
cuts nothing, and that trial does not push at that candidate again. An update that would empty
the region means the observations contradict the assumptions: the trial is marked
`inconsistent`, keeps its last region and stops. Scoring and updates are jit-compiled once per
grid size and batch.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry, region, voting
from evtjax.errors import EvtjaxError
from evtjax.objects import ObjectSpec, reaches_second_contact
from evtjax.types import Band, Contacts, Region, RegionGrid

VARIANTS = ("band", "evt1")
SCORE_GROUP = 8  # trials scored together (see choose_pushes)
HULL_ROWS = 256  # hull vertices are padded to a multiple of this (the library's have 3-247)


@dataclasses.dataclass(frozen=True)
class EstimateConfig:
    """What the algorithm assumes and how it runs (the paper's settings as defaults).

    variant: "band" uses +C_n (the paper's "include uncertainty", sound for any friction);
        "evt1" uses C_p (provable when alpha > delta + theta_e).
    d_e: m, theta_e: rad, the assumed execution error bounds; applied errors are drawn uniformly
        within `applied_scale` times them. theta_pt: rad, the pure-translation threshold.
    weights: (w_split, w_direction) of Eq. 2/3 and Eq. 4.
    schedule: None (every round runs `variant` with d_e, theta_e), or one (variant, scale) per
        round, chosen on the host before the rounds (evtjax.calibrated): round t updates with
        that variant and a band widened to scale * d_e, scale * theta_e (the applied execution
        errors stay within the unscaled bounds).
    """

    variant: str = "band"
    pushes: int = 8
    distance: float = 0.05
    d_e: float = 2e-3
    theta_e: float = math.radians(3.0)
    theta_pt: float = math.radians(1.0)
    weights: tuple[float, float] = (0.5, 0.5)
    stop_fraction: float = 0.99
    applied_scale: float = 1.0
    schedule: tuple[tuple[str, float], ...] | None = None

    def round_rule(self, t: int) -> tuple[str, float, float]:
        """Round t's update rule: (variant, d_e m, theta_e rad)."""
        if self.schedule is None:
            return self.variant, self.d_e, self.theta_e
        variant, scale = self.schedule[t]
        return variant, scale * self.d_e, scale * self.theta_e

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise EvtjaxError(
                f"variant: expected one of {', '.join(VARIANTS)}, got {self.variant!r}"
            )
        if self.pushes < 1:
            raise EvtjaxError(f"pushes: expected at least 1, got {self.pushes}")
        # The bands' directions are angles from the estimated normal and must span less than
        # 180 deg (evtjax.voting.band).
        if not 0 <= self.theta_e < math.pi / 2:
            raise EvtjaxError(
                f"theta_e: expected 0 to 90 deg, got {math.degrees(self.theta_e):g} deg"
            )
        if self.schedule is not None:
            if len(self.schedule) < self.pushes:
                raise EvtjaxError(
                    f"schedule: expected one (variant, scale) per push ({self.pushes}), "
                    f"got {len(self.schedule)}"
                )
            for variant, scale in self.schedule:
                if variant not in VARIANTS or not 1.0 <= float(scale) < math.inf:
                    raise EvtjaxError(
                        f"schedule: expected (one of {', '.join(VARIANTS)}, scale >= 1), "
                        f"got {(variant, scale)!r}"
                    )
                if not scale * self.theta_e < math.pi / 2:
                    raise EvtjaxError(f"schedule: scale {scale:g} widens theta_e past 90 deg")


@dataclasses.dataclass(frozen=True)
class PushResult:
    """What one round of pushes returned, (B, ...) numpy: the actual contact (B, 2) and
    direction (B, 2), dtheta (B,) rad and the displacement (B, 2) m of the object-frame origin
    (NaN where no simulation ran), the observed sense (B,) and broken (B,) bool. For the
    reports only (the algorithm never sees them): predicted (B,), the MVT's vote on the true
    CoM, friction and normal at the actual contact, and finger_contacts (B,), the most separate
    finger contacts at one instant."""

    contact: np.ndarray
    direction: np.ndarray
    dtheta: np.ndarray
    sense: np.ndarray
    broken: np.ndarray
    displacement: np.ndarray
    predicted: np.ndarray
    finger_contacts: np.ndarray


# Pushes a round: (commanded contact (B, 2), direction (B, 2), contact offset (B,) m,
# direction error (B,) rad) -> PushResult.
PushFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], PushResult]


@dataclasses.dataclass(frozen=True)
class EstimateRecord:
    """Per trial and round (B, T, ...) numpy arrays, then the final state.

    pushed: whether the trial pushed in that round (False once it stopped). candidate: the
    index of the chosen candidate. contact, direction: commanded; actual_contact,
    actual_direction: applied. sense: observed; predicted: the MVT's vote on the true
    quantities; finger_contacts: the most separate finger contacts at once (both for reports).
    area (m^2), estimate (m, the region's centroid), error (m, to the true CoM) and contained
    are taken after the round's update.
    inconsistent: (B,) bool, an update would have emptied the region (the trial stopped there,
    with the region before it); inconsistent_at: (B,) int, the round (-1 if never).
    """

    pushed: np.ndarray
    candidate: np.ndarray
    contact: np.ndarray
    direction: np.ndarray
    actual_contact: np.ndarray
    actual_direction: np.ndarray
    dtheta: np.ndarray
    sense: np.ndarray
    predicted: np.ndarray
    finger_contacts: np.ndarray
    broken: np.ndarray
    displacement: np.ndarray
    score: np.ndarray
    area: np.ndarray
    estimate: np.ndarray
    error: np.ndarray
    contained: np.ndarray
    initial_area: np.ndarray
    initial_error: np.ndarray
    inconsistent: np.ndarray
    inconsistent_at: np.ndarray
    regions: Region  # final, (B, N, N // 32)

    @property
    def n_pushes(self) -> np.ndarray:
        return self.pushed.sum(axis=1)


def candidate_bands(contacts: Contacts, variant: str, d_e, theta_e) -> Band:
    """(M,) bands of the candidate pushes (commanded along each estimated normal)."""
    if variant == "band":
        return jax.vmap(voting.normal_band, in_axes=(0, 0, 0, None, None))(
            contacts.p, contacts.n, contacts.delta, d_e, theta_e
        )
    return jax.vmap(voting.push_band, in_axes=(0, 0, None, None))(
        contacts.p, contacts.n, d_e, theta_e
    )


def score_candidates(
    grid: RegionGrid, a_com: Region, contacts: Contacts, variant: str, d_e, theta_e, weights
) -> tuple[jax.Array, jax.Array]:
    """One trial: (M,) weighted scores (-inf for invalid candidates) and (M, 3) split areas."""
    bands = candidate_bands(contacts, variant, d_e, theta_e)
    prefix = region.word_prefix(a_com)
    areas = jax.vmap(voting.split_areas, in_axes=(None, None, None, 0))(grid, a_com, prefix, bands)
    _, axes = region.principal_axes(grid, a_com)
    minor = axes[:, 0]
    s_split = jax.vmap(voting.split_score)(areas)
    s_dir = jax.vmap(voting.direction_score, in_axes=(0, None))(contacts.n, minor)
    score = weights[0] * s_split + weights[1] * s_dir
    return jnp.where(contacts.valid, score, -jnp.inf), areas


@functools.partial(jax.jit, static_argnames=("variant",))
def choose_pushes(
    grid, regions, contacts, variant, d_e, theta_e, weights, stop_fraction=1.0
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per trial (B,): the best candidate, its score, and the largest fraction of the region any
    sense of rotation would keep after it (the stop test). Only candidates that shrink the
    region below `stop_fraction` whatever the sense compete: a push that may cut nothing is
    never spent while another can cut; when none can, the trial stops."""

    def one(a_com, cands):
        score, areas = score_candidates(grid, a_com, cands, variant, d_e, theta_e, weights)
        total = jnp.maximum(region.area(grid, a_com), 1e-30)
        worst_keep = jnp.maximum(total - areas[:, 0], total - areas[:, 2]) / total
        competing = jnp.isfinite(score) & (worst_keep < stop_fraction)  # valid and cutting
        best = jnp.argmax(jnp.where(competing, score, -jnp.inf))
        return best, score[best], jnp.where(jnp.any(competing), worst_keep[best], 1.0)

    # Trials in small vmapped groups, one group after another: each group's regions and
    # candidates stay in cache while all its candidates are scored.
    return jax.lax.map(lambda x: one(*x), (regions, contacts), batch_size=SCORE_GROUP)


@functools.partial(jax.jit, static_argnames=("variant",))
def apply_updates(
    grid, regions, contacts, best, sense, active, variant, d_e, theta_e
) -> tuple[Region, jax.Array]:
    """Every trial's region after its push, and (B,) whether the update would have emptied it
    (then, and for trials not `active`, the region stays as it was)."""

    def one(a_com, cands, index, s, act):
        bands = candidate_bands(cands, variant, d_e, theta_e)
        b = jax.tree.map(lambda x: x[index], bands)
        updated = voting.update_from_observation(grid, a_com, b, s)
        emptied = act & ~jnp.any(updated.bits != 0)
        return Region(jnp.where(act & ~emptied, updated.bits, a_com.bits)), emptied

    return jax.vmap(one)(regions, contacts, best, sense, active)


@jax.jit
def region_stats(grid, regions, com) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Per trial: area (B,), centroid (B, 2), distance to the true CoM (B,), contains (B,)."""
    area = jax.vmap(region.area, in_axes=(None, 0))(grid, regions)
    centre = jax.vmap(region.centroid, in_axes=(None, 0))(grid, regions)
    inside = jax.vmap(region.contains, in_axes=(None, 0, 0))(grid, regions, com)
    return area, centre, jnp.linalg.norm(centre - com, axis=-1), inside


def initial_regions(grid: RegionGrid, spec: ObjectSpec, batch: int) -> Region:
    """(B,) copies of A_CoM's initial value, the object's convex hull."""
    # Padded (repeated vertices are allowed), so that objects share one compile.
    padded = geometry.repeat_last(spec.hull, HULL_ROWS)
    hull = region.from_convex_polygon(grid, jnp.asarray(padded, jnp.float32))
    return Region(jnp.broadcast_to(hull.bits, (batch, *hull.bits.shape)))


def single_contact_candidates(spec: ObjectSpec, contacts: Contacts, d_e: float) -> Contacts:
    """The candidates (..., M) without those from which the finger, within d_e of its commanded
    contact, can reach a second wall of the outline (concave corners): the MVT assumes one
    contact. The test uses the library outline; a perceived contour lies within a pixel of it."""
    p = np.asarray(contacts.p, float)
    n = np.asarray(contacts.n, float)
    # A chunk's trials usually share one candidate set: test each distinct candidate once.
    rows, inverse = np.unique(
        np.concatenate([p, n], axis=-1).reshape(-1, 4), axis=0, return_inverse=True
    )
    second = reaches_second_contact(rows[:, :2], rows[:, 2:], spec.outline_samples(), d_e=d_e)
    second = second[inverse.reshape(-1)].reshape(p.shape[:-1])
    return dataclasses.replace(contacts, valid=jnp.asarray(np.asarray(contacts.valid) & ~second))


# The per-round fields of EstimateRecord, (B, T, ...): name, trailing shape, dtype.
ROUND_FIELDS = (
    ("pushed", (), bool),
    ("candidate", (), np.int32),
    ("contact", (2,), float),
    ("direction", (2,), float),
    ("actual_contact", (2,), float),
    ("actual_direction", (2,), float),
    ("dtheta", (), float),
    ("sense", (), np.int32),
    ("predicted", (), np.int32),
    ("finger_contacts", (), np.int32),
    ("broken", (), bool),
    ("displacement", (2,), float),
    ("score", (), float),
    ("area", (), float),
    ("estimate", (2,), float),
    ("error", (), float),
    ("contained", (), bool),
)


def run_algorithm1(
    spec: ObjectSpec,
    grid: RegionGrid,
    contacts: Contacts,
    com: np.ndarray,
    push_fn: PushFn,
    key: jax.Array,
    config: EstimateConfig = EstimateConfig(),
    on_round: Callable[[int, Region], None] | None = None,
) -> EstimateRecord:
    """Algorithm 1 for B trials of one object in lockstep.

    contacts: (B, M) candidates per trial (perception may differ per trial). com: (B, 2) m, the
    true CoMs (only for the records; the algorithm never sees them). key: the run's key; round t
    draws its execution errors from fold_in(key, t). on_round(t, regions) sees the regions after
    each round (plots).
    """
    com = np.asarray(com, dtype=np.float32)
    batch = com.shape[0]
    contacts = single_contact_candidates(spec, contacts, config.d_e)
    regions = initial_regions(grid, spec, batch)
    weights = jnp.asarray(config.weights, jnp.float32)
    area0, _, error0, _ = region_stats(grid, regions, com)
    rec = {
        name: np.zeros((batch, config.pushes, *shape), dtype) for name, shape, dtype in ROUND_FIELDS
    }
    stopped = np.zeros(batch, bool)
    inconsistent_at = np.full(batch, -1)
    rows = np.arange(batch)
    p_all, n_all = np.asarray(contacts.p), np.asarray(contacts.n)
    valid = np.asarray(contacts.valid, bool).copy()
    for t in range(config.pushes):
        contacts = dataclasses.replace(contacts, valid=jnp.asarray(valid))
        rule = config.round_rule(t)
        best, score, worst_keep = choose_pushes(
            grid, regions, contacts, *rule, weights, config.stop_fraction
        )
        best = np.asarray(best)
        stopped |= (np.asarray(worst_keep) >= config.stop_fraction) | ~valid.any(axis=1)
        active = ~stopped
        contact, direction = p_all[rows, best], n_all[rows, best]
        result = push_fn(contact, direction, *_execution_errors(key, t, batch, config))
        regions, emptied, applied = _update_regions(
            grid, regions, contacts, best, result, active, rule
        )
        inconsistent_at[emptied] = t
        stopped |= emptied
        # An undecided push cut nothing: the same candidate would be chosen again.
        undecided = applied & (np.asarray(result.sense) == voting.TRANSLATION)
        valid[rows[undecided], best[undecided]] = False
        area, centre, error, inside = (np.asarray(x) for x in region_stats(grid, regions, com))
        _record_round(
            rec,
            t,
            result,
            pushed=active,
            candidate=best,
            contact=contact,
            direction=direction,
            score=np.asarray(score),
            area=area,
            estimate=centre,
            error=error,
            contained=inside,
        )
        if on_round is not None:
            on_round(t, regions)
        if stopped.all():
            for name in ("area", "estimate", "error", "contained"):
                rec[name][:, t + 1 :] = rec[name][:, t : t + 1]
            break
    return EstimateRecord(
        **rec,
        initial_area=np.asarray(area0),
        initial_error=np.asarray(error0),
        inconsistent=inconsistent_at >= 0,
        inconsistent_at=inconsistent_at,
        regions=regions,
    )


def _execution_errors(key: jax.Array, t: int, batch: int, config: EstimateConfig):
    """Round t's applied errors (B,): contact offsets (m) and direction turns (rad), uniform
    within `applied_scale` times the assumed bounds, drawn from fold_in(key, t)."""
    key_offset, key_direction = jax.random.split(jax.random.fold_in(key, t))
    scale = config.applied_scale
    offset = (
        scale
        * config.d_e
        * np.asarray(jax.random.uniform(key_offset, (batch,), minval=-1, maxval=1))
    )
    turn = (
        scale
        * config.theta_e
        * np.asarray(jax.random.uniform(key_direction, (batch,), minval=-1, maxval=1))
    )
    return offset, turn


def _update_regions(grid, regions, contacts, best, result: PushResult, active, rule):
    """The regions after the round's observed senses (rule: the round's variant, d_e, theta_e),
    for the trials that pushed and whose
    rollout is not broken; (B,) whether the update would have emptied the region (then it stays
    as it was) and (B,) which trials were updated."""
    applied = active & ~np.asarray(result.broken, bool)
    regions, emptied = apply_updates(
        grid,
        regions,
        contacts,
        jnp.asarray(best),
        jnp.asarray(result.sense),
        jnp.asarray(applied),
        *rule,
    )
    return regions, np.asarray(emptied), applied


def _record_round(rec: dict, t: int, result: PushResult, **chosen) -> None:
    """Round t into the record: what push_fn returned and the chosen / computed fields."""
    observed = {
        "actual_contact": result.contact,
        "actual_direction": result.direction,
        "dtheta": result.dtheta,
        "sense": result.sense,
        "predicted": result.predicted,
        "finger_contacts": result.finger_contacts,
        "broken": result.broken,
        "displacement": result.displacement,
    }
    for name, value in (observed | chosen).items():
        rec[name][:, t] = value
