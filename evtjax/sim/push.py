"""Batched straight-line pushes on a `Scene`, a recipe of the stage's calls: check the trial
quantities, command a straight-line motion, simulate it (`engines`), reduce the trajectories
(`outcome`).

    scene = build_scene(spec, SceneConfig(pressure="pads"))            # once per object
    params = make_params(spec, batch=B, com=..., mu_p=..., speed=...)  # true quantities, (B, ...)
    pushes = finger_pushes(contact, direction, contact_offset=..., direction_error=...)
    outcome = push(scene, params, pushes, engine="mujoco")            # PushOutcome, (B, ...)

Parallel-jaw pushes (push_jaw) use the same machinery with two fingers on one driven body, their
offset set per trial through geom_pos.

The finger is driven by position + velocity actuators on two slide joints (mujoco.rollout cannot
overwrite qpos). Each step's targets are the commanded pose at the end of that step, with the
commanded acceleration fed forward through the position target (x* = x_cmd + m a / kp), and the
finger starts already at speed: so it tracks its line without the one-step lag (v dt) or the
start-up transient a plain PD drive shows.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry, progress
from evtjax.errors import EvtjaxError
from evtjax.objects import ObjectSpec
from evtjax.sim import outcome, quasistatic
from evtjax.sim.compiled import compiled_call
from evtjax.sim.config import MU_G, MU_P, PushConfig, simulator
from evtjax.sim.engines import default_engine, ground_load_factor, simulate, trial_models
from evtjax.sim.outcome import jaw_finger_tracks, outline_geometry, reduce_finger, reduce_jaw
from evtjax.sim.scene import Scene
from evtjax.types import FingerPush, JawOutcome, JawPush, PushOutcome, PushParams

_REDUCERS: dict = {}  # compiled outcome reductions, by static arguments and input signature


# ---------------------------------------------------------------------------------------------
# Building batches


def make_params(
    spec: ObjectSpec,
    batch: int,
    *,
    config: str | None = None,
    com=None,
    mu_p=MU_P,
    mu_g=MU_G,
    speed=0.05,
) -> PushParams:
    """(B,)-batched true parameters: mass, inertia and CoM height from
    `spec.mass_properties(config)`, the CoM in the plane from `com` ((2,) or (B, 2) m; default
    that configuration's CoM), friction coefficients and speed (m/s) scalars or (B,)."""
    mp = spec.mass_properties(config)
    com = mp.com_xy if com is None else np.asarray(com, dtype=float)

    def column(value, shape=()):
        return jnp.asarray(np.broadcast_to(np.asarray(value, dtype=float), (batch, *shape)))

    return PushParams(
        com=column(com, (2,)),
        com_height=column(mp.com[2]),
        mass=column(mp.mass),
        inertia=column(mp.inertia, (3, 3)),
        mu_p=column(mu_p),
        mu_g=column(mu_g),
        speed=column(speed),
    )


def finger_pushes(
    contact, direction, *, distance=0.05, contact_offset=0.0, direction_error=0.0
) -> FingerPush:
    """(B,)-batched single-finger pushes; arguments broadcast against contact (B, 2) m."""
    contact = np.atleast_2d(np.asarray(contact, dtype=float))
    batch = np.broadcast_shapes(contact.shape, np.shape(direction))[0]

    def column(value, shape=()):
        return jnp.asarray(np.broadcast_to(np.asarray(value, dtype=float), (batch, *shape)))

    direction = np.atleast_2d(np.asarray(direction, dtype=float))
    direction = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    return FingerPush(
        contact=column(contact, (2,)),
        direction=column(direction, (2,)),
        distance=column(distance),
        contact_offset=column(contact_offset),
        direction_error=column(direction_error),
    )


# ---------------------------------------------------------------------------------------------
# Snapping a commanded contact to the outline (host side, numpy)


def snap_to_outline(
    scene: Scene, point, max_distance: float = 5e-3
) -> tuple[np.ndarray, np.ndarray]:
    """The outline point nearest `point` (2,) m and the inward normal there; EvtjaxError when it
    is more than `max_distance` m away."""
    boundary = geometry.Outline(scene.outline)
    s, dist = boundary.project(np.asarray(point, dtype=float)[None])
    if dist[0] > max_distance:
        raise EvtjaxError(
            f"contact: expected a point within {max_distance * 1e3:g} mm of the outline of "
            f"{scene.spec.name}, got one {dist[0] * 1e3:.1f} mm away"
        )
    p, n, _ = boundary.at(s)
    return p[0], n[0]


def _check_params(params: PushParams, batch: int) -> dict:
    host = {
        f.name: np.asarray(getattr(params, f.name), dtype=float) for f in dataclasses.fields(params)
    }
    for name, value in host.items():
        if value.shape[:1] != (batch,):
            raise EvtjaxError(
                f"params: {name}: expected a leading batch axis of {batch}, got shape {value.shape}"
            )
        if not np.all(np.isfinite(value)):
            raise EvtjaxError(f"params: {name}: expected finite values")
    for name in ("mu_p", "mu_g"):
        if np.any(host[name] < 0):
            raise EvtjaxError(f"params: {name}: expected friction >= 0, got {host[name].min()}")
    for name in ("mass", "speed"):
        if np.any(host[name] <= 0):
            raise EvtjaxError(f"params: {name}: expected > 0, got {host[name].min()}")
    return host


# ---------------------------------------------------------------------------------------------
# The commanded motion


@dataclasses.dataclass(frozen=True)
class _Motion:
    """Commanded straight-line motion of the pusher body, per trial (numpy, host side).

    start: (B, 2) m, pusher position at t = 0. direction: (B, 2) unit. speed: (B,) m/s.
    travel: (B,) m, total travel. decel: m, braking distance (uniform deceleration).
    """

    start: np.ndarray
    direction: np.ndarray
    speed: np.ndarray
    travel: np.ndarray
    decel: float

    @property
    def stop_time(self) -> np.ndarray:
        """(B,) s: cruise over travel - decel, then brake over decel in 2 decel / speed."""
        return (self.travel + self.decel) / self.speed

    def profile(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Commanded travel (m), speed (m/s) and acceleration (m/s^2) at times t (B, T) s."""
        v = self.speed[:, None]
        t_brake = ((self.travel - self.decel) / self.speed)[:, None]
        a_brake = v**2 / (2 * self.decel)
        tb = np.clip(t - t_brake, 0.0, 2 * self.decel / v)
        cruise = np.minimum(t, t_brake)
        s = v * cruise + v * tb - 0.5 * a_brake * tb**2
        braking = (t > t_brake) & (tb < 2 * self.decel / v)
        vel = np.where(t <= t_brake, v, np.where(braking, v - a_brake * tb, 0.0))
        acc = np.where(braking, -a_brake, 0.0)
        return s, vel, acc

    def controls(self, n_steps: int, dt: float, pusher_mass: float, kp: float) -> np.ndarray:
        """(B, T, 4) actuator targets [x, y, vx, vy] for each step, taken at the step's end,
        with the acceleration fed forward through the position target."""
        t = dt * np.arange(1, n_steps + 1)[None, :]
        s, vel, acc = self.profile(np.broadcast_to(t, (len(self.speed), n_steps)))
        s = s + pusher_mass * acc / kp
        d = self.direction[:, None, :]
        pos = self.start[:, None, :] + s[..., None] * d
        return np.concatenate([pos, vel[..., None] * d], axis=-1)

    @property
    def initial_speed(self) -> np.ndarray:
        """(B,) m/s at t = 0: already at speed."""
        return self.speed


@dataclasses.dataclass(frozen=True)
class _RampedMotion(_Motion):
    """The jaw's motion: both fingers touch at a low speed, then the jaw speeds up and slows
    down uniformly, so an object caught between two fingers is never hit at full speed (at 150
    mm/s a full-speed touch kicks it off one finger towards the other) and never outruns them.

    approach: (B,) m of travel at touch_speed (until the later finger has touched).
    touch_speed: m/s (the commanded speed where that is lower). ramp: m, the speed-up and the
    braking distance (the inherited `decel` is unused).
    """

    approach: np.ndarray = None
    touch_speed: float = 0.02
    ramp: float = 10e-3

    def _phases(self):
        """Per trial (B,): v0, the two accelerations and the four phase durations (s)."""
        v = self.speed
        v0 = np.minimum(v, self.touch_speed)
        rest = np.maximum(self.travel - self.approach, 1e-9)
        ramp = np.minimum(self.ramp, rest / 2)  # a short push ramps over half its length each way
        a_up = (v**2 - v0**2) / (2 * ramp)
        a_dn = v**2 / (2 * ramp)
        up_time = np.where(a_up > 0, (v - v0) / np.where(a_up > 0, a_up, 1.0), 0.0)
        up = np.where(a_up > 0, ramp, 0.0)
        durations = (self.approach / v0, up_time, (rest - up - ramp) / v, v / a_dn)
        return v0, a_up, a_dn, durations

    @property
    def initial_speed(self) -> np.ndarray:
        return np.minimum(self.speed, self.touch_speed)

    @property
    def stop_time(self) -> np.ndarray:
        return sum(self._phases()[-1])

    def profile(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v0, a_up, a_dn, durations = self._phases()
        v, v0, a_up, a_dn = (x[:, None] for x in (self.speed, v0, a_up, a_dn))
        lengths = np.stack(durations)[:, :, None]  # (4, B, 1)
        ends = np.cumsum(lengths, axis=0)
        tau = np.clip(t[None] - (ends - lengths), 0.0, lengths)  # time spent in each phase
        s = v0 * (tau[0] + tau[1]) + 0.5 * a_up * tau[1] ** 2 + v * (tau[2] + tau[3])
        s = s - 0.5 * a_dn * tau[3] ** 2
        phase = np.sum(t[None] >= ends, axis=0)  # 0 touch, 1 speed-up, 2 cruise, 3 brake, 4 rest
        zero = np.zeros_like(t)
        vel = np.choose(phase, [v0 + zero, v0 + a_up * tau[1], v + zero, v - a_dn * tau[3], zero])
        acc = np.choose(phase, [zero, a_up + zero, zero, -a_dn + zero, zero])
        return s, vel, acc


def rollout_steps(
    scene: Scene, speed: float, distance: float, config: PushConfig | None = None
) -> int:
    """Steps one push of `distance` m at `speed` m/s takes (travel, braking, settling, bucket)."""
    config = config or PushConfig()
    motion = _Motion(
        np.zeros((1, 2)),
        np.array([[1.0, 0.0]]),
        np.array([speed]),
        np.array([config.gap + distance]),
        config.decel_distance,
    )
    return _steps_for(motion, scene.config.solver.timestep, config)


def _steps_for(motion: _Motion, dt: float, config: PushConfig) -> int:
    steps = math.ceil((float(motion.stop_time.max()) + config.settle_time) / dt)
    return config.step_bucket * math.ceil(steps / config.step_bucket)


# ---------------------------------------------------------------------------------------------
# Single-finger pushes


def push(
    scene: Scene,
    params: PushParams,
    pushes: FingerPush,
    *,
    engine: str | None = None,
    config: PushConfig | None = None,
    n_steps: int | None = None,
    n_frames: int = 0,
) -> PushOutcome:
    """Runs B single-finger pushes from the canonical pose and returns their outcomes.

    params, pushes: leading batch axis (B,). The commanded contact is projected onto the
    scene's outline, moved `contact_offset` along it and the direction turned by
    `direction_error`; the finger then starts `config.gap` before touching there (its centre
    offset by the finger radius along the outward normal), moves along the actual direction at
    `speed` for gap + distance, brakes, stops, and the state is simulated `settle_time` longer.
    engine: "mujoco", "mjx" or "quasistatic" (default `default_engine()`). n_steps: fix the
    MuJoCo rollout length (default: enough for the slowest trial, rounded up to
    `config.step_bucket`); the quasi-static engine steps `config.quasistatic.step` of travel.
    n_frames: with K > 0 the outcome also keeps the push's trajectory at K instants spread over
    the rollout (`poses`, `fingers`, `times`; fewer where the rollout has fewer steps), the
    first at t = 0; with 0 (the default) those fields are None and nothing else changes.
    """
    if scene.config.pusher != "finger":
        raise EvtjaxError("push: expected a single-finger scene (SceneConfig(pusher='finger'))")
    config = config or PushConfig()
    engine = simulator(engine or default_engine()).name
    batch = int(np.shape(pushes.contact)[0])
    host = _check_params(params, batch)
    boundary = geometry.Outline(scene.outline)

    contact_cmd = np.asarray(pushes.contact, dtype=float)
    direction_cmd = np.asarray(pushes.direction, dtype=float)
    direction_cmd = direction_cmd / np.linalg.norm(direction_cmd, axis=1, keepdims=True)
    s_cmd, _ = boundary.project(contact_cmd)
    s_act = s_cmd + np.asarray(pushes.contact_offset, dtype=float)
    contact, normal, _ = boundary.at(s_act)
    direction = geometry.rotate(direction_cmd, np.asarray(pushes.direction_error, dtype=float))
    distance = np.asarray(pushes.distance, dtype=float)
    if np.any(distance <= 0):
        raise EvtjaxError("pushes: distance: expected > 0 m")

    r = scene.config.finger_radius
    touch = contact - r * normal  # finger centre when it touches at `contact`
    motion = _Motion(
        start=touch - config.gap * direction,
        direction=direction,
        speed=host["speed"],
        travel=config.gap + distance,
        decel=config.decel_distance,
    )
    actual = dict(contact=jnp.asarray(contact), direction=jnp.asarray(direction))
    run = FINGER_PUSHES[engine]
    return PushOutcome(**actual, **run(scene, host, motion, engine, config, n_steps, n_frames))


def _mujoco_finger(scene, host, motion, engine, config, n_steps, n_frames) -> dict:
    """The PushOutcome fields of a MuJoCo engine's single-finger rollout (reduce_finger)."""
    batch = len(motion.start)
    r = scene.config.finger_radius
    pose0 = np.zeros((batch, 3))
    qpos, loads, steps = _run(scene, host, motion, None, pose0, engine, config, n_steps)
    dt = scene.config.solver.timestep
    t = dt * np.arange(1, steps + 1)
    cmd_travel, _, _ = motion.profile(np.broadcast_to(t, (batch, steps)))
    moving = t[None, :] < motion.stop_time[:, None]
    gravity = float(np.linalg.norm(scene.model.opt.gravity))
    trials = (qpos, loads, motion.start, motion.direction, cmd_travel, moving)
    # What the ground carries: the contact-load threshold is a share of it.
    trials = (*trials, host["mass"] * gravity * ground_load_factor(scene, engine))
    static = dict(
        a=scene.slider_qpos,
        pusher_qpos=tuple(int(a) for a in scene.pusher_qpos),
        radius=r,
        dt=dt,
        th=config.thresholds,
    )
    reduced = _reduce("reduce_finger", reduce_finger, static, trials, outline_geometry(scene))
    if n_frames > 0:
        reduced |= _finger_trajectory(scene, qpos, pose0, motion.start, n_frames)
    return reduced


def _quasistatic_finger(scene, host, motion, engine, config, n_steps, n_frames) -> dict:
    """The PushOutcome fields of the quasi-static engine's single-finger rollout (it steps
    `config.quasistatic.step` of travel: n_steps is the MuJoCo engines')."""
    t0 = time.perf_counter()
    qs = quasistatic.run_finger(
        scene, host, motion.start, motion.direction, motion.travel, config, n_frames
    )
    jax.block_until_ready(qs)  # the engine's time, not its dispatch
    progress.pushes_done(len(motion.start), time.perf_counter() - t0)
    if n_frames == 0:
        return qs
    travel = np.asarray(qs.pop("travel"), dtype=float)  # not a PushOutcome field
    return qs | dict(poses=np.asarray(qs["poses"], dtype=float)) | _on_line(motion, travel)


def _finger_trajectory(scene, qpos, pose0, start, n_frames) -> dict:
    """The PushOutcome trajectory fields from a MuJoCo rollout's qpos (B, T, nq) (host numpy):
    K instants evenly spread over the T steps, instant 0 the initial state (pose0 (B, 3), the
    finger at start (B, 2)), instant i > 0 the state after step i."""
    batch, steps = qpos.shape[:2]
    index = np.unique(np.linspace(0, steps, n_frames).round().astype(int))
    q = qpos[:, np.maximum(index - 1, 0)]
    a = scene.slider_qpos
    w, x, y, z = (q[..., a + 3 + k] for k in range(4))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))  # tilt ignored, as outcome
    poses = np.concatenate([q[..., a : a + 2], yaw[..., None]], axis=-1)
    fingers = q[..., np.asarray(scene.pusher_qpos)]
    poses[:, index == 0], fingers[:, index == 0] = pose0[:, None], start[:, None]
    poses[..., 2] = np.unwrap(poses[..., 2], axis=1)
    times = np.broadcast_to(index * scene.config.solver.timestep, (batch, len(index)))
    return dict(poses=poses, fingers=fingers, times=times.copy())


def _reduce(name, fn, static, trials, geom) -> dict:
    """fn(*trials, geom, **static): an outcome reduction of the trials' arrays (B, ...) (numpy;
    float32 on the device but for bool arrays), compiled once per signature, the batch padded to
    a multiple of outcome.GROUP (of outcome.SMALL_GROUP up to GROUP trials) by repeating its
    last trial (each trial is reduced on its own)."""
    batch = len(trials[0])
    group = outcome.SMALL_GROUP if batch <= outcome.GROUP else outcome.GROUP

    def device(x):
        x = geometry.repeat_last(x, group)
        return jnp.asarray(x) if x.dtype == bool else jnp.asarray(x, jnp.float32)

    out = compiled_call(_REDUCERS, name, fn, static, (*(device(x) for x in trials), geom))
    if -batch % group == 0:
        return out
    return {k: v[:batch] for k, v in out.items()}


def _run(scene, host, motion, finger_offsets, pose0, engine, config, n_steps):
    """Builds the per-trial models, initial states and controls, and simulates: qpos (B, T, nq),
    contact loads (B, T, 2) N and the step count T."""
    if scene.config.pressure == "uniform":
        raise EvtjaxError(
            "pressure: 'uniform' is the quasi-static engine's support model; the MuJoCo "
            "engines take 'pads' or 'corners'"
        )
    solver = scene.config.solver
    steps = n_steps or _steps_for(motion, solver.timestep, config)
    if steps * solver.timestep < float(motion.stop_time.max()):
        raise EvtjaxError(
            f"n_steps: expected at least {math.ceil(motion.stop_time.max() / solver.timestep)} "
            f"steps for the slowest push, got {steps}"
        )
    models = trial_models(scene, host, finger_offsets, engine)
    batch = len(models)
    m0 = scene.model
    qpos0 = np.tile(m0.qpos0, (batch, 1))
    qvel0 = np.zeros((batch, m0.nv))
    a = scene.slider_qpos
    qpos0[:, a : a + 2] = pose0[:, :2]
    qpos0[:, a + 2] = scene.rest_height
    qpos0[:, a + 3 : a + 7] = np.stack(
        [np.cos(pose0[:, 2] / 2), 0 * pose0[:, 2], 0 * pose0[:, 2], np.sin(pose0[:, 2] / 2)], 1
    )
    qpos0[:, scene.pusher_qpos] = motion.start
    qvel0[:, scene.pusher_qvel] = motion.initial_speed[:, None] * motion.direction
    controls = motion.controls(steps, solver.timestep, solver.pusher_mass, solver.drive_kp)
    qpos, loads = simulate(scene, models, qpos0, qvel0, controls, engine, config)
    return qpos, loads, steps


# ---------------------------------------------------------------------------------------------
# Parallel-jaw pushes


def _jaw_motion(start, direction, speed, gap, distance, asynchrony, config) -> _RampedMotion:
    """The jaw's ramped motion: finger 0 touches after `gap`, the later finger after gap plus
    its asynchrony (B,) m; both at the touch speed."""
    return _RampedMotion(
        start,
        direction,
        speed,
        gap + distance,
        config.decel_distance,
        approach=gap + np.maximum(0.0, asynchrony),
        touch_speed=config.jaw_touch_speed,
        ramp=config.jaw_ramp_distance,
    )


def push_jaw(
    scene: Scene,
    params: PushParams,
    pushes: JawPush,
    *,
    engine: str | None = None,
    config: PushConfig | None = None,
    n_steps: int | None = None,
    n_frames: int = 50,
) -> JawOutcome:
    """Runs B parallel-jaw pushes (modified ZMTEP) and returns poses over time.

    Each finger's contact is projected onto the outline; finger 0 starts `config.gap` before
    touching its contact (plus |asynchrony| when finger 1 is to touch first, so both start
    outside), finger 1 is rigidly offset so that it touches after `asynchrony` more travel, and
    the pair moves along n_d (in O at the initial pose) for gap + distance. The jaw opening
    (finger offset across n_d) must not exceed `scene.config.max_stroke`.
    n_frames: at how many instants the outcome keeps the object's pose, the pusher's travel
    and the finger centres (K). engine: as for `push`.
    """
    if scene.config.pusher != "jaw":
        raise EvtjaxError("push_jaw: expected a parallel-jaw scene (SceneConfig(pusher='jaw'))")
    config = config or PushConfig()
    engine = simulator(engine or default_engine()).name
    batch = int(np.shape(pushes.contacts)[0])
    host = _check_params(params, batch)
    boundary = geometry.Outline(scene.outline)
    r = scene.config.finger_radius

    pose0 = np.asarray(pushes.pose, dtype=float).reshape(batch, 3)
    d_obj = np.asarray(pushes.direction, dtype=float).reshape(batch, 2)
    d_obj = d_obj / np.linalg.norm(d_obj, axis=1, keepdims=True)
    asynchrony = np.asarray(pushes.asynchrony, dtype=float).reshape(batch)
    distance = np.asarray(pushes.distance, dtype=float).reshape(batch)
    if np.any(distance <= 0):
        raise EvtjaxError("pushes: distance: expected > 0 m")
    contacts = np.asarray(pushes.contacts, dtype=float).reshape(batch, 2, 2)
    s, _ = boundary.project(contacts.reshape(-1, 2))
    p, n, _ = boundary.at(s)
    touch = (p - r * n).reshape(batch, 2, 2)  # finger centres at touch, in O
    offset = touch[:, 1] - touch[:, 0] - asynchrony[:, None] * d_obj
    opening = np.abs(geometry.cross(offset, d_obj))
    if np.any(opening > scene.config.max_stroke + 1e-9):
        i = int(np.argmax(opening))
        raise EvtjaxError(
            f"pushes: contacts[{i}]: expected a jaw opening within "
            f"{scene.config.max_stroke * 1e3:g} mm, got {opening[i] * 1e3:.1f} mm"
        )
    gap = config.gap + np.maximum(0.0, -asynchrony)
    world = lambda v: geometry.rotate(v, pose0[:, 2])  # noqa: E731 - O at the initial pose → world
    direction = world(d_obj)
    start = pose0[:, :2] + world(touch[:, 0] - gap[:, None] * d_obj)
    finger_offsets = np.stack([np.zeros((batch, 2)), world(offset)], axis=1)
    motion = _jaw_motion(start, direction, host["speed"], gap, distance, asynchrony, config)
    jaw = _Jaw(motion, finger_offsets, pose0, n_frames)
    fields = JAW_PUSHES[engine](scene, host, jaw, engine, config, n_steps)
    tracks = jaw_finger_tracks(
        scene.outline,
        fields["poses"],
        fields["travel"],
        start,
        direction,
        finger_offsets,
        radius=r,
        th=config.thresholds,
    )
    return JawOutcome(**fields, **tracks)


class _Jaw(NamedTuple):
    """A batch of jaw pushes as the engines take it: the motion of finger 0, the fingers'
    offsets from it (B, 2, 2) m in the world, the start poses (B, 3) and the frames to keep."""

    motion: _RampedMotion
    finger_offsets: np.ndarray
    pose0: np.ndarray
    n_frames: int


def _quasistatic_jaw(scene, host, jaw: _Jaw, engine, config, n_steps) -> dict:
    """The JawOutcome fields of the quasi-static engine's jaw rollout."""
    motion, finger_offsets = jaw.motion, jaw.finger_offsets
    state = (jaw.pose0, motion.start, motion.direction, finger_offsets, motion.travel)
    t0 = time.perf_counter()
    fields = quasistatic.run_jaw(scene, host, quasistatic.JawPushes(*state), jaw.n_frames, config)
    jax.block_until_ready(fields)
    progress.pushes_done(len(motion.start), time.perf_counter() - t0)
    return fields | _on_line(motion, np.asarray(fields["travel"], dtype=float), finger_offsets)


def _mujoco_jaw(scene, host, jaw: _Jaw, engine, config, n_steps) -> dict:
    """The JawOutcome fields the MuJoCo engines' rollouts give (reduce_jaw)."""
    motion, finger_offsets, pose0, n_frames = jaw
    start, direction = motion.start, motion.direction
    qpos, _, steps = _run(scene, host, motion, finger_offsets, pose0, engine, config, n_steps)
    frames = np.unique(np.linspace(0, steps - 1, n_frames).round().astype(int))
    static = dict(
        a=scene.slider_qpos,
        pusher_qpos=tuple(int(a) for a in scene.pusher_qpos),
        frames=tuple(int(f) for f in frames),
        radius=scene.config.finger_radius,
        dt=scene.config.solver.timestep,
        th=config.thresholds,
    )
    trials = (qpos, pose0, start, direction, finger_offsets)
    fields = _reduce("reduce_jaw", reduce_jaw, static, trials, outline_geometry(scene))
    body = qpos[:, frames][..., np.asarray(scene.pusher_qpos)]
    return fields | dict(
        fingers=body[:, :, None] + finger_offsets[:, None],
        times=np.broadcast_to(
            (frames + 1) * scene.config.solver.timestep, (len(qpos), len(frames))
        ),
    )


def _on_line(motion: _Motion, travel: np.ndarray, offsets=None) -> dict:
    """The trajectory fields of a quasi-static rollout, which keeps the pusher's travel (B, K)
    m: the finger centres on the commanded line (plus the jaw's offsets (B, 2, 2) m) and when
    the commanded motion got there."""
    body = motion.start[:, None] + travel[..., None] * motion.direction[:, None]
    fingers = body if offsets is None else body[:, :, None] + offsets[:, None]
    return dict(fingers=fingers, times=_travel_times(motion, travel))


def _travel_times(motion: _Motion, travel: np.ndarray, samples: int = 512) -> np.ndarray:
    """(B, K) s: when the commanded motion has gone `travel` (B, K) m (the quasi-static engine
    keeps travel, not time: the profile inverted by interpolation, per trial)."""
    t = np.linspace(0.0, 1.0, samples)[None] * motion.stop_time[:, None]
    s, _, _ = motion.profile(t)
    return np.stack([np.interp(d, s_i, t_i) for d, s_i, t_i in zip(travel, s, t, strict=True)])


# The physics engines' pushes, by name (sim.config.ENGINES; tests/test_layout.py holds the two
# tables to SIMULATORS). The push layer resolves and checks the name once, in push and push_jaw.
FINGER_PUSHES = {
    "mujoco": _mujoco_finger,
    "mjx": _mujoco_finger,
    "quasistatic": _quasistatic_finger,
}
JAW_PUSHES = {"mujoco": _mujoco_jaw, "mjx": _mujoco_jaw, "quasistatic": _quasistatic_jaw}
