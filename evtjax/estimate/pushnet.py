"""A PushNet-style learned CoM estimator (after the CoM head of Li, Lee and Hsu, RSS 2018),
trained on evtjax's own simulated pushes (estimate.pushnet_train).

Inputs, all in the object frame O divided by the object's scale R (the farthest mask pixel from
the O origin, so every object is O(1)):
- the object's mask from the synthetic camera, resampled to (P, P) over [-R, R]^2 (y up);
- the history of up to K pushes: commanded contact (2,), commanded direction (2,), the observed
  displacement of the O origin (2,) and rotation dtheta (rad), broken pushes masked out.

Network: a two-layer strided CNN on the mask -> a mask embedding; an MLP per push; a GRU over
the pushes, its input the push embedding beside the mask embedding; a linear head on the GRU state
after each push -> the CoM (2,) / R. The estimate after push k sees pushes 1..k only.

Parameters are a flat dict of arrays (names as in the checkpoint npz); the network's sizes
are in PushNetConfig, stored beside it as JSON.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from evtjax.errors import EvtjaxError
from evtjax.estimate.algorithm1 import PushFn
from evtjax.estimate.baselines import PushHistory, uniform_pushes
from evtjax.objects import ObjectSpec, assets_dir
from evtjax.perception import Camera, render_mask
from evtjax.types import Contacts

PUSH_FEATURES = 7  # contact (2), direction (2), displacement (2), dtheta
CHECKPOINT_NAME = "pushnet"  # <name>.npz (parameters) and <name>.json (config and record)


@dataclasses.dataclass(frozen=True)
class PushNetConfig:
    """The network's sizes. mask_px: P, the mask's side. channels: the two conv layers' widths.
    hidden: the width of every embedding and of the GRU state. max_pushes: K, the history length
    it is trained on (it runs on any length)."""

    mask_px: int = 32
    channels: tuple[int, int] = (8, 16)
    hidden: int = 64
    max_pushes: int = 8

    def __post_init__(self):
        if self.mask_px % 4 or self.mask_px < 8:
            raise EvtjaxError(f"mask_px: expected a multiple of 4, at least 8, got {self.mask_px}")
        if self.hidden < 1 or min(self.channels) < 1:
            raise EvtjaxError("pushnet: expected positive layer widths")


# ---------------------------------------------------------------------------------------------
# Inputs


def mask_input(
    spec: ObjectSpec, mask_px: int = 32, px_per_m: float = 2000.0
) -> tuple[np.ndarray, float]:
    """The object's mask from the synthetic camera (at the pose of O, `px_per_m`), resampled to
    (mask_px, mask_px) float32 fractions over [-R, R]^2 in O, row 0 at y = +R; and R (m)."""
    camera = Camera.fit(spec, px_per_m=px_per_m)
    mask = render_mask(spec, camera)
    v, u = np.nonzero(mask)
    points = camera.q_to_object(Camera.image_to_q(np.stack([u, v], 1).astype(float)))
    scale = float(np.max(np.linalg.norm(points, axis=1))) + 0.5 / px_per_m
    # Oversample 4x by an exact affine warp (O is axis-aligned in this camera), then average.
    fine = 4 * mask_px
    step = 2 * scale / fine  # m per fine pixel
    u0, v0 = camera.origin_px
    s = px_per_m * step
    warp = np.array(
        [
            [s, 0.0, u0 + px_per_m * (-scale + step / 2)],
            [0.0, s, v0 - px_per_m * (scale - step / 2)],
        ]
    )
    fine_mask = cv2.warpAffine(
        mask.astype(np.float32),
        warp,
        (fine, fine),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderValue=0.0,
    )
    coarse = cv2.resize(fine_mask, (mask_px, mask_px), interpolation=cv2.INTER_AREA)
    return coarse.astype(np.float32), scale


def push_features(
    contact, direction, displacement, dtheta, broken, scale
) -> tuple[np.ndarray, np.ndarray]:
    """(..., K, 7) float32 inputs and (..., K) valid from (..., K, 2) commanded contacts (m) and
    directions, displacements (m), dtheta (rad), broken; lengths divided by `scale` (m, (...,)).
    A broken or non-finite push is not valid (its features are zeros)."""
    scale = np.asarray(scale, float)[..., None, None]
    x = np.concatenate(
        [
            np.asarray(contact) / scale,
            np.asarray(direction),
            np.asarray(displacement) / scale,
            np.asarray(dtheta)[..., None],
        ],
        axis=-1,
    )
    valid = ~np.asarray(broken, bool) & np.all(np.isfinite(x), axis=-1)
    return np.where(valid[..., None], x, 0.0).astype(np.float32), valid


# ---------------------------------------------------------------------------------------------
# The network


def _dense(key, n_in, n_out):
    w = jax.random.normal(key, (n_in, n_out)) * math.sqrt(2.0 / n_in)
    return w, jnp.zeros(n_out)


# Jitted: run eagerly, each random draw and scaling compiled on its own (about 10 s on a CPU).
@functools.partial(jax.jit, static_argnames=("config",))
def init_params(key: jax.Array, config: PushNetConfig = PushNetConfig()) -> dict:
    """He-initialised weights (the GRU's Glorot-like), biases zero, the head near zero (so an
    untrained network guesses the centroid)."""
    names = ("conv1", "conv2", "mask", "push1", "push2", "gru_x", "gru_h", "head")
    keys = dict(zip(names, jax.random.split(key, len(names)), strict=True))
    c1, c2 = config.channels
    h = config.hidden
    side = config.mask_px // 4
    p = {}
    p["conv1/w"] = jax.random.normal(keys["conv1"], (3, 3, 1, c1)) * math.sqrt(2.0 / 9)
    p["conv1/b"] = jnp.zeros(c1)
    p["conv2/w"] = jax.random.normal(keys["conv2"], (3, 3, c1, c2)) * math.sqrt(2.0 / (9 * c1))
    p["conv2/b"] = jnp.zeros(c2)
    p["mask/w"], p["mask/b"] = _dense(keys["mask"], side * side * c2, h)
    p["push1/w"], p["push1/b"] = _dense(keys["push1"], PUSH_FEATURES, h)
    p["push2/w"], p["push2/b"] = _dense(keys["push2"], h, h)
    # GRU gates (update, reset, candidate) side by side.
    p["gru_x/w"] = jax.random.normal(keys["gru_x"], (2 * h, 3 * h)) / math.sqrt(2 * h)
    p["gru_h/w"] = jax.random.normal(keys["gru_h"], (h, 3 * h)) / math.sqrt(h)
    p["gru/b"] = jnp.zeros(3 * h)
    p["head/w"] = jax.random.normal(keys["head"], (h, 2)) * 1e-3
    p["head/b"] = jnp.zeros(2)
    return {k: jnp.asarray(v, jnp.float32) for k, v in p.items()}


def _conv(x, w, b):
    y = jax.lax.conv_general_dilated(
        x, w, window_strides=(2, 2), padding="SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )
    return jax.nn.relu(y + b)


def mask_embedding(params: dict, mask: jax.Array) -> jax.Array:
    """(B, P, P) mask fractions -> (B, hidden)."""
    x = _conv(mask[..., None], params["conv1/w"], params["conv1/b"])
    x = _conv(x, params["conv2/w"], params["conv2/b"])
    return jax.nn.relu(x.reshape(x.shape[0], -1) @ params["mask/w"] + params["mask/b"])


def apply(params: dict, mask: jax.Array, pushes: jax.Array, valid: jax.Array) -> jax.Array:
    """The CoM / R after each push, (B, K, 2), from masks (B, P, P), push features (B, K, 7) and
    valid (B, K). A push that is not valid leaves the state (and the estimate) as it was."""
    m = mask_embedding(params, mask)
    e = jax.nn.relu(pushes @ params["push1/w"] + params["push1/b"])
    e = jax.nn.relu(e @ params["push2/w"] + params["push2/b"])
    hidden = m.shape[-1]

    def step(h, inputs):
        e_k, valid_k = inputs
        gx = jnp.concatenate([e_k, m], axis=-1) @ params["gru_x/w"] + params["gru/b"]
        gh = h @ params["gru_h/w"]
        z = jax.nn.sigmoid(gx[:, :hidden] + gh[:, :hidden])
        r = jax.nn.sigmoid(gx[:, hidden : 2 * hidden] + gh[:, hidden : 2 * hidden])
        c = jnp.tanh(gx[:, 2 * hidden :] + r * gh[:, 2 * hidden :])
        h_new = jnp.where(valid_k[:, None], (1 - z) * h + z * c, h)
        return h_new, h_new

    h0 = jnp.zeros((m.shape[0], hidden))
    _, hs = jax.lax.scan(step, h0, (jnp.swapaxes(e, 0, 1), jnp.swapaxes(valid, 0, 1)))
    return jnp.swapaxes(hs, 0, 1) @ params["head/w"] + params["head/b"]


def count_params(params: dict) -> int:
    return int(sum(np.size(v) for v in params.values()))


# ---------------------------------------------------------------------------------------------
# Checkpoints


def save_checkpoint(directory: Path, params: dict, config: PushNetConfig, record: dict) -> Path:
    """<directory>/pushnet.npz (parameters) and pushnet.json (the network config and `record`:
    how it was trained and what it measured). Returns the npz path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    npz = directory / f"{CHECKPOINT_NAME}.npz"
    np.savez(npz, **{k: np.asarray(v) for k, v in params.items()})
    meta = {"config": dataclasses.asdict(config), **record}
    (directory / f"{CHECKPOINT_NAME}.json").write_text(json.dumps(meta, indent=2) + "\n")
    return npz


def shipped_checkpoint() -> Path:
    """The folder of the checkpoint that ships in the package (assets/pushnet)."""
    return assets_dir() / "pushnet"


def load_checkpoint(directory: Path | None = None) -> tuple[dict, PushNetConfig, dict]:
    """(params, config, the JSON record) from a folder written by save_checkpoint (default the
    shipped one)."""
    directory = shipped_checkpoint() if directory is None else Path(directory)
    npz, meta_path = directory / f"{CHECKPOINT_NAME}.npz", directory / f"{CHECKPOINT_NAME}.json"
    if not npz.is_file() or not meta_path.is_file():
        raise EvtjaxError(f"{directory}: no PushNet checkpoint ({npz.name} and {meta_path.name})")
    meta = json.loads(meta_path.read_text())
    raw = meta["config"]
    config = PushNetConfig(**{**raw, "channels": tuple(raw["channels"])})
    with np.load(npz) as data:
        params = {k: jnp.asarray(data[k], jnp.float32) for k in data.files}
    shapes = {k: tuple(v.shape) for k, v in init_params(jax.random.key(0), config).items()}
    got = {k: tuple(v.shape) for k, v in params.items()}
    if got != shapes:
        raise EvtjaxError(f"{npz}: parameters {got}, expected for its config {shapes}")
    return params, config, meta


# ---------------------------------------------------------------------------------------------
# Running it on trials


@dataclasses.dataclass(frozen=True)
class PushNetRecord(PushHistory):
    """Per trial and push count (B, K, ...) numpy arrays, index k after k + 1 pushes (the pushes
    as PushHistory, in the order fed, so the QP baselines' summaries and columns read it).

    estimate (B, K, 2) m; error (B, K) m; n_used (B, K) valid pushes seen; centroid_error (B,)
    m, the error of guessing the outline's centroid (the O origin)."""

    estimate: np.ndarray
    error: np.ndarray
    n_used: np.ndarray
    centroid_error: np.ndarray


@functools.partial(jax.jit)
def _predict(params, mask, pushes, valid):
    return apply(params, mask, pushes, valid)


def estimate_batch(
    params, config: PushNetConfig, spec: ObjectSpec, pushes: dict
) -> tuple[np.ndarray, np.ndarray]:
    """(B, K, 2) m, the CoM after each of the K pushes of `pushes` (uniform_pushes' arrays)."""
    mask, scale = mask_input(spec, config.mask_px)
    batch = pushes["contact"].shape[0]
    x, valid = push_features(
        pushes["contact"],
        pushes["direction"],
        pushes["displacement"],
        pushes["dtheta"],
        pushes["broken"],
        np.full(batch, scale),
    )
    masks = jnp.broadcast_to(jnp.asarray(mask), (batch, *mask.shape))
    out = _predict(params, masks, jnp.asarray(x), jnp.asarray(valid))
    return np.asarray(out, float) * scale, valid


def run_pushnet(
    spec: ObjectSpec,
    contacts: Contacts,
    com: np.ndarray,
    push_fn: PushFn,
    key: jax.Array,
    pushes: int = 8,
    d_e: float = 2e-3,
    theta_e: float = math.radians(3.0),
    checkpoint: tuple | None = None,
) -> PushNetRecord:
    """PushNet on B trials: `pushes` random pushes sampled as QP-uniform samples them
    (baselines.uniform_pushes), fed in a random order, the estimate after each. com: (B, 2) m,
    the true CoM (for the error only). checkpoint: load_checkpoint()'s (params, config, meta)
    (default the shipped one)."""
    params, config, _ = checkpoint if checkpoint is not None else load_checkpoint()
    com = np.asarray(com, dtype=float)
    batch = com.shape[0]
    key_phase, key_errors, key_order = jax.random.split(key, 3)
    made = uniform_pushes(contacts, push_fn, key_phase, key_errors, pushes, d_e, theta_e)
    # Perimeter order would make the first pushes neighbours: a random order spreads them.
    order = np.argsort(np.asarray(jax.random.uniform(key_order, (batch, pushes))), axis=1)
    made = {
        k: np.take_along_axis(v, order.reshape(order.shape + (1,) * (v.ndim - 2)), 1)
        for k, v in made.items()
    }
    estimate, valid = estimate_batch(params, config, spec, made)
    return PushNetRecord(
        estimate=estimate,
        error=np.linalg.norm(estimate - com[:, None], axis=-1),
        n_used=np.cumsum(valid, axis=1),
        centroid_error=np.linalg.norm(com, axis=-1),
        **made,
    )
