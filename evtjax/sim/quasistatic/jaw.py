"""The two-finger parallel jaw: both fingers move with the jaw's body along one line; each step
finds each finger's wall, solves the slider's twist under both (`twists.jaw_twist`) and moves
the slider by the midpoint rule, keeping the poses at a fixed number of frames."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.sim.compiled import TRACE_COUNTS
from evtjax.sim.config import PushConfig
from evtjax.sim.quasistatic import batching, motion
from evtjax.sim.quasistatic.contact import DeviceOutline, Warm, find_contact, kept_while_touching
from evtjax.sim.quasistatic.limit_surface import Slider, make_slider
from evtjax.sim.quasistatic.supports import Supports
from evtjax.sim.quasistatic.twists import WarmStart, jaw_twist
from evtjax.sim.scene import Scene


class JawPushes(NamedTuple):
    """B parallel-jaw pushes as sim.push.push_jaw hands them over (numpy, SI, world frame):
    pose0 (B, 3) the slider's pose; start (B, 2) m, the jaw body (finger 0) at t = 0;
    direction (B, 2) unit; offsets (B, 2, 2) m, each finger from the body; travel (B,) m."""

    pose0: np.ndarray
    start: np.ndarray
    direction: np.ndarray
    offsets: np.ndarray
    travel: np.ndarray


class JawTrials(NamedTuple):
    """B parallel-jaw pushes (world frame): com (B, 2) m in O; mu_p (B,); pose0 (B, 3) the
    slider's pose; start (B, 2) m, the jaw body (finger 0) at t = 0; direction (B, 2) unit;
    offsets (B, 2, 2) m, each finger from the body; travel (B,) m."""

    com: jax.Array
    mu_p: jax.Array
    pose0: jax.Array
    start: jax.Array
    direction: jax.Array
    offsets: jax.Array
    travel: jax.Array


class JawSteps(NamedTuple):
    """The jaw rollout's steps (data, so that neither the push length nor the frames compile
    anew): count () int32 and frames (K,) int32, the steps whose end pose is kept."""

    count: jax.Array
    frames: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JawContext:
    """What one jaw push steps with: its slider, the outline, the CoM (2,) m, the supports'
    size () m, mu_p (), the body's start (2,) m, the jaw's direction (2,) and the fingers'
    offsets (2, 2) m (world), its travel () m, the frames to keep (K,) (`JawSteps`) and the
    static settings (batching.Settings)."""

    slider: Slider
    outline: DeviceOutline
    com: jax.Array
    size: jax.Array
    mu: jax.Array
    start: jax.Array
    direction: jax.Array
    offsets: jax.Array
    travel: jax.Array
    frames: jax.Array
    settings: batching.Settings = dataclasses.field(metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JawHistory:
    """A jaw push's contact history: touched (2,) per finger and the body travel at each's
    first touch, touch_travel (2,) m; the deepest overlap () m; finite: the pose stayed finite;
    the poses (K, 3) and body travels (K,) m at the kept frames."""

    finite: jax.Array
    overlap: jax.Array
    poses: jax.Array
    touch_travel: jax.Array
    touched: jax.Array
    travel: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JawState:
    """A jaw push's state between steps: the slider's pose (3,), the fingers' warm state (2,)
    and the contact history."""

    pose: jax.Array
    warm: Warm
    history: JawHistory


def _jaw_stage(ctx: JawContext, pose, fingers_w, warm: Warm, ahead):
    """The jaw's fingers at world positions fingers_w (2, 2) moving along the jaw's direction
    against the slider at pose (3,), as `motion.Pusher.stage`: the body twist (3,), the
    overlaps (2,), the approaches and closing speeds (2,) per unit travel, the warm state and
    the overlaps again (the contact is judged on both fingers). Both stages of a jaw step are
    at mid-step, so `ahead` is not needed."""
    radius, qs, th = ctx.settings
    fingers_o = geometry.rotate(fingers_w - pose[:2], -pose[2])
    found = [
        find_contact(ctx.outline, fingers_o[k], warm.k[k], radius, th.touch_tol) for k in range(2)
    ]
    point, n, overlap, _, _, seg = (jnp.stack(x) for x in zip(*found, strict=True))
    point, n, overlap = point[:, 0], n[:, 0], overlap[:, 0]  # each finger's first wall
    v_p = geometry.rotate(ctx.direction, -pose[2])
    approach = n @ v_p
    # A finger that reaches the outline within this step takes part: deciding on the overlap
    # alone would push with one finger for a step, turn the slider and then with the other.
    over = (overlap > -qs.step * approach) & (approach > 1e-6)
    c = (point - ctx.com) / ctx.size
    xi, closing, solved = jaw_twist(
        ctx.slider, c, n, v_p, ctx.mu, over, warm.solved, qs.newton_iterations
    )
    body = motion.to_body(xi, ctx.com, ctx.size)
    return body, overlap, approach, closing, Warm(k=seg, solved=solved), overlap, None, None


def _jaw_step(ctx: JawContext, pose, body0, body1, warm: Warm):
    """One step of the jaw's body from world position body0 to body1 (2,), by the finger's
    midpoint rule (`motion.midpoint_step`) with both stages at mid-step: the new pose, the
    first stage's overlaps (2,) and the warm state."""
    step = ctx.settings.qs.step
    mid = 0.5 * (body0 + body1) + ctx.offsets
    half = 0.5 * jnp.linalg.norm(body1 - body0)
    zeros = jnp.zeros(2)
    first = motion.FirstStage(
        closing=zeros, overlap=zeros, reach=zeros, record=None, xi=jnp.zeros(3)
    )
    pusher = motion.Pusher(
        stage=functools.partial(_jaw_stage, ctx),
        move=motion.move,
        travel=motion.closing_travel,
        correct=lambda pose, *_: pose,
        fallback=False,
        first=first,
    )
    limits = (3 * step, 2 * step)
    new_pose, solved, first = motion.midpoint_step(pusher, pose, warm, (mid, mid), half, limits)
    return new_pose, first.overlap, kept_while_touching(solved.solved, solved.k, first.overlap > 0)


def _jaw_advance(ctx: JawContext, k, state: JawState) -> JawState:
    """The jaw push's state after step k."""
    step, th = ctx.settings.qs.step, ctx.settings.th
    s0 = jnp.minimum(k * step, ctx.travel)
    s = jnp.minimum((k + 1) * step, ctx.travel)
    body0, body1 = ctx.start + s0 * ctx.direction, ctx.start + s * ctx.direction
    pose_new, overlap, warm = _jaw_step(ctx, state.pose, body0, body1, state.warm)
    st = state.history
    contact = -overlap <= th.touch_tol
    first = contact & ~st.touched
    at = ctx.frames == k  # the frames that are this step
    st = JawHistory(
        touched=st.touched | contact,
        touch_travel=jnp.where(first, s, st.touch_travel),
        overlap=jnp.maximum(st.overlap, jnp.max(overlap)),
        finite=st.finite & jnp.all(jnp.isfinite(pose_new)),
        poses=jnp.where(at[:, None], pose_new, st.poses),
        travel=jnp.where(at, s, st.travel),
    )
    return JawState(pose=pose_new, warm=warm, history=st)


def _one_jaw(supports: Supports, outline: DeviceOutline, steps: JawSteps, trial, settings):
    """`jaw_rollout` for one push (trial: its JawTrials fields and search segments (2,))."""
    com, mu, p0, b0, u, off, total, seg0 = trial
    size = supports.size
    slider, residual = make_slider(supports.points, com, size, settings.qs, supports.valid)
    frames = steps.frames
    ctx = JawContext(slider, outline, com, size, mu, b0, u, off, total, frames, settings)
    t = jnp.full(2, jnp.nan)
    warm0 = Warm(k=seg0, solved=WarmStart(slide=jnp.full((2, 3), jnp.nan), t=t))
    st0 = JawHistory(
        touched=jnp.zeros(2, bool),
        touch_travel=jnp.zeros(2),
        overlap=jnp.full((), -jnp.inf),
        finite=jnp.ones((), bool),
        poses=jnp.zeros((frames.shape[0], 3)),
        travel=jnp.zeros(frames.shape[0]),
    )
    state0 = JawState(pose=p0, warm=warm0, history=st0)
    state = jax.lax.fori_loop(0, steps.count, lambda k, st: _jaw_advance(ctx, k, st), state0)
    return _jaw_outcome(p0, state, residual, size, settings.th)


def jaw_rollout(
    supports: Supports, trials: JawTrials, segments, outline: DeviceOutline, steps, *, settings
):
    """Outcomes of B parallel-jaw pushes (the fields of types.JawOutcome). trials: JawTrials
    (B, ...); segments: (B, 2) int32 search starts; steps: JawSteps (`run_jaw`)."""
    TRACE_COUNTS["quasistatic_jaw"] += 1
    one = functools.partial(_one_jaw, supports, outline, steps, settings=settings)
    return jax.vmap(lambda *trial: one(trial))(*trials, segments)


def _jaw_outcome(p0, state: JawState, residual, size, th) -> dict:
    """The JawOutcome fields from the start pose (3,) and the final state (with the poses and
    body travel at the frames)."""
    pose, st = state.pose, state.history
    penetration = jnp.maximum(st.overlap, 0.0)
    return dict(
        pose_start=p0,
        pose_end=pose,
        poses=st.poses,
        travel=st.travel,
        dtheta=pose[2] - p0[2],
        displacement=pose[:2] - p0[:2],
        touched=st.touched,
        touch_travel=st.touch_travel,
        max_penetration=penetration,
        broken=~st.finite | (penetration > th.broken_penetration) | (residual > 1e-3 * size),
        at_rest=jnp.ones((), bool),  # quasi-static: nothing moves once the jaw stops
    )


def run_jaw(scene: Scene, host, pushes: JawPushes, n_frames: int, config: PushConfig) -> dict:
    """Host entry: B parallel-jaw pushes on the quasi-static engine (numpy, SI; the world frame
    of sim.push.push_jaw), keeping n_frames instants. Returns the JawOutcome fields."""
    pose0, start, direction, offsets, travel = pushes
    qs = config.quasistatic
    n_steps = batching.step_count(travel, qs)
    # n_frames steps spread over the push; on a push of fewer steps the repeats are dropped
    # after the call, as the MuJoCo engines do, so the device arrays keep their shape.
    frames = np.linspace(0, n_steps - 1, n_frames).round().astype(int)
    kept = np.unique(frames, return_index=True)[1]
    fingers = start[:, None, :] + offsets  # world, at t = 0
    local = geometry.rotate(fingers - pose0[:, None, :2], -pose0[:, None, 2])
    segments = geometry.nearest_segment(scene.outline, local.reshape(-1, 2))[0].reshape(-1, 2)
    trials = JawTrials(host["com"], host["mu_p"], pose0, start, direction, offsets, travel)
    steps = JawSteps(count=jnp.asarray(n_steps, jnp.int32), frames=jnp.asarray(frames, jnp.int32))
    out = batching.run_rollout(
        "quasistatic_jaw", jaw_rollout, scene, config, trials, segments, steps, qs
    )
    return dict(out, poses=out["poses"][:, kept], travel=out["travel"][:, kept])
