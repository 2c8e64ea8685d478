"""Training PushNet (estimate.pushnet) on evtjax's own pushes: procedural objects (never the
library's), random CoMs, frictions and pushes on the quasi-static engine, then Adam on the mean
CoM error after each push, with random rotations and reflections of the whole scene (the
problem is equivariant under both).

    data = generate(key_data, config, progress)    # host: objects, perception, physics
    params, curve = fit(key_fit, data, config, progress)
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from evtjax import procedural
from evtjax.errors import EvtjaxError
from evtjax.estimate.push_sources import physics_push_fn
from evtjax.estimate.pushnet import PushNetConfig, apply, init_params, mask_input, push_features
from evtjax.objects import sample_in_convex_polygon
from evtjax.perception import Camera, perceive
from evtjax.sim.push import make_params
from evtjax.sim.scene import SceneConfig, build_scene

# progress(stage, done, total): "data" counts objects, "train" counts steps.
Progress = Callable[[str, int, int], None]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """How the training set is drawn and the network fitted. SI units.

    objects: procedural objects (the four categories in turn). trials: CoMs and frictions per
    object; pushes: random pushes simulated per trial (a training sequence takes K of them).
    check_trials: trials per object held out (the validation curve and the checkpoint's
    recorded check error). mu_p: U(lo, hi), as com_estimation draws it. centroid_share: of the
    CoMs, this share within 2 mm of the centroid (the lead-block configurations A), the rest
    uniform in the hull shrunk by com_margin. steps, batch, learning_rate: Adam with a cosine
    decay. distance, d_e, theta_e: the pushes, as QP-uniform makes them.
    """

    network: PushNetConfig = PushNetConfig()
    objects: int = 16
    trials: int = 64
    pushes: int = 32
    check_trials: int = 8
    mu_p: tuple[float, float] = (0.05, 1.0)
    centroid_share: float = 0.25
    com_margin: float = 5e-3
    steps: int = 1500
    batch: int = 128
    learning_rate: float = 2e-3
    distance: float = 0.05
    d_e: float = 2e-3
    theta_e: float = math.radians(3.0)
    px_per_m: float = 2000.0
    pressure: str = "pads"

    def __post_init__(self):
        for name in ("objects", "trials", "pushes", "steps", "batch"):
            if getattr(self, name) < 1:
                raise EvtjaxError(f"{name}: expected at least 1, got {getattr(self, name)}")
        if not 0 <= self.check_trials < self.trials:
            raise EvtjaxError(f"check_trials: expected 0 <= it < trials ({self.trials})")
        if self.pushes < self.network.max_pushes:
            raise EvtjaxError(f"pushes: expected at least max_pushes ({self.network.max_pushes})")


@dataclasses.dataclass(frozen=True)
class Dataset:
    """Trials of N pushes each on O objects (numpy). masks (O, P, P); scale (O,) m; trial_object
    (T,) int; com (T, 2) / scale; x (T, N, 7) push features; valid (T, N); check (T,) bool,
    held out."""

    masks: np.ndarray
    scale: np.ndarray
    trial_object: np.ndarray
    com: np.ndarray
    x: np.ndarray
    valid: np.ndarray
    check: np.ndarray

    def subset(self, rows: np.ndarray) -> Dataset:
        pick = dict(trial_object=self.trial_object, com=self.com, x=self.x, valid=self.valid)
        return dataclasses.replace(
            self, **{k: v[rows] for k, v in pick.items()}, check=self.check[rows]
        )


def _coms(key, spec, n: int, config: TrainConfig) -> np.ndarray:
    """(n, 2) m: a share near the centroid (N(0, 1 mm) per axis, clipped to 2 mm), the rest
    uniform in the hull shrunk by com_margin."""
    key_near, key_hull, key_pick = jax.random.split(key, 3)
    near = np.clip(np.asarray(jax.random.normal(key_near, (n, 2))) * 1e-3, -2e-3, 2e-3)
    inner = spec.polygon.convex_hull.buffer(-config.com_margin)
    hull = np.asarray(inner.exterior.coords)[:-1]
    uniform = np.asarray(sample_in_convex_polygon(key_hull, jnp.asarray(hull), n))
    pick = np.asarray(jax.random.uniform(key_pick, (n,))) < config.centroid_share
    return np.where(pick[:, None], near, uniform).astype(float)


def _object_trials(key, spec, config: TrainConfig) -> dict:
    """One object's trials: the mask, and `trials` x `pushes` random pushes on the
    quasi-static engine from perceived contacts (one perception at a random camera pose)."""
    keys = dict(
        zip(
            ("pose", "perceive", "com", "mu", "pick", "offset", "turn"),
            jax.random.split(key, 7),
            strict=True,
        )
    )
    t, n = config.trials, config.pushes
    # Camera pose: rotation U(-pi, pi), sub-pixel offset U(-0.5, 0.5) px, as com_estimation.
    theta, du, dv = np.asarray(jax.random.uniform(keys["pose"], (3,), minval=-1.0, maxval=1.0))
    camera = Camera.fit(
        spec,
        px_per_m=config.px_per_m,
        theta=float(theta * math.pi),
        offset_px=(float(du) / 2, float(dv) / 2),
    )
    contacts = perceive(spec, camera, keys["perceive"], m=64)
    valid = np.flatnonzero(np.asarray(contacts.valid))
    if valid.size == 0:
        raise EvtjaxError(f"{spec.name}: perception found no valid contact")
    com = _coms(keys["com"], spec, t, config)
    mu_p = np.asarray(
        jax.random.uniform(keys["mu"], (t,), minval=config.mu_p[0], maxval=config.mu_p[1])
    )
    # Each push at a valid candidate drawn uniformly, errors uniform within d_e and theta_e.
    pick = valid[np.asarray(jax.random.randint(keys["pick"], (t * n,), 0, valid.size))]
    offset = config.d_e * np.asarray(jax.random.uniform(keys["offset"], (t * n,), minval=-1))
    turn = config.theta_e * np.asarray(jax.random.uniform(keys["turn"], (t * n,), minval=-1))
    params = make_params(spec, t * n, com=np.repeat(com, n, axis=0), mu_p=np.repeat(mu_p, n))
    scene = build_scene(spec, SceneConfig(pressure=config.pressure))
    push_fn = physics_push_fn(scene, params, config.distance, 0.0, "quasistatic")
    p_cmd, n_cmd = np.asarray(contacts.p)[pick], np.asarray(contacts.n)[pick]
    result = push_fn(p_cmd, n_cmd, offset, turn)
    mask, scale = mask_input(spec, config.network.mask_px, config.px_per_m)
    x, ok = push_features(
        p_cmd.reshape(t, n, 2),
        n_cmd.reshape(t, n, 2),
        np.asarray(result.displacement).reshape(t, n, 2),
        np.asarray(result.dtheta).reshape(t, n),
        np.asarray(result.broken).reshape(t, n),
        np.full(t, scale),
    )
    return dict(mask=mask, scale=scale, com=com / scale, x=x, valid=ok)


def generate(key: jax.Array, config: TrainConfig, progress: Progress | None = None) -> Dataset:
    """The training set: `objects` procedural objects, each with its trials (`_object_trials`);
    the last check_trials trials of every object held out."""
    key_objects, key_trials = jax.random.split(key)
    specs = procedural.random_objects(key_objects, config.objects)
    parts = []
    for i, spec in enumerate(specs):
        parts.append(_object_trials(jax.random.fold_in(key_trials, i), spec, config))
        if progress is not None:
            progress("data", i + 1, len(specs))
    t = config.trials
    check = np.tile(np.arange(t) >= t - config.check_trials, len(specs))
    return Dataset(
        masks=np.stack([p["mask"] for p in parts]),
        scale=np.array([p["scale"] for p in parts]),
        trial_object=np.repeat(np.arange(len(specs)), t),
        com=np.concatenate([p["com"] for p in parts]),
        x=np.concatenate([p["x"] for p in parts]),
        valid=np.concatenate([p["valid"] for p in parts]),
        check=check,
    )


# ---------------------------------------------------------------------------------------------
# Fitting


def _rotation(angle, mirror):
    """(B, 2, 2): a reflection of y (mirror, (B,) +-1) then a rotation by angle (B,) rad."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([jnp.stack([c, -s * mirror], -1), jnp.stack([s, c * mirror], -1)], -2)


def _transform_mask(mask, rot):
    """The (P, P) mask of the object moved by rot (2, 2) about O (bilinear, outside zero)."""
    p = mask.shape[0]
    centres = -1.0 + (jnp.arange(p) + 0.5) * 2.0 / p
    x, y = jnp.meshgrid(centres, -centres)  # rows top (y = +1) to bottom
    source = jnp.einsum("ji,hwj->hwi", rot, jnp.stack([x, y], -1))  # rot^-1 = rot^T
    col = (source[..., 0] + 1.0) * p / 2.0 - 0.5
    row = (1.0 - source[..., 1]) * p / 2.0 - 0.5
    return jax.scipy.ndimage.map_coordinates(mask, [row, col], order=1, cval=0.0)


def augment(key, mask, x, com) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The same random rotation U(0, 2 pi) and reflection (p = 1/2) of each trial's mask
    (B, P, P), push features (B, K, 7) and CoM (B, 2); dtheta changes sign under a reflection."""
    key_angle, key_mirror = jax.random.split(key)
    batch = mask.shape[0]
    angle = jax.random.uniform(key_angle, (batch,), maxval=2 * jnp.pi)
    mirror = jnp.where(jax.random.bernoulli(key_mirror, 0.5, (batch,)), -1.0, 1.0)
    rot = _rotation(angle, mirror)

    def move(v):
        return jnp.einsum("bij,bkj->bki", rot, v)

    parts = [
        move(x[..., 0:2]),
        move(x[..., 2:4]),
        move(x[..., 4:6]),
        x[..., 6:7] * mirror[:, None, None],
    ]
    moved_com = jnp.einsum("bij,bj->bi", rot, com)
    return jax.vmap(_transform_mask)(mask, rot), jnp.concatenate(parts, -1), moved_com


def loss_fn(params, mask, x, valid, com) -> jax.Array:
    """Mean over trials and pushes made of |estimate - CoM| / R (smoothed at 1e-3)."""
    estimate = apply(params, mask, x, valid)
    error = jnp.sqrt(jnp.sum((estimate - com[:, None]) ** 2, -1) + 1e-6)
    weight = jnp.cumsum(valid, axis=1) > 0  # from the first push made on
    return jnp.sum(error * weight) / jnp.maximum(jnp.sum(weight), 1)


def sample_batch(
    key, data: dict, batch: int, k: int
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """`batch` trials of the training rows and K of each one's pushes, in a random order."""
    key_rows, key_order = jax.random.split(key)
    rows = jax.random.randint(key_rows, (batch,), 0, data["com"].shape[0])
    n = data["x"].shape[1]
    order = jnp.argsort(jax.random.uniform(key_order, (batch, n)), axis=1)[:, :k]
    x = jnp.take_along_axis(data["x"][rows], order[..., None], axis=1)
    valid = jnp.take_along_axis(data["valid"][rows], order, axis=1)
    return data["masks"][data["trial_object"][rows]], x, valid, data["com"][rows]


def make_step(
    optimizer, batch: int, k: int
) -> Callable[..., tuple[dict, optax.OptState, jax.Array]]:
    """One jitted Adam step on a fresh augmented batch: (params, state, key) -> ..., loss."""

    @jax.jit
    def step(params, opt_state, data, key):
        key_batch, key_augment = jax.random.split(key)
        mask, x, valid, com = sample_batch(key_batch, data, batch, k)
        mask, x, com = augment(key_augment, mask, x, com)
        loss, grads = jax.value_and_grad(loss_fn)(params, mask, x, valid, com)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return step


def _device_data(data: Dataset, rows: np.ndarray) -> dict:
    part = data.subset(rows)
    return {
        "masks": jnp.asarray(data.masks),
        "trial_object": jnp.asarray(part.trial_object),
        "com": jnp.asarray(part.com, jnp.float32),
        "x": jnp.asarray(part.x),
        "valid": jnp.asarray(part.valid),
    }


def check_error(params, data: Dataset, k: int) -> np.ndarray:
    """(K,) m: the mean error after each of the first K pushes (in the stored order) over the
    held-out trials, in metres (the fixed trials of the checkpoint's record)."""
    rows = np.flatnonzero(data.check)
    if rows.size == 0:
        return np.full(k, np.nan)
    obj = data.trial_object[rows]
    estimate = apply(
        params,
        jnp.asarray(data.masks[obj]),
        jnp.asarray(data.x[rows, :k]),
        jnp.asarray(data.valid[rows, :k]),
    )
    scale = data.scale[obj][:, None]
    error = np.linalg.norm(np.asarray(estimate) - data.com[rows][:, None], axis=-1) * scale
    return error.mean(axis=0)


def fit(
    key: jax.Array, data: Dataset, config: TrainConfig, progress: Progress | None = None
) -> tuple[dict, dict]:
    """Adam from He-initialised weights on the training rows. Returns params and the curve:
    dict of step (S,), train loss (S,) (R units, mean of the last 50 steps) and the check
    error after K pushes (m) every 100 steps, with the seconds spent."""
    key_init, key_steps = jax.random.split(key)
    net = config.network
    params = init_params(key_init, net)
    schedule = optax.cosine_decay_schedule(config.learning_rate, config.steps, alpha=0.05)
    optimizer = optax.adam(schedule)
    opt_state = optimizer.init(params)
    train = _device_data(data, np.flatnonzero(~data.check))
    step = make_step(optimizer, config.batch, net.max_pushes)
    curve = {"step": [], "train_loss": [], "check_step": [], "check_error_mm": []}
    losses = []
    t0 = time.perf_counter()
    for i in range(config.steps):
        params, opt_state, loss = step(params, opt_state, train, jax.random.fold_in(key_steps, i))
        losses.append(float(loss))
        if (i + 1) % 50 == 0 or i + 1 == config.steps:
            curve["step"].append(i + 1)
            curve["train_loss"].append(float(np.mean(losses[-50:])))
        if (i + 1) % 250 == 0 or i + 1 == config.steps:
            curve["check_step"].append(i + 1)
            curve["check_error_mm"].append(
                float(check_error(params, data, net.max_pushes)[-1] * 1e3)
            )
        if progress is not None:
            progress("train", i + 1, config.steps)
    curve["seconds"] = time.perf_counter() - t0
    return params, curve


def check_set(data: Dataset, k: int) -> dict:
    """The held-out trials as arrays (first K pushes, in metres where a length), saved beside
    a checkpoint so a test can recompute its recorded check error without simulating."""
    rows = np.flatnonzero(data.check)
    obj = data.trial_object[rows]
    return {
        "masks": data.masks[obj],
        "x": data.x[rows, :k],
        "valid": data.valid[rows, :k],
        "com": data.com[rows] * data.scale[obj][:, None],
        "scale": data.scale[obj],
    }


def check_set_error(params, check: dict) -> np.ndarray:
    """(K,) m, the mean error after each push on a saved check set (`check_set`)."""
    estimate = apply(
        params, jnp.asarray(check["masks"]), jnp.asarray(check["x"]), jnp.asarray(check["valid"])
    )
    estimate = np.asarray(estimate, float) * np.asarray(check["scale"])[:, None, None]
    return np.linalg.norm(estimate - np.asarray(check["com"])[:, None], axis=-1).mean(axis=0)


def train(
    key: jax.Array, config: TrainConfig, progress: Progress | None = None
) -> tuple[dict, dict, dict, dict]:
    """generate, then fit. Returns params, the curve, the check set and the record for the
    checkpoint's JSON (config, data volume, times, check errors after each push and of the
    centroid guess, parameter count)."""
    key_data, key_fit = jax.random.split(key)
    t0 = time.perf_counter()
    data = generate(key_data, config, progress)
    data_seconds = time.perf_counter() - t0
    params, curve = fit(key_fit, data, config, progress)
    k = config.network.max_pushes
    check = check_set(data, k)
    error = check_set_error(params, check)
    record = {
        "train": {
            **{
                f.name: getattr(config, f.name)
                for f in dataclasses.fields(config)
                if f.name != "network"
            },
        },
        "simulated_pushes": int(data.x.shape[0] * data.x.shape[1]),
        "broken_pushes": int((~data.valid).sum()),
        "data_seconds": round(data_seconds, 1),
        "fit_seconds": round(curve["seconds"], 1),
        "parameters": int(sum(np.size(v) for v in params.values())),
        "check_trials": int(check["com"].shape[0]),
        "check_error_mm": [round(float(e) * 1e3, 4) for e in error],
        "check_centroid_error_mm": round(
            float(np.linalg.norm(check["com"], axis=-1).mean()) * 1e3, 4
        ),
    }
    return params, curve, check, record
