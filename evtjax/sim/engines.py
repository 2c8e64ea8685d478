"""The one place that talks to MuJoCo rollouts: (B,) per-trial models, initial states and controls →
(B, T, nq) qpos trajectories and (B, T, 2) contact loads, through native MuJoCo (mujoco.rollout on
all cores) or MJX.

Both engines run the same MJCF with the same solver settings and differ only in where the steps
happen. Per-trial quantities live in model fields (body mass/ipos/inertia and the constants that
mj_setConst derives from them, pair friction, jaw finger offsets), so MJX compiles once per scene,
batch size and step count. MJX vmaps over a dict of those fields with a leading batch axis (the
model's in_axes, applied with tree_replace inside the vmapped function), shards the batch over all
local JAX devices and runs batches larger than PushConfig.max_chunk in equal chunks; native MuJoCo
runs one MjModel per trial through mujoco.rollout.

The loads of a step are the total normal force on the slider from the ground and from the
finger(s), N, from the solver's forces of that step: native MuJoCo reads them from the scene's
contact sensors (mujoco.rollout returns sensordata, not the solver's arrays); MJX runs the model
without them (its JAX backend has no body-matching contact sensors) and sums efc_force over its
fixed-size contact array inside the scan.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import weakref

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from evtjax import progress
from evtjax.errors import EvtjaxError
from evtjax.sim.compiled import TRACE_COUNTS, compiled_call
from evtjax.sim.config import MUJOCO_ENGINES, PushConfig
from evtjax.sim.scene import Scene, without_load_sensors

# Native MuJoCo's sub-batch while a progress bar listens: this many trials per thread (a 50 mm
# push is 1-3 s of one core).
PROGRESS_PUSHES_PER_THREAD = 4


def default_engine() -> str:
    """The engine to use here: "mujoco" on a CPU-only machine (native rollout is several times
    faster there, see `evtjax bench physics`), "mjx" where JAX has an accelerator."""
    return "mujoco" if jax.default_backend() == "cpu" else "mjx"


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
    "body_gravcomp",
)


def ground_load_factor(scene: Scene, engine: str) -> float:
    """How many times its weight the slider presses on the ground on this engine
    (SolverConfig.ground_load_factor on native MuJoCo; 1 on MJX: under the 50-fold load MJX's
    slider dropped 0.5-1.5 mm into the ground during pushes, at 30 and 150 mm/s, where native
    MuJoCo's stayed within 0.01 mm of its rest height; a 1 mm ground margin did not help)."""
    return scene.config.solver.ground_load_factor if engine == "mujoco" else 1.0


def _principal_inertia(inertia: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3, 3) inertia → principal moments (3,) and the quaternion (4,) of the principal axes."""
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] = -axes[:, 0]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, axes.ravel())
    return moments, quat


def trial_models(
    scene: Scene, params: dict, finger_offsets: np.ndarray | None, engine: str = "mujoco"
) -> list[mujoco.MjModel]:
    """One MjModel per trial with its true parameters and recomputed derived constants, for
    `engine` (its ground load factor)."""
    b = scene.slider_body
    factor = ground_load_factor(scene, engine)
    models = []
    data = mujoco.MjData(scene.model)
    for i in range(len(params["mass"])):
        m = mujoco.MjModel.__copy__(scene.model)
        m.body_mass[b] = params["mass"][i]
        m.body_ipos[b] = [*params["com"][i], params["com_height"][i]]
        m.body_inertia[b], m.body_iquat[b] = _principal_inertia(params["inertia"][i])
        m.pair_friction[scene.finger_pairs, :2] = params["mu_p"][i]
        # The ground carries `factor` x the weight, at mu_g / factor: the same friction force.
        m.body_gravcomp[b] = 1.0 - factor
        m.pair_friction[scene.ground_pairs, :2] = params["mu_g"][i] / factor
        if finger_offsets is not None:
            m.geom_pos[scene.finger_geoms, :2] = finger_offsets[i]
        # Mass and inertia feed body/dof invweight0 (constraint softness) and dof_M0.
        mujoco.mj_setConst(m, data)
        models.append(m)
    return models


def simulate(
    scene: Scene,
    models: list[mujoco.MjModel],
    qpos0: np.ndarray,
    qvel0: np.ndarray,
    controls: np.ndarray,
    engine: str,
    config: PushConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Rolls out B trials; returns qpos after every step, (B, T, nq) (float64 native,
    float32 MJX), and each step's loads (B, T, 2): the total normal force (N) on the slider
    from the ground and from the finger(s). Both engines take the same per-trial models and
    the same controls."""
    if engine == "mujoco":
        return _simulate_native(scene, models, qpos0, qvel0, controls, config)
    if engine == "mjx":
        return _simulate_mjx(scene, models, qpos0, qvel0, controls, config)
    raise EvtjaxError(f"engine: expected one of {', '.join(MUJOCO_ENGINES)}, got {engine!r}")


def _simulate_native(
    scene, models, qpos0, qvel0, controls, config
) -> tuple[np.ndarray, np.ndarray]:
    """qpos (B, T, nq) and loads (B, T, 2) of native MuJoCo's threaded rollouts."""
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
    loads = np.empty((len(models), controls.shape[1], 2))
    # Each trial is rolled out on its own, so sub-batches change nothing but how often a
    # progress bar hears of them (a few pushes per thread: every few seconds).
    step = min(config.native_chunk, PROGRESS_PUSHES_PER_THREAD * threads)
    step = step if progress.listening() else config.native_chunk
    for lo in range(0, len(models), step):
        hi = min(lo + step, len(models))
        t0 = time.perf_counter()
        state, sensors = rollout.rollout(models[lo:hi], datas, state0[lo:hi], controls[lo:hi])
        out[lo:hi] = state[..., 1 : 1 + m0.nq]  # FULLPHYSICS: time, qpos, qvel, ...
        # |.|: a sensor may report the force on either body of the pair.
        loads[lo:hi, :, 0] = np.abs(sensors[..., scene.ground_load_slots]).sum(-1)
        loads[lo:hi, :, 1] = np.abs(sensors[..., scene.finger_load_slots]).sum(-1)
        progress.pushes_done(hi - lo, time.perf_counter() - t0)
    return out, loads


# Per scene: the MJX model and the jitted rollout (compiled per batch size and step count).
_MJX_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _mjx_runner(scene: Scene):
    if scene in _MJX_CACHE:
        return _MJX_CACHE[scene]
    with contextlib.redirect_stdout(sys.stderr):  # mjx prints "Failed to import warp" on stdout
        from mujoco import mjx

    base = mjx.put_model(without_load_sensors(scene))  # the loads come from efc_force
    data0 = mjx.make_data(base)  # make_data, not put_data: put_data breaks float64 scans
    pyramidal = scene.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    ground_geom = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    finger_geoms = np.asarray(scene.finger_geoms)

    def loads(d):
        """(2,) N: the step's total normal force on the slider from the ground and the fingers
        (support.contact_force, vectorised over MJX's fixed-size contact array)."""
        con, efc_force = d._impl.contact, d._impl.efc_force
        adr = jnp.maximum(con.efc_address, 0)
        if pyramidal:  # the normal is the sum of the pyramid's 2 (condim - 1) edge forces
            rows = adr[:, None] + np.arange(2 * (int(np.max(con.dim, initial=1)) - 1))[None]
            normal = jnp.sum(efc_force[rows], axis=1)
        else:  # elliptic: the contact's first row is its normal
            normal = efc_force[adr]
        normal = jnp.where(con.efc_address >= 0, normal, 0.0)
        on_ground = jnp.any(con.geom == ground_geom, axis=1)
        on_finger = jnp.any(con.geom[:, :, None] == finger_geoms[None, None], axis=(1, 2))
        return jnp.stack([jnp.sum(normal * on_ground), jnp.sum(normal * on_finger)])

    def rollout_batch(varied: dict, qpos0, qvel0, controls):
        TRACE_COUNTS["mjx_rollout"] += 1

        def one(fields, q0, v0, ctrl):
            m = base.tree_replace(fields)
            d = data0.replace(qpos=q0, qvel=v0)

            def step(d, c):
                d = mjx.step(m, d.replace(ctrl=c))
                return d, (d.qpos, loads(d))

            _, out = jax.lax.scan(step, d, ctrl)
            return out

        return jax.vmap(one)(varied, qpos0, qvel0, controls)

    runner = (base, rollout_batch, {})
    _MJX_CACHE[scene] = runner
    return runner


def _simulate_mjx(scene, models, qpos0, qvel0, controls, config) -> tuple[np.ndarray, np.ndarray]:
    """qpos (B, T, nq) and loads (B, T, 2) of the MJX rollout, in batches."""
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
    out, loads = [], []
    for lo in range(0, batch, chunk):
        idx = np.arange(lo, lo + chunk)
        idx = np.minimum(idx, batch - 1)  # pad the last chunk by repeating its last trial
        args = (
            {k: v[idx] for k, v in varied_all.items()},
            qpos0[idx].astype(dtype),
            qvel0[idx].astype(dtype),
            controls[idx].astype(dtype),
        )
        t0 = time.perf_counter()
        args = jax.device_put(args, sharded)
        qpos, load = compiled_call(executables, "mjx_rollout", rollout_batch, {}, args)
        keep = min(chunk, batch - lo)
        out.append(np.asarray(qpos)[:keep])
        loads.append(np.asarray(load)[:keep])
        progress.pushes_done(keep, time.perf_counter() - t0)
    return np.concatenate(out), np.concatenate(loads)
