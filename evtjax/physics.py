"""Batched straight-line pushes on a `Scene`: native MuJoCo (mujoco.rollout) or MJX, one interface.

    scene = build_scene(spec, SceneConfig(pressure="pads"))            # once per object
    params = make_params(spec, batch=B, com=..., mu_p=..., speed=...)  # true quantities, (B, ...)
    pushes = finger_pushes(contact, direction, contact_offset=..., direction_error=...)
    outcome = push(scene, params, pushes, engine="mujoco")            # PushOutcome, (B, ...)

Both engines run the same MJCF with the same solver settings and differ only in where the steps
happen. Per-trial quantities live in model fields (body mass/ipos/inertia and the constants that
mj_setConst derives from them, pair friction, jaw finger offsets) and in the initial state and
control signal, so MJX compiles once per scene, batch size and step count. MJX vmaps over a dict
of those fields with a leading batch axis (the model's in_axes, applied with tree_replace inside
the vmapped function), shards the batch over all local JAX devices and runs batches larger than
PushConfig.max_chunk in equal chunks; native MuJoCo runs one MjModel per trial through
mujoco.rollout on all cores.

Parallel-jaw pushes (push_jaw) use the same machinery with two fingers on one driven body, their
offset set per trial through geom_pos.

The finger is driven by position + velocity actuators on two slide joints (mujoco.rollout cannot
overwrite qpos). Each step's targets are the commanded pose at the end of that step, with the
commanded acceleration fed forward through the position target (x* = x_cmd + m a / kp), and the
finger starts already at speed: so it tracks its line without the one-step lag (v dt) or the
start-up transient a plain PD drive shows.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import math
import os
import sys
import time
import weakref

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from evtjax import geometry
from evtjax.errors import EvtjaxError
from evtjax.objects import ObjectSpec
from evtjax.scene import Scene
from evtjax.types import FingerPush, JawOutcome, JawPush, PushOutcome, PushParams

ENGINES = ("mjx", "mujoco")

# How many times each jitted physics function was traced (tests guard against recompiles), and
# the seconds spent compiling each (the bench reports them apart from run time).
TRACE_COUNTS: collections.Counter = collections.Counter()
COMPILE_SECONDS: collections.Counter = collections.Counter()
_REDUCERS: dict = {}  # compiled outcome reductions, by static arguments and input signature


def _compiled_call(cache: dict, name: str, fn, static: dict, args: tuple):
    """fn(*args, **static) through jax.jit, compiled ahead of time once per input signature
    (shapes, dtypes, shardings) and kept in `cache`, so compile time is measured on its own."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    signature = tuple(
        (np.shape(x), str(jnp.result_type(x)), getattr(x, "sharding", None)) for x in leaves
    )
    key = (name, tuple(sorted(static.items())), tree, signature)
    executable = cache.get(key)
    if executable is None:
        t0 = time.perf_counter()
        executable = jax.jit(functools.partial(fn, **static)).lower(*args).compile()
        COMPILE_SECONDS[name] += time.perf_counter() - t0
        cache[key] = executable
    return executable(*args)


@dataclasses.dataclass(frozen=True)
class OutcomeThresholds:
    """The outcome definitions' numbers (DESIGN.md "Physics"), in one place. SI units.

    sense_travel: finger travel after first contact over which the initial sense is read.
    sense_min: smallest rotation that counts as a sense (below it initial_sense is 0).
    lost_travel: finger travel without contact (after first touch, while moving) that counts as
        contact lost. broken_penetration: penetration beyond which a rollout is broken.
    touch_tol: a finger whose surface is within this of the outline touches it (first touch,
        slide, initial sense); above the outline simplification and soft-contact gaps.
    lost_tol: the gap that counts as no contact for contact_lost. At 150 mm/s a light slider
        chatters ahead of the finger by up to about 1 mm between impacts (measured), which is
        not a lost contact.
    rest_speed / rest_spin: at rest when the object's speed (m/s) and spin (rad/s) over the last
        step are below these.
    """

    sense_travel: float = 2e-3
    sense_min: float = math.radians(0.05)
    lost_travel: float = 5e-3
    broken_penetration: float = 2e-3
    touch_tol: float = 2e-4
    lost_tol: float = 1.5e-3
    rest_speed: float = 1e-3
    rest_spin: float = math.radians(1.0)


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """How a push is run, besides the per-trial quantities.

    gap: m, finger travel from its start to the contact (it starts this far outside).
    decel_distance: m, the finger brakes uniformly over the last part of its travel.
    settle_time: s, simulated after the finger stops, so the outcome is read at rest.
    step_bucket: step counts are rounded up to a multiple of this (fewer MJX compiles when
        speeds or distances change between batches).
    max_chunk: largest batch one MJX call runs (a batch of 2048 hung in the probe); larger
        batches run in chunks of this size, the last padded. native_chunk: the same for
        mujoco.rollout (bounds the memory of the state trajectories).
    """

    gap: float = 2e-3
    decel_distance: float = 2e-3
    settle_time: float = 0.1
    step_bucket: int = 50
    max_chunk: int = 1024
    native_chunk: int = 512
    thresholds: OutcomeThresholds = dataclasses.field(default_factory=OutcomeThresholds)


def default_engine() -> str:
    """The engine to use here: "mujoco" on a CPU-only machine (native rollout is several times
    faster there, see `evtjax bench physics`), "mjx" where JAX has an accelerator."""
    return "mujoco" if jax.default_backend() == "cpu" else "mjx"


# ---------------------------------------------------------------------------------------------
# Building batches


def make_params(
    spec: ObjectSpec,
    batch: int,
    *,
    config: str | None = None,
    com=None,
    mu_p=0.4,
    mu_g=0.4,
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


# ---------------------------------------------------------------------------------------------
# Per-trial models

# Model fields that per-trial parameters change, directly or through mj_setConst.
_VARIED_FIELDS = (
    "body_mass",
    "body_inertia",
    "body_ipos",
    "body_iquat",
    "body_invweight0",
    "body_subtreemass",
    "dof_M0",
    "dof_invweight0",
    "pair_friction",
    "geom_pos",
)


def _principal_inertia(inertia: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3, 3) inertia → principal moments (3,) and the quaternion (4,) of the principal axes."""
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] = -axes[:, 0]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, axes.ravel())
    return moments, quat


def _trial_models(
    scene: Scene, params: dict, finger_offsets: np.ndarray | None
) -> list[mujoco.MjModel]:
    """One MjModel per trial with its true parameters and recomputed derived constants."""
    b = scene.slider_body
    models = []
    data = mujoco.MjData(scene.model)
    for i in range(len(params["mass"])):
        m = mujoco.MjModel.__copy__(scene.model)
        m.body_mass[b] = params["mass"][i]
        m.body_ipos[b] = [*params["com"][i], params["com_height"][i]]
        m.body_inertia[b], m.body_iquat[b] = _principal_inertia(params["inertia"][i])
        m.pair_friction[scene.finger_pairs, :2] = params["mu_p"][i]
        m.pair_friction[scene.ground_pairs, :2] = params["mu_g"][i]
        if finger_offsets is not None:
            m.geom_pos[scene.finger_geoms, :2] = finger_offsets[i]
        # Mass and inertia feed body/dof invweight0 (constraint softness) and dof_M0.
        mujoco.mj_setConst(m, data)
        models.append(m)
    return models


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
# Engines: (B,) models/initial states/controls → (B, T, nq) qpos trajectories


def simulate(
    scene: Scene,
    models: list[mujoco.MjModel],
    qpos0: np.ndarray,
    qvel0: np.ndarray,
    controls: np.ndarray,
    engine: str,
    config: PushConfig,
) -> np.ndarray:
    """Rolls out B trials; returns qpos after every step, (B, T, nq) (float64 native,
    float32 MJX). Both engines take the same per-trial models and the same controls."""
    if engine == "mujoco":
        return _simulate_native(scene, models, qpos0, qvel0, controls, config)
    if engine == "mjx":
        return _simulate_mjx(scene, models, qpos0, qvel0, controls, config)
    raise EvtjaxError(f"engine: expected one of {', '.join(ENGINES)}, got {engine!r}")


def _simulate_native(scene, models, qpos0, qvel0, controls, config) -> np.ndarray:
    from mujoco import rollout

    m0 = scene.model
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m0, spec)
    scratch = mujoco.MjData(m0)
    state0 = np.empty((len(models), nstate))
    for i in range(len(models)):
        scratch.qpos[:] = qpos0[i]
        scratch.qvel[:] = qvel0[i]
        mujoco.mj_getState(m0, scratch, state0[i], spec)
    threads = max(1, os.cpu_count() or 1)
    datas = [mujoco.MjData(m0) for _ in range(threads)]
    out = np.empty((len(models), controls.shape[1], m0.nq))
    for lo in range(0, len(models), config.native_chunk):
        hi = min(lo + config.native_chunk, len(models))
        state, _ = rollout.rollout(models[lo:hi], datas, state0[lo:hi], controls[lo:hi])
        out[lo:hi] = state[..., 1 : 1 + m0.nq]  # FULLPHYSICS: time, qpos, qvel, ...
    return out


# Per scene: the MJX model and the jitted rollout (compiled per batch size and step count).
_MJX_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _mjx_runner(scene: Scene):
    if scene in _MJX_CACHE:
        return _MJX_CACHE[scene]
    with contextlib.redirect_stdout(sys.stderr):  # mjx prints "Failed to import warp" on stdout
        from mujoco import mjx

    base = mjx.put_model(scene.model)
    data0 = mjx.make_data(base)  # make_data, not put_data: put_data breaks float64 scans

    def rollout_batch(varied: dict, qpos0, qvel0, controls):
        TRACE_COUNTS["mjx_rollout"] += 1

        def one(fields, q0, v0, ctrl):
            m = base.tree_replace(fields)
            d = data0.replace(qpos=q0, qvel=v0)

            def step(d, c):
                d = mjx.step(m, d.replace(ctrl=c))
                return d, d.qpos

            _, qpos = jax.lax.scan(step, d, ctrl)
            return qpos

        return jax.vmap(one)(varied, qpos0, qvel0, controls)

    runner = (base, rollout_batch, {})
    _MJX_CACHE[scene] = runner
    return runner


def _simulate_mjx(scene, models, qpos0, qvel0, controls, config) -> np.ndarray:
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    base, rollout_batch, executables = _mjx_runner(scene)
    batch = len(models)
    devices = jax.local_devices()
    n_dev = len(devices)
    chunk = min(config.max_chunk, batch)
    chunk = n_dev * math.ceil(chunk / n_dev)  # every device gets the same share
    mesh = Mesh(np.asarray(devices), ("batch",))
    sharded = NamedSharding(mesh, PartitionSpec("batch"))
    dtype = np.asarray(base.body_mass).dtype

    varied_all = {
        name: np.stack([getattr(m, name) for m in models]).astype(dtype) for name in _VARIED_FIELDS
    }
    out = []
    for lo in range(0, batch, chunk):
        idx = np.arange(lo, lo + chunk)
        idx = np.minimum(idx, batch - 1)  # pad the last chunk by repeating its last trial
        args = (
            {k: v[idx] for k, v in varied_all.items()},
            qpos0[idx].astype(dtype),
            qvel0[idx].astype(dtype),
            controls[idx].astype(dtype),
        )
        args = jax.device_put(args, sharded)
        qpos = _compiled_call(executables, "mjx_rollout", rollout_batch, {}, args)
        out.append(np.asarray(qpos)[: min(chunk, batch - lo)])
    return np.concatenate(out)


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
) -> PushOutcome:
    """Runs B single-finger pushes from the canonical pose and returns their outcomes.

    params, pushes: leading batch axis (B,). The commanded contact is projected onto the
    scene's outline, moved `contact_offset` along it and the direction turned by
    `direction_error`; the finger then starts `config.gap` before touching there (its centre
    offset by the finger radius along the outward normal), moves along the actual direction at
    `speed` for gap + distance, brakes, stops, and the state is simulated `settle_time` longer.
    engine: "mujoco" or "mjx" (default `default_engine()`). n_steps: fix the rollout length
    (default: enough for the slowest trial, rounded up to `config.step_bucket`).
    """
    if scene.config.pusher != "finger":
        raise EvtjaxError("push: expected a single-finger scene (SceneConfig(pusher='finger'))")
    config = config or PushConfig()
    engine = engine or default_engine()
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
    qpos, steps = _run(scene, host, motion, None, np.zeros((batch, 3)), engine, config, n_steps)
    dt = scene.config.solver.timestep
    t = dt * np.arange(1, steps + 1)
    cmd_travel, _, _ = motion.profile(np.broadcast_to(t, (batch, steps)))
    moving = t[None, :] < motion.stop_time[:, None]
    args = (
        jnp.asarray(qpos, jnp.float32),
        jnp.asarray(motion.start, jnp.float32),
        jnp.asarray(motion.direction, jnp.float32),
        jnp.asarray(cmd_travel, jnp.float32),
        jnp.asarray(moving),
        _geometry(scene),
    )
    static = dict(
        a=scene.slider_qpos,
        pusher_qpos=tuple(int(a) for a in scene.pusher_qpos),
        radius=r,
        dt=dt,
        th=config.thresholds,
    )
    reduced = _compiled_call(_REDUCERS, "reduce_finger", _reduce_finger, static, args)
    return PushOutcome(
        contact=jnp.asarray(contact),
        direction=jnp.asarray(direction),
        **reduced,
    )


def _run(scene, host, motion, finger_offsets, pose0, engine, config, n_steps):
    """Builds the per-trial models, initial states and controls, and simulates."""
    solver = scene.config.solver
    steps = n_steps or _steps_for(motion, solver.timestep, config)
    if steps * solver.timestep < float(motion.stop_time.max()):
        raise EvtjaxError(
            f"n_steps: expected at least {math.ceil(motion.stop_time.max() / solver.timestep)} "
            f"steps for the slowest push, got {steps}"
        )
    models = _trial_models(scene, host, finger_offsets)
    batch = len(models)
    m0 = scene.model
    qpos0 = np.tile(m0.qpos0, (batch, 1))
    qvel0 = np.zeros((batch, m0.nv))
    a = scene.slider_qpos
    qpos0[:, a : a + 2] = pose0[:, :2]
    qpos0[:, a + 2] = 0.0
    qpos0[:, a + 3 : a + 7] = np.stack(
        [np.cos(pose0[:, 2] / 2), 0 * pose0[:, 2], 0 * pose0[:, 2], np.sin(pose0[:, 2] / 2)], 1
    )
    qpos0[:, scene.pusher_qpos] = motion.start
    qvel0[:, scene.pusher_qvel] = motion.speed[:, None] * motion.direction  # already at speed
    controls = motion.controls(steps, solver.timestep, solver.pusher_mass, solver.drive_kp)
    qpos = simulate(scene, models, qpos0, qvel0, controls, engine, config)
    return qpos, steps


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["vertices", "starts", "support", "samples"],
    meta_fields=["perimeter", "support_radius"],
)
@dataclasses.dataclass(frozen=True)
class _Geometry:
    """Device-side copy of what the outcome needs from a scene (static per scene)."""

    vertices: jax.Array  # (V, 2) m
    starts: jax.Array  # (V,) m arc length at each vertex
    perimeter: float
    support: jax.Array  # (S, 3) m points in the slider frame whose height is the ground gap
    support_radius: float
    samples: jax.Array  # (K, 2) m points along the outline, CONTACT_SAMPLE_SPACING apart


# Outline samples for counting separate finger contacts: a 5 mm finger within touch_tol of a
# straight edge covers about 2.8 mm of it, several samples, so a touching stretch is never missed.
CONTACT_SAMPLE_SPACING = 0.5e-3


def _geometry(scene: Scene) -> _Geometry:
    b = geometry.Outline(scene.outline)
    if scene.config.pressure == "pads":
        r = scene.config.pad_radius
        support = np.column_stack([scene.pads, np.full(len(scene.pads), r)])
    else:
        r = 0.0
        support = np.column_stack([scene.outline, np.zeros(len(scene.outline))])
    samples, _, _ = b.at(np.arange(0.0, b.perimeter, CONTACT_SAMPLE_SPACING))
    return _Geometry(
        jnp.asarray(scene.outline, jnp.float32),
        jnp.asarray(b.starts, jnp.float32),
        b.perimeter,
        jnp.asarray(support, jnp.float32),
        r,
        jnp.asarray(samples, jnp.float32),
    )


def _pose_series(qpos: jax.Array, a: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Object position (T, 2), yaw (T,) (from the quaternion, tilt ignored) and rotation
    matrices (T, 3, 3) from a qpos trajectory (T, nq); a = the free joint's qpos address."""
    xy = qpos[:, a : a + 2]
    z = qpos[:, a + 2]
    w, x, y, q = (qpos[:, a + 3 + k] for k in range(4))
    norm = jnp.sqrt(w * w + x * x + y * y + q * q)
    w, x, y, q = w / norm, x / norm, y / norm, q / norm
    yaw = jnp.arctan2(2 * (w * q + x * y), 1 - 2 * (y * y + q * q))
    rot = jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + q * q), 2 * (x * y - w * q), 2 * (x * q + w * y)], -1),
            jnp.stack([2 * (x * y + w * q), 1 - 2 * (x * x + q * q), 2 * (y * q - w * x)], -1),
            jnp.stack([2 * (x * q - w * y), 2 * (y * q + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    return jnp.concatenate([xy, z[:, None]], 1), yaw, rot


def _unwrap(angle: jax.Array, start: jax.Array) -> jax.Array:
    """(T,) angles relative to `start`, unwrapped (sum of wrapped step-to-step changes)."""
    steps = jnp.diff(jnp.concatenate([start[None], angle]))
    return jnp.cumsum(jnp.arctan2(jnp.sin(steps), jnp.cos(steps)))


def _to_object(points: jax.Array, pos: jax.Array, yaw: jax.Array) -> jax.Array:
    """World points (T, 2) → O, with the object at planar pose (pos (T, 2), yaw (T,))."""
    rel = points - pos[:, :2]
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)


def _boundary_distance(geom: _Geometry, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Distance (T,) m from points (T, 2) in O to the outline, and the nearest point's arc
    length (T,) m. Signed: negative inside the outline (even-odd crossing test)."""
    k, t, d = geometry.nearest_segment(geom.vertices, points)
    lengths = jnp.linalg.norm(jnp.roll(geom.vertices, -1, axis=0) - geom.vertices, axis=1)
    s = geom.starts[k] + t * lengths[k]
    inside = geometry.point_in_polygon(points, geom.vertices)
    return jnp.where(inside, -d, d), s


def _ground_penetration(geom: _Geometry, pos: jax.Array, rot: jax.Array) -> jax.Array:
    """(T,) m, how deep the lowest support point is below the plane."""
    z = pos[:, None, 2] + jnp.einsum("tij,sj->tsi", rot, geom.support)[..., 2]
    return jnp.max(geom.support_radius - z, axis=1)


def _separate_contacts(geom: _Geometry, finger: jax.Array, radius: float, tol: float) -> jax.Array:
    """(T,) int32: how many separate stretches of the outline the finger (centres (T, 2) in O)
    touches at each step. Two contacts are separate when an untouched stretch lies between them
    (a finger in a concave corner touches both walls, not the corner)."""
    gap = jnp.linalg.norm(geom.samples[None] - finger[:, None], axis=-1) - radius
    touching = gap <= tol
    starts = jnp.sum(touching & ~jnp.roll(touching, 1, axis=1), axis=1)
    return jnp.where(jnp.all(touching, axis=1), 1, starts).astype(jnp.int32)


def _rest(pos, yaw_u, dt, th) -> jax.Array:
    speed = jnp.linalg.norm(pos[-1, :2] - pos[-2, :2]) / dt
    spin = jnp.abs(yaw_u[-1] - yaw_u[-2]) / dt
    return (speed < th.rest_speed) & (spin < th.rest_spin)


def _reduce_finger(
    qpos, start, direction, cmd_travel, moving, geom, *, a, pusher_qpos, radius, dt, th
):
    """Outcome of single-finger pushes from their qpos trajectories (B, T, nq) (DESIGN.md
    "Physics"); lax.map over trials bounds the (T, V) distance tables' memory."""
    TRACE_COUNTS["reduce_finger"] += 1

    def one(args):
        q, p0, d, s_cmd, mov = args
        pos, yaw, rot = _pose_series(q, a)
        yaw_u = _unwrap(yaw, jnp.zeros(()))
        finger = q[:, jnp.array(pusher_qpos)]
        travel = (finger - p0) @ d
        off_line = jnp.abs((finger - p0) @ jnp.array([-d[1], d[0]]))
        lag = jnp.where(mov, s_cmd - travel, 0.0)
        finger_o = _to_object(finger, pos, yaw)
        dist, s = _boundary_distance(geom, finger_o)
        gap = dist - radius
        contact = gap <= th.touch_tol
        touched = jnp.any(contact)
        first = jnp.argmax(contact)
        last = contact.shape[0] - 1 - jnp.argmax(contact[::-1])
        after = jnp.arange(contact.shape[0]) >= first
        window = travel >= travel[first] + th.sense_travel
        k2 = jnp.where(jnp.any(window & after), jnp.argmax(window & after), contact.shape[0] - 1)
        turn = yaw_u[k2] - yaw_u[first]
        sense = jnp.where(touched & (jnp.abs(turn) >= th.sense_min), jnp.sign(turn), 0.0)
        last_touch = jax.lax.cummax(jnp.where(gap <= th.lost_tol, travel, -jnp.inf))
        lost = jnp.any(after & mov & (travel - last_touch > th.lost_travel))
        slid = s[last] - s[first]
        slid = jnp.mod(slid + geom.perimeter / 2, geom.perimeter) - geom.perimeter / 2
        penetration = jnp.maximum(jnp.max(-gap), jnp.max(_ground_penetration(geom, pos, rot)))
        broken = ~jnp.all(jnp.isfinite(q)) | (penetration > th.broken_penetration)
        return dict(
            dtheta=yaw_u[-1],
            displacement=pos[-1, :2],  # the push starts at the canonical pose
            initial_sense=sense.astype(jnp.int32),
            slid=jnp.where(touched, slid, 0.0),
            touched=touched,
            contact_lost=lost | ~touched,
            max_penetration=penetration,
            broken=broken,
            at_rest=_rest(pos, yaw_u, dt, th),
            finger_lag=jnp.max(lag),
            finger_off_line=jnp.max(jnp.where(mov, off_line, 0.0)),
            finger_contacts=jnp.max(_separate_contacts(geom, finger_o, radius, th.touch_tol)),
        )

    return jax.lax.map(one, (qpos, start, direction, cmd_travel, moving), batch_size=16)


# ---------------------------------------------------------------------------------------------
# Parallel-jaw pushes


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
    n_frames: how many poses over time the outcome keeps (K).
    """
    if scene.config.pusher != "jaw":
        raise EvtjaxError("push_jaw: expected a parallel-jaw scene (SceneConfig(pusher='jaw'))")
    config = config or PushConfig()
    engine = engine or default_engine()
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
    motion = _Motion(start, direction, host["speed"], gap + distance, config.decel_distance)
    qpos, steps = _run(scene, host, motion, finger_offsets, pose0, engine, config, n_steps)
    frames = np.unique(np.linspace(0, steps - 1, n_frames).round().astype(int))
    args = (
        jnp.asarray(qpos, jnp.float32),
        jnp.asarray(pose0, jnp.float32),
        jnp.asarray(start, jnp.float32),
        jnp.asarray(direction, jnp.float32),
        jnp.asarray(finger_offsets, jnp.float32),
        _geometry(scene),
    )
    static = dict(
        a=scene.slider_qpos,
        pusher_qpos=tuple(int(a) for a in scene.pusher_qpos),
        frames=tuple(int(f) for f in frames),
        radius=r,
        dt=scene.config.solver.timestep,
        th=config.thresholds,
    )
    reduced = _compiled_call(_REDUCERS, "reduce_jaw", _reduce_jaw, static, args)
    return JawOutcome(**reduced)


def _reduce_jaw(
    qpos, pose0, start, direction, offsets, geom, *, a, pusher_qpos, frames, radius, dt, th
):
    """Outcome of parallel-jaw pushes from their qpos trajectories (B, T, nq)."""
    TRACE_COUNTS["reduce_jaw"] += 1

    def one(args):
        q, p0, st, d, off = args
        pos, yaw, rot = _pose_series(q, a)
        yaw_u = p0[2] + _unwrap(yaw, p0[2])
        body = q[:, jnp.array(pusher_qpos)]
        travel = (body - st) @ d
        touched, touch_travel, penetration = [], [], []
        for k in range(2):
            dist, _ = _boundary_distance(geom, _to_object(body + off[k], pos, yaw))
            gap = dist - radius
            contact = gap <= th.touch_tol
            touched.append(jnp.any(contact))
            touch_travel.append(jnp.where(jnp.any(contact), travel[jnp.argmax(contact)], 0.0))
            penetration.append(jnp.max(-gap))
        penetration = jnp.maximum(
            jnp.max(jnp.stack(penetration)), jnp.max(_ground_penetration(geom, pos, rot))
        )
        poses = jnp.concatenate([pos[:, :2], yaw_u[:, None]], axis=1)
        idx = jnp.array(frames)
        return dict(
            pose_start=p0,
            pose_end=poses[-1],
            poses=poses[idx],
            travel=travel[idx],
            dtheta=yaw_u[-1] - p0[2],
            displacement=pos[-1, :2] - p0[:2],
            touched=jnp.stack(touched),
            touch_travel=jnp.stack(touch_travel),
            max_penetration=penetration,
            broken=~jnp.all(jnp.isfinite(q)) | (penetration > th.broken_penetration),
            at_rest=_rest(pos, yaw_u, dt, th),
        )

    return jax.lax.map(one, (qpos, pose0, start, direction, offsets), batch_size=16)


# ---------------------------------------------------------------------------------------------
# Timestep and iteration study (the evidence for SolverConfig's defaults)

STUDY_SETTINGS = ((4e-3, 10), (2e-3, 4), (2e-3, 10), (1e-3, 10), (2e-3, 50))
STUDY_REFERENCE = (0.5e-3, 100)


def solver_study(
    objects: tuple[str, ...] = ("rectangle", "ellipse", "l-shape"),
    settings: tuple[tuple[float, int], ...] = STUDY_SETTINGS,
    reference: tuple[float, int] = STUDY_REFERENCE,
    pressures: tuple[str, ...] = ("pads", "corners"),
) -> list[dict]:
    """Native rollouts of the same pushes under several (timestep s, Newton iterations) and a
    fine reference; one row per setting: steps per 50 mm push at 50 mm/s, and the worst and
    median |Δθ| (deg) (and the worst per speed) and |Δ displacement| (mm) against the reference
    over every object,
    pressure model, speed (30, 150 mm/s) and line offset (-15, -8, 0, 8, 15 mm from the CoM).
    The contact time constant stays 4 ms in every row, so only the discretisation changes."""
    from evtjax.objects import get_object
    from evtjax.scene import SceneConfig, SolverConfig, build_scene

    def outcomes(dt, iterations):
        results = []
        for name in objects:
            spec = get_object(name)
            for pressure in pressures:
                solver = SolverConfig(
                    timestep=dt, iterations=iterations, ls_iterations=max(iterations, 10)
                )
                scene = build_scene(spec, SceneConfig(pressure=pressure, solver=solver))
                contact, direction = study_pushes(scene)
                speeds = np.repeat([0.03, 0.15], len(contact) // 2)
                params = make_params(spec, len(contact), com=[0.0, 0.0], speed=speeds)
                out = push(
                    scene,
                    params,
                    finger_pushes(contact, direction),
                    engine="mujoco",
                    config=dataclasses.replace(PushConfig(), step_bucket=1),
                )
                results.append((np.asarray(out.dtheta), np.asarray(out.displacement)))
        return (np.concatenate([r[0] for r in results]), np.concatenate([r[1] for r in results]))

    ref_theta, ref_disp = outcomes(*reference)
    fast = np.tile(np.repeat([False, True], 5), len(objects) * len(pressures))
    rows = []
    for dt, iterations in (*settings, reference):
        theta, disp = (
            (ref_theta, ref_disp) if (dt, iterations) == reference else outcomes(dt, iterations)
        )
        dtheta = np.degrees(np.abs(theta - ref_theta))
        ddisp = np.linalg.norm(disp - ref_disp, axis=1) * 1e3
        rows.append(
            dict(
                timestep_ms=dt * 1e3,
                iterations=iterations,
                steps_per_push=math.ceil(((0.052 + 2e-3) / 0.05 + PushConfig().settle_time) / dt),
                dtheta_max_deg=float(dtheta.max()),
                dtheta_median_deg=float(np.median(dtheta)),
                dtheta_max_deg_30mm_s=float(dtheta[~fast].max()),
                dtheta_max_deg_150mm_s=float(dtheta[fast].max()),
                disp_max_mm=float(ddisp.max()),
                disp_median_mm=float(np.median(ddisp)),
            )
        )
    return rows


def study_pushes(
    scene: Scene, offsets=(-15e-3, -8e-3, 0.0, 8e-3, 15e-3)
) -> tuple[np.ndarray, np.ndarray]:
    """Pushes along +y from the bottom of the outline, with the line offset by `offsets` m from
    the centroid, twice (for two speeds): contact (2 N, 2) m and direction (2 N, 2).
    The bottom point under the centroid is where a vertical line meets the outline lowest."""
    contact = []
    for dx in offsets:
        x = dx
        ys = _vertical_hits(scene.outline, x)
        contact.append([x, ys.min()])
    contact = np.asarray(contact * 2)
    return contact, np.tile([0.0, 1.0], (len(contact), 1))


def _vertical_hits(outline: np.ndarray, x: float) -> np.ndarray:
    """y of every crossing of the vertical line at x with the closed outline (V, 2)."""
    a, b = outline, np.roll(outline, -1, axis=0)
    ys = []
    for (x0, y0), (x1, y1) in zip(a, b, strict=True):
        if (x0 - x) * (x1 - x) <= 0 and x0 != x1:
            ys.append(y0 + (x - x0) / (x1 - x0) * (y1 - y0))
    return np.asarray(ys)
