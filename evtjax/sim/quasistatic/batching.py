"""The device call of a rollout: the scene's supports and outline padded, the trials padded to a
handful of batch sizes and split over the local devices, and the rollout compiled once per
shape and static settings, so that objects, batch sizes and push lengths share compiles."""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.sim.compiled import compiled_call
from evtjax.sim.config import OutcomeThresholds, PushConfig, QuasistaticConfig
from evtjax.sim.quasistatic.contact import device_outline
from evtjax.sim.quasistatic.supports import device_supports, support_points
from evtjax.sim.scene import Scene

EXECUTABLES: dict = {}  # compiled rollouts, by static arguments and input signature

# Trials per group of the finger rollout: the two-wall solve runs for a whole group at the steps
# where one of its trials needs it, so smaller groups run it less (docs/speed.md, "The
# quasi-static engine").
GROUP = 64


class Settings(NamedTuple):
    """What a rollout's program is compiled for (static): the finger radius (m), the engine's
    configuration as the rollout sees it and the outcome thresholds."""

    radius: float
    qs: QuasistaticConfig
    th: OutcomeThresholds


def step_count(travel: np.ndarray, qs: QuasistaticConfig) -> int:
    """Steps the longest travel (B,) m takes."""
    return int(np.ceil(float(np.max(travel)) / qs.step)) + 1


def batch_rows(batch: int) -> int:
    """The batch a rollout of `batch` trials runs at: 32, 64, then multiples of GROUP, so that
    a handful of shapes serve every batch size. Nothing smaller than 32: a plan's second pushes
    (a few trials) then share the first pushes' compile, for a little more time per call
    (docs/speed.md)."""
    if batch > GROUP:
        return GROUP * -(-batch // GROUP)
    return max(32, 1 << (batch - 1).bit_length())


def run_rollout(name, rollout, scene: Scene, config: PushConfig, trials, segments, steps, qs):
    """rollout(supports, trials, segments, outline, steps, settings=...) on the device: the
    scene's supports and outline (padded, `device_supports` and `device_outline`), the trials
    (a NamedTuple of (B, ...) arrays, float32) and their search segments (B, ...) int32, padded
    to `batch_rows` by repeating the last trial, and `steps` (data). Compiled once per shape
    and static settings (qs: the configuration the rollout sees). Returns the rollout's dict
    of (B, ...) arrays."""
    batch = len(trials[0])
    rows = batch_rows(batch)
    pad = lambda x, dtype: jnp.asarray(geometry.repeat_last(x, rows), dtype)  # noqa: E731
    args = (
        device_supports(support_points(scene, qs.uniform_n)),
        type(trials)(*(pad(x, jnp.float32) for x in trials)),
        pad(segments, jnp.int32),
        device_outline(scene),
        steps,
    )
    settings = Settings(radius=scene.config.finger_radius, qs=qs, th=config.thresholds)
    out = on_all_devices(name, rollout, dict(settings=settings), args, batched=(1, 2))
    return {k: v[:batch] for k, v in out.items()}


def on_all_devices(name, fn, static, args, batched):
    """fn(*args, **static) compiled once per signature, the arguments at positions `batched`
    (pytrees of (B, ...) arrays) split over all local devices (on a CPU, its cores where the
    command asked XLA for one device each) by shard_map, so each device runs its own scan and
    its own batch-level conditions; the batch padded to a multiple of the device count by
    repeating its last trial."""
    devices = jax.local_devices()
    batch = int(jax.tree_util.tree_leaves(args[batched[0]])[0].shape[0])
    if len(devices) == 1:
        return compiled_call(EXECUTABLES, name, fn, static, args)
    padded = len(devices) * -(-batch // len(devices))
    idx = np.minimum(np.arange(padded), batch - 1)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    split, whole = jax.sharding.PartitionSpec("batch"), jax.sharding.PartitionSpec()
    specs = tuple(
        jax.tree_util.tree_map(lambda _, s=split if i in batched else whole: s, a)
        for i, a in enumerate(args)
    )
    placed = tuple(
        jax.tree_util.tree_map(lambda x: x[idx], a) if i in batched else a
        for i, a in enumerate(args)
    )

    def sharded(*a, **kw):
        return jax.shard_map(
            functools.partial(fn, **kw), mesh=mesh, in_specs=specs, out_specs=split, check_vma=False
        )(*a)

    out = compiled_call(EXECUTABLES, name + "_sharded", sharded, static, placed)
    return {k: v[:batch] for k, v in out.items()}
