"""The single-finger push: each step moves the finger along its line, finds its walls on the
outline, solves the slider's twist (`finger_solve`) and moves the slider by the midpoint rule
(`_midpoint`), split into sub-steps where the slider turns fast; groups of trials step together
so that the costly solves run only at steps where one of the group's trials needs them. Also the
first step's twist on its own (`contact_twist`, `first_twist`)."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.sim.compiled import TRACE_COUNTS, compiled_call
from evtjax.sim.config import PushConfig, QuasistaticConfig
from evtjax.sim.quasistatic import batching, finger_solve, history, motion
from evtjax.sim.quasistatic.contact import (
    DeviceOutline,
    Warm,
    cold,
    find_contact,
    kept_while_touching,
)
from evtjax.sim.quasistatic.history import ContactRecord, History
from evtjax.sim.quasistatic.limit_surface import Slider, make_slider
from evtjax.sim.quasistatic.supports import Supports, device_supports, support_points
from evtjax.sim.quasistatic.twists import finger_twist
from evtjax.sim.scene import Scene

_CORNER_TOL = 5e-5  # m, a second wall this close counts as touching (`_finger_walls`)
_STEP_TURN = 0.02  # rad, the turn per step above which a finger step is split (`_step`)
_MAX_SUBSTEPS = 16


class FingerTrials(NamedTuple):
    """B single-finger pushes: com (B, 2) m in O; mu_p (B,); start (B, 2) m, the finger centre
    at t = 0 in O; direction (B, 2) unit; travel (B,) m."""

    com: jax.Array
    mu_p: jax.Array
    start: jax.Array
    direction: jax.Array
    travel: jax.Array


class FingerSteps(NamedTuple):
    """The rollout's steps (data, so that none compiles anew): count () int32; length () m, the
    step; limit () m, the second stage's cap on a move (3 steps); frames: (K,) int32, the steps
    whose end pose is kept (-1: the start pose), or None to keep none."""

    count: jax.Array
    length: jax.Array
    limit: jax.Array
    frames: jax.Array | None = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FingerGroup:
    """What a group of G trials steps with: their sliders (batched Slider), com, mu_p, start,
    direction and travel (FingerTrials, (G, ...)), the supports' size () m, the outline, the
    steps (FingerSteps) and the static settings (batching.Settings)."""

    sliders: Slider
    com: jax.Array
    size: jax.Array
    outline: DeviceOutline
    mu_p: jax.Array
    start: jax.Array
    direction: jax.Array
    travel: jax.Array
    steps: FingerSteps
    settings: batching.Settings = dataclasses.field(metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Frames:
    """The poses (G, K, 3) [x, y, theta] and commanded finger travels (G, K) m at the kept
    frames (`FingerSteps.frames`)."""

    poses: jax.Array
    travel: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FingerState:
    """A group's state between steps: the slider poses (G, 3), the contacts' warm state, the
    contact histories, each trial's turn (G,) rad over its last step (`_step` splits the next
    by it) and the kept frames (None when none are kept)."""

    pose: jax.Array
    warm: Warm
    history: History
    turn: jax.Array
    frames: Frames | None = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Corner:
    """A stage's two walls per finger: contacts c (G, 2, 2) and inward normals n (G, 2, 2)
    (scaled CoM frame), and whether the finger pushed on both, walls (G,)."""

    c: jax.Array
    n: jax.Array
    walls: jax.Array


def _finger_walls(ctx: FingerGroup, com, pose, finger_w, u_w, k_prev, ahead):
    """The finger at world position finger_w (2,) moving along u_w (2,) against the slider at
    pose (3,) (CoM com (2,) m): its two nearest walls (scaled CoM frame: contacts (2, 2),
    normals (2, 2)), their overlaps (2,) m once the finger has moved `ahead` m further (to first
    order), approaches (2,) (normal speed per unit travel), whether the second wall takes part,
    the finger velocity in O (2,), the nearest segment and the contact record."""
    radius, th = ctx.settings.radius, ctx.settings.th
    finger_o = geometry.rotate(finger_w - pose[:2], -pose[2])
    point, n, overlap, arc, stretches, k = find_contact(
        ctx.outline, finger_o, k_prev, radius, th.touch_tol
    )
    v_p = geometry.rotate(u_w, -pose[2])
    approach = n @ v_p
    overlap = overlap + ahead * approach
    record = ContactRecord(gap=-jnp.max(overlap), arc=arc, stretches=stretches)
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
    return (point - com) / ctx.size, n, overlap, approach, second, v_p, k, record


def _stage(ctx: FingerGroup, pose, finger_w, warm: Warm, ahead):
    """One stage of a step for the group: the fingers at world positions finger_w (G, 2)
    against the sliders at pose (G, 3), their overlaps taken `ahead` (G,) m further. Returns
    the body twists (G, 3), the overlaps, approaches and closing speeds (G, 2), the warm state,
    the first wall's overlaps (G,), the contact records and the walls (Corner)."""
    c, n, overlap, approach, second, v_p, k, record = jax.vmap(
        _finger_walls, in_axes=(None, 0, 0, 0, 0, 0, 0)
    )(ctx, ctx.com, pose, finger_w, ctx.direction, warm.k, ahead)
    # A trial's twist moves it only where its finger overlaps within this step; the others
    # keep their warm state and get a zero twist, so a group with none of those (the
    # approach, after contact loss) skips the solves.
    matters = overlap[:, 0] > -ctx.steps.length
    args = (ctx.sliders, c, n, v_p, ctx.mu_p, warm.solved)
    xi, closing, solved, walls = finger_solve.group_twists(
        ctx.settings.qs, args, second, approach, matters
    )
    corner = Corner(c=c, n=n, walls=walls)
    body = jax.vmap(motion.to_body, in_axes=(0, 0, None))(xi, ctx.com, ctx.size)
    warm = Warm(k=k, solved=solved)
    return body, overlap, approach, closing, warm, overlap[:, 0], record, corner


def _close_both(ctx: FingerGroup, pose, corner: Corner, target, closing, tau):
    """The poses (G, 3) after a move along the twist by tau (G,) that left `target` - closing tau
    of the overlaps (G, 2) open: where a finger pushes on two walls (corner: the stage's walls),
    corrected by the least twist that closes both to first order. One move along the twist
    cannot close both overlaps, and closing the deeper lifts the other off (the midpoint stage
    would then solve on one wall and turn the slider back in)."""
    both = corner.walls & jnp.all(target > 0, 1) & jnp.all(closing > 1e-6, 1)

    def correct():
        jacobians = jax.vmap(finger_solve.point_jacobians)(corner.c)
        rows = jnp.einsum("gwi,gwij->gwj", corner.n, jacobians)
        residual = target - closing * tau[:, None]
        gram = jnp.einsum("gwj,gvj->gwv", rows, rows)
        # Cramer's rule on the symmetric 2 x 2 (cheaper than a batched LU).
        det = geometry.cross(gram[:, 0], gram[:, 1])
        det = jnp.where(jnp.abs(det) > 1e-12, det, 1e-12)
        lam = jnp.stack(
            [geometry.cross(residual, gram[:, 1]), geometry.cross(gram[:, 0], residual)], 1
        )
        delta = jnp.where(both[:, None], jnp.einsum("gw,gwj->gj", lam / det[:, None], rows), 0.0)
        body = jax.vmap(motion.to_body, in_axes=(0, 0, None))(delta, ctx.com, ctx.size)
        return jax.vmap(motion.move)(pose, body, jnp.ones_like(tau))

    return jax.lax.cond(jnp.any(both), correct, lambda: pose)


def _midpoint(ctx: FingerGroup, pose, warm: Warm, fingers, half, limits):
    """One step of the midpoint rule for a group (`motion.midpoint_step`): the poses (G, 3)
    after the fingers move over 2 `half` (G,) m from fingers[0] (G, 2) through fingers[1], the
    warm state and the first stage. After either stage's move, `_close_both` corrects a finger
    in a concave corner."""
    zero = jnp.zeros_like(half)
    first = motion.FirstStage(
        reach=jnp.zeros_like(fingers[0]),
        overlap=zero,
        record=ContactRecord(gap=zero, arc=zero, stretches=jnp.zeros(half.shape, jnp.int32)),
        xi=jnp.zeros((*half.shape, 3)),
        closing=jnp.zeros_like(fingers[0]),
    )
    pusher = motion.Pusher(
        stage=functools.partial(_stage, ctx),
        move=jax.vmap(motion.move),
        travel=jax.vmap(motion.closing_travel),
        correct=functools.partial(_close_both, ctx),
        fallback=True,
        first=first,
    )
    return motion.midpoint_step(pusher, pose, warm, fingers, half, limits)


def _substep(ctx: FingerGroup, j, n, k, state: FingerState) -> FingerState:
    """Sub-step j of step k for the trials that split it into n (G,) > j; the others keep their
    state, so that a trial's outcome does not depend on its group."""
    step, travel = ctx.steps.length, ctx.travel
    s0 = jnp.minimum((k + j / n) * step, travel)
    s = jnp.minimum((k + (j + 1) / n) * step, travel)
    moving = (k + 1) * step <= travel + 0.5 * step
    half = 0.5 * (s - s0)
    fingers = (
        ctx.start + s0[:, None] * ctx.direction,
        ctx.start + (s0 + half)[:, None] * ctx.direction,
    )
    limits = (ctx.steps.limit / n, 2 * step / n)
    pose_new, warm2, first = _midpoint(ctx, state.pose, state.warm, fingers, half, limits)
    # Solutions carry over only while in contact.
    warm_new = kept_while_touching(warm2.solved, warm2.k, first.overlap > 0)
    track = jax.vmap(functools.partial(history.track, th=ctx.settings.th))
    new = FingerState(
        pose=pose_new,
        warm=warm_new,
        history=track(state.history, first.record, s, moving, state.pose, pose_new),
        turn=jnp.maximum(state.turn, jnp.abs(pose_new[:, 2] - state.pose[:, 2]) * n),  # per step
        frames=state.frames,
    )
    active = j < n
    pick = lambda a, b: jnp.where(active.reshape(-1, *[1] * (a.ndim - 1)), a, b)  # noqa: E731
    return jax.tree_util.tree_map(pick, new, state)


def _step(ctx: FingerGroup, k, state: FingerState) -> FingerState:
    """Step k of a group, in n sub-steps for a trial whose slider turned fast in its last step,
    so that no move turns it by much more than _STEP_TURN: a slider pivoting about a pad near
    its CoM turns several degrees per step, and its outline then sweeps under the finger faster
    than the midpoint rule closes the overlap (penetration over 2 mm: broken). One loop, not a
    cond with a separate whole-step branch, which compiled longer for no measurable speed-up
    (docs/speed.md)."""
    n = jnp.clip(jnp.ceil(state.turn / _STEP_TURN), 1, _MAX_SUBSTEPS)
    state = jax.lax.fori_loop(
        0,
        jnp.max(n).astype(jnp.int32),
        lambda j, st: _substep(ctx, j, n, k, st),
        dataclasses.replace(state, turn=jnp.zeros_like(n)),
    )
    if state.frames is None:
        return state
    return dataclasses.replace(state, frames=_keep_frames(ctx, k, state))


def _keep_frames(ctx: FingerGroup, k, state: FingerState) -> Frames:
    """The kept frames after step k: its end pose and commanded travel where a frame is k."""
    at = ctx.steps.frames == k  # (K,)
    s = jnp.minimum((k + 1) * ctx.steps.length, ctx.travel)  # (G,)
    poses = jnp.where(at[None, :, None], state.pose[:, None], state.frames.poses)
    travel = jnp.where(at[None], s[:, None], state.frames.travel)
    return Frames(poses=poses, travel=travel)


def _finger_group(supports: Supports, outline: DeviceOutline, steps: FingerSteps, trials, settings):
    """`finger_rollout` for one group of G trials (FingerTrials (G, ...) and their search
    segments (G,), as the tuple (*trials, segment))."""
    *fields, segment = trials
    trials = FingerTrials(*fields)
    batch = trials.com.shape[0]
    size = supports.size
    points, valid = supports.points, supports.valid
    qs = settings.qs
    sliders, residual = jax.vmap(lambda c: make_slider(points, c, size, qs, valid))(trials.com)
    ctx = FingerGroup(
        sliders,
        trials.com,
        size,
        outline,
        trials.mu_p,
        trials.start,
        trials.direction,
        trials.travel,
        steps,
        settings,
    )
    warm0 = jax.vmap(cold)(segment)
    st0 = jax.vmap(lambda _: history.untouched())(jnp.arange(batch))
    frames = None
    if steps.frames is not None:
        kept = steps.frames.shape[0]
        frames = Frames(poses=jnp.zeros((batch, kept, 3)), travel=jnp.zeros((batch, kept)))
    state0 = FingerState(jnp.zeros((batch, 3)), warm0, st0, jnp.zeros(batch), frames)
    state = jax.lax.fori_loop(0, steps.count, lambda k, st: _step(ctx, k, st), state0)
    outcome = functools.partial(
        history.finger_outcome, size=size, perimeter=outline.perimeter, th=settings.th
    )
    out = jax.vmap(outcome)(state.pose, state.history, residual)
    if frames is None:
        return out
    return dict(out, poses=state.frames.poses, travel=state.frames.travel)


def finger_rollout(
    supports: Supports, trials: FingerTrials, segment, outline: DeviceOutline, steps, *, settings
):
    """Outcomes of B single-finger pushes (the fields of types.PushOutcome the physics decides,
    and with steps.frames the poses (B, K, 3) and finger travels (B, K) at those frames), the
    slider starting at the canonical pose. trials: FingerTrials (B, ...); segment: (B,) int32,
    the outline segment of the contact (where the search starts); steps: FingerSteps.

    Groups of batching.GROUP trials run one after another (lax.map); within a group the steps
    run over all its trials (scan outside, vmap inside), so that the two-wall solve, which a
    finger in a concave corner needs, runs only at steps where one of the group's trials has a
    second wall (a group-level lax.cond)."""
    TRACE_COUNTS["quasistatic_finger"] += 1
    batch = trials.com.shape[0]
    group = min(batch, batching.GROUP)
    padded = group * -(-batch // group)
    idx = jnp.minimum(jnp.arange(padded), batch - 1)
    grouped = [x[idx].reshape(padded // group, group, *x.shape[1:]) for x in (*trials, segment)]
    run = functools.partial(_finger_group, supports, outline, steps, settings=settings)
    out = jax.lax.map(run, tuple(grouped))
    return {k: v.reshape(padded, *v.shape[2:])[:batch] for k, v in out.items()}


def run_finger(
    scene: Scene,
    host: dict,
    start: np.ndarray,
    direction: np.ndarray,
    travel: np.ndarray,
    config: PushConfig,
    n_frames: int = 0,
) -> dict:
    """Host entry: B single-finger pushes on the quasi-static engine: the trials' com and mu_p
    from host (numpy, as sim.push checks them), the finger's start (B, 2) m, direction (B, 2)
    and travel (B,) m in O. Compiled once per batch bucket and configuration (`run_rollout`:
    the object, the step and the push length are data). Returns the PushOutcome fields the
    physics decides; with n_frames > 0 also `poses` (B, K, 3) [x, y, theta] of the object and
    `travel` (B, K) m, the finger's commanded travel, at K frames spread over the push, the
    first the start pose and the last the final one (K = n_frames, fewer where the push has
    fewer steps: repeated frames are dropped, as `run_jaw` drops them; compiled once per
    n_frames)."""
    qs = config.quasistatic
    segment = geometry.nearest_segment(scene.outline, start)[0]
    trials = FingerTrials(host["com"], host["mu_p"], start, direction, travel)
    n_steps = batching.step_count(travel, qs)
    frames, kept = None, None
    if n_frames > 0:
        # Frame -1 is the start pose, before the first step; the last frame is the last step.
        picked = np.linspace(-1, n_steps - 1, n_frames).round().astype(int)
        kept = np.unique(picked, return_index=True)[1]
        frames = jnp.asarray(picked, jnp.int32)
    steps = FingerSteps(
        count=jnp.asarray(n_steps, jnp.int32),
        length=jnp.asarray(qs.step, jnp.float32),
        limit=jnp.asarray(3 * qs.step, jnp.float32),  # the second stage's cap, as in f32
        frames=frames,
    )
    # The step travels as data: configurations that differ in it alone share a compile.
    static_qs = dataclasses.replace(qs, step=1.0)
    out = batching.run_rollout(
        "quasistatic_finger", finger_rollout, scene, config, trials, segment, steps, static_qs
    )
    if kept is None:
        return out
    return dict(out, poses=out["poses"][:, kept], travel=out["travel"][:, kept])


def contact_twist(supports: Supports, trials, *, qs: QuasistaticConfig):
    """The slider's body twist (B, 3) [v of O's origin in O, omega] per unit finger travel and
    whether the contact sticks (B,), from a cold start: the first step of a push. trials: com
    (B, 2) m, the contact (B, 2) m, its inward normal (B, 2), the finger's direction (B, 2)
    and mu_p (B,)."""

    def one(com, c, n, u, mu):
        slider, _ = make_slider(supports.points, com, supports.size, qs, supports.valid)
        warm = cold(jnp.zeros((), jnp.int32))
        c_scaled = (c - com) / supports.size
        xi, _, sticks = finger_twist(slider, c_scaled, n, u, mu, warm.solved, qs.cold_iterations)
        return motion.to_body(xi, com, supports.size), sticks

    return jax.vmap(one)(*trials)


def first_twist(scene, com, contact, normal, direction, mu_p, qs: QuasistaticConfig):
    """Host entry for `contact_twist` on a scene's supports (numpy in, numpy out)."""
    points = support_points(scene, qs.uniform_n)
    return twist_on(points, com, contact, normal, direction, mu_p, qs)


def twist_on(points, com, contact, normal, direction, mu_p, qs, rows=None):
    """`first_twist` on supports points (S, 2) m, padded as `device_supports` pads them (to a
    multiple of `rows`, default SUPPORT_ROWS)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    trials = tuple(f32(x) for x in (com, contact, normal, direction, mu_p))
    args = (device_supports(points, rows), trials)
    xi, sticks = compiled_call(
        batching.EXECUTABLES, "quasistatic_twist", contact_twist, dict(qs=qs), args
    )
    return np.asarray(xi), np.asarray(sticks)
