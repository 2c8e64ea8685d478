"""Running modified-ZMTEP plans (evtjax.zmtep.planner) with the two-finger pusher
(evtjax.sim.push.push_jaw), and Table I's error summary of the result."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.sim.config import PushConfig, QuasistaticConfig
from evtjax.sim.push import push_jaw
from evtjax.types import JawPush, PushParams
from evtjax.zmtep.planner import Plan, TranslateConfig


@dataclasses.dataclass(frozen=True)
class TranslationResult:
    """Executed plans, (B, ...) numpy; per-push fields have two columns (NaN where a plan has
    a single push).

    pose_end: (B, 3) [x m, y m, θ rad], world = O at the canonical pose.
    translation_error: (B,) m, |final position - target|. rotation_error: (B,) rad, final θ.
    relative_translation: (B, 2) m, per push, how far the object moved relative to the pusher
        from the commanded touch to the end (Table I). relative_rotation: (B, 2) rad, the
        object's rotation over the push (the pusher does not turn).
    touch_asynchrony: (B, 2) m, finger 1's minus finger 0's travel at first touch.
    touched: (B, 2, 2) bool, per push and finger. broken: (B,) bool, any push broken.
    slid: (B, 2, 2) m, per push and finger, how far its contact slid along the outline.
    contact_lost: (B, 2, 2) bool, per push and finger, it lost contact mid-push.
    n_pushes: (B,) int.
    """

    pose_end: np.ndarray
    translation_error: np.ndarray
    rotation_error: np.ndarray
    relative_translation: np.ndarray
    relative_rotation: np.ndarray
    touch_asynchrony: np.ndarray
    touched: np.ndarray
    broken: np.ndarray
    slid: np.ndarray
    contact_lost: np.ndarray
    n_pushes: np.ndarray


def _subset(params: PushParams, index: np.ndarray) -> PushParams:
    return jax.tree.map(lambda x: jnp.asarray(x)[index], params)


def execute_plans(
    scene,
    params: PushParams,
    plans: list[Plan],
    *,
    asynchrony=0.0,
    engine: str | None = None,
    config: TranslateConfig = TranslateConfig(),
    quasistatic: QuasistaticConfig | None = None,
) -> TranslationResult:
    """Runs B plans with the two-finger pusher, batched over trials push by push; the second
    push starts where the first left the object. The fingers start `config.approach` behind
    their contacts along n_d and move together at each trial's `params.speed`.

    asynchrony: () or (B,) m, how much later finger 1 touches than finger 0 (the failure mode
    of Sec. VII). engine: "mujoco", "mjx" or "quasistatic" (default
    sim.engines.default_engine()); quasistatic: that engine's configuration.
    """
    batch = len(plans)
    asynchrony = np.broadcast_to(np.asarray(asynchrony, dtype=float), (batch,))
    pose = np.zeros((batch, 3))
    nan2 = lambda: np.full((batch, 2), np.nan)  # noqa: E731
    rel_t, rel_r, async_, touched = nan2(), nan2(), nan2(), np.zeros((batch, 2, 2), bool)
    slid, lost = np.full((batch, 2, 2), np.nan), np.zeros((batch, 2, 2), bool)
    broken = np.zeros(batch, bool)
    n_pushes = np.array([len(p.pushes) for p in plans])
    push_config = PushConfig(gap=config.approach, quasistatic=quasistatic or QuasistaticConfig())
    for k in range(int(n_pushes.max())):
        index = np.flatnonzero(n_pushes > k)
        steps = [plans[i].pushes[k] for i in index]
        pushes = JawPush(
            contacts=jnp.asarray(np.stack([s.contacts for s in steps])),
            direction=jnp.asarray(np.stack([s.direction for s in steps])),
            distance=jnp.asarray([s.distance for s in steps]),
            asynchrony=jnp.asarray(asynchrony[index]),
            pose=jnp.asarray(pose[index]),
        )
        out = push_jaw(scene, _subset(params, index), pushes, engine=engine, config=push_config)
        start = pose[index]
        pose[index] = np.asarray(out.pose_end, dtype=float)
        theta0 = start[:, 2]
        d_obj = np.stack([s.direction for s in steps])
        d_world = geometry.rotate(d_obj, theta0)
        hit = np.asarray(out.touched, bool)
        tt = np.asarray(out.touch_travel, dtype=float)
        travel_end = np.asarray(out.travel, dtype=float)[:, -1]
        # Relative to the pusher from the commanded touch (after config.approach of travel, or
        # |asynchrony| more when finger 1 is to touch first): the measured first touch is no
        # reference, a finger that approaches its edge obliquely reads as touching early.
        touch = config.approach + np.maximum(0.0, -asynchrony[index])
        moved = np.asarray(out.displacement, dtype=float)
        rel_t[index, k] = np.linalg.norm(moved - (travel_end - touch)[:, None] * d_world, axis=1)
        rel_r[index, k] = np.asarray(out.dtheta, dtype=float)
        async_[index, k] = np.where(hit.all(1), tt[:, 1] - tt[:, 0], np.nan)
        touched[index, k] = hit
        slid[index, k] = np.asarray(out.slid, dtype=float)
        lost[index, k] = np.asarray(out.contact_lost, bool)
        broken[index] |= np.asarray(out.broken, bool)
    targets = np.stack([p.target for p in plans])
    return TranslationResult(
        pose_end=pose,
        translation_error=np.linalg.norm(pose[:, :2] - targets, axis=1),
        rotation_error=pose[:, 2],
        relative_translation=rel_t,
        relative_rotation=rel_r,
        touch_asynchrony=async_,
        touched=touched,
        broken=broken,
        slid=slid,
        contact_lost=lost,
        n_pushes=n_pushes,
    )


def error_table(categories, result: TranslationResult) -> list[dict]:
    """Table I per object category: mean and std of the translation (mm) and rotation (deg)
    errors relative to the pusher (every push) and against the target (every plan), with N.
    categories: (B,) the category of each trial's object."""
    categories = np.asarray(categories)
    rows = []
    for cat in dict.fromkeys(categories.tolist()):
        m = categories == cat
        rel_t = result.relative_translation[m].ravel() * 1e3
        rel_r = np.degrees(np.abs(result.relative_rotation[m].ravel()))
        rel_t, rel_r = rel_t[np.isfinite(rel_t)], rel_r[np.isfinite(rel_r)]
        tgt_t = result.translation_error[m] * 1e3
        tgt_r = np.degrees(np.abs(result.rotation_error[m]))
        rows.append(
            dict(
                category=cat,
                n_pushes=int(rel_t.size),
                relative_translation_mm=(float(rel_t.mean()), float(rel_t.std())),
                relative_rotation_deg=(float(rel_r.mean()), float(rel_r.std())),
                n_plans=int(m.sum()),
                target_translation_mm=(float(tgt_t.mean()), float(tgt_t.std())),
                target_rotation_deg=(float(tgt_r.mean()), float(tgt_r.std())),
            )
        )
    return rows
