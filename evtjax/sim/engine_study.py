"""Engine agreement (`evtjax bench engines`): the same single-finger pushes on native MuJoCo and the
quasi-static engine (each limit surface), their senses and rotations compared, and where they
disagree, which one the MVT sides with."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from shapely.geometry import Polygon

from evtjax import geometry, voting
from evtjax.objects import PAPER_OBJECTS, get_object, sample_in_convex_polygon
from evtjax.sim.config import LIMIT_SURFACES, PushConfig, QuasistaticConfig
from evtjax.sim.push import finger_pushes, make_params, push
from evtjax.sim.scene import SceneConfig, build_scene

COM_MARGIN = 3e-3  # m, CoMs keep this far inside the hull (as the studies' default)
CORNER_MARGIN = 6e-3  # m, contacts keep this far along the outline from corners
SENSE_MIN_DEG = 0.05  # the outcome's own threshold: smaller rotations have no sign


@dataclasses.dataclass(frozen=True)
class AgreementPushes:
    """B pushes in O: contact (B, 2) m and inward normal (B, 2), direction (B, 2), com (B, 2) m,
    mu_p (B,)."""

    contact: np.ndarray
    normal: np.ndarray
    direction: np.ndarray
    com: np.ndarray
    mu_p: np.ndarray


def agreement_pushes(spec, n: int, key: jax.Array, max_angle: float) -> AgreementPushes:
    """n pushes on spec: contacts uniform over its admissible outline, directions uniform within
    max_angle (rad) of the normal, mu_p U[0.1, 1.0], CoMs uniform in the hull shrunk by
    COM_MARGIN."""
    k_arc, k_angle, k_mu, k_com = jax.random.split(key, 4)
    arcs = spec.admissible_arc(CORNER_MARGIN)
    s = arcs[np.asarray(jax.random.randint(k_arc, (n,), 0, len(arcs)))]
    contact, normal, _ = spec.boundary.at(s)
    angle = np.asarray(jax.random.uniform(k_angle, (n,), minval=-max_angle, maxval=max_angle))
    mu_p = np.asarray(jax.random.uniform(k_mu, (n,), minval=0.1, maxval=1.0), dtype=float)
    shrunk = Polygon(spec.hull).buffer(-COM_MARGIN).exterior.coords
    hull = geometry.counter_clockwise(np.asarray(shrunk)[:-1])
    com = np.asarray(sample_in_convex_polygon(k_com, jnp.asarray(hull), n), dtype=float)
    return AgreementPushes(contact, normal, geometry.rotate(normal, angle), com, mu_p)


def mvt_senses(pushes: AgreementPushes) -> np.ndarray:
    """(B,) int, the sense the MVT gives each push (0: the deciding ray meets the CoM)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    vote = jax.vmap(voting.mvt_vote)(
        jnp.arctan(f32(pushes.mu_p)),
        f32(pushes.normal),
        f32(pushes.contact),
        f32(pushes.direction),
        f32(pushes.com),
    )
    return np.asarray(vote)


def engine_agreement(
    objects: tuple[str, ...] = PAPER_OBJECTS,
    n_per_object: int = 200,
    seed: int = 0,
    max_angle_deg: float = 40.0,
    pressure: str = "pads",
    progress_fn=None,
) -> dict:
    """Runs the same pushes on native MuJoCo and the quasi-static engine with each limit
    surface and compares them. Returns {"pushes": N, "exact": ..., "ellipsoid": ...} (native
    against each surface), "ellipsoid_vs_exact" (the approximation against the exact surface)
    and "per_object" (the same per object); each a `_compare` summary."""
    key = jax.random.PRNGKey(seed)
    pairs = {"exact": [], "ellipsoid": [], "ellipsoid_vs_exact": []}
    per_object = {}
    for i, name in enumerate(objects):
        spec = get_object(name)
        scene = build_scene(spec, SceneConfig(pressure=pressure))
        pushes = agreement_pushes(
            spec, n_per_object, jax.random.fold_in(key, i), math.radians(max_angle_deg)
        )
        params = make_params(spec, n_per_object, com=pushes.com, mu_p=pushes.mu_p)
        fp = finger_pushes(pushes.contact, pushes.direction)
        vote = mvt_senses(pushes)
        out = {"native": push(scene, params, fp, engine="mujoco")}
        for ls in LIMIT_SURFACES:
            config = PushConfig(quasistatic=QuasistaticConfig(limit_surface=ls))
            out[ls] = push(scene, params, fp, engine="quasistatic", config=config)
        these = {
            "exact": _pair(out["native"], out["exact"], vote),
            "ellipsoid": _pair(out["native"], out["ellipsoid"], vote),
            "ellipsoid_vs_exact": _pair(out["exact"], out["ellipsoid"], vote),
        }
        per_object[name] = {k: _compare(v) for k, v in these.items()}
        for k, v in these.items():
            pairs[k].append(v)
        if progress_fn is not None:
            progress_fn(i + 1, len(objects), name)
    summary = {"pushes": n_per_object * len(objects), "per_object": per_object}
    for k, rows in pairs.items():
        summary[k] = _compare({f: np.concatenate([r[f] for r in rows]) for f in rows[0]})
    return summary


def _pair(a, b, vote) -> dict:
    """Two engines' outcomes of the same pushes (a: the reference), and the MVT's senses."""
    return dict(
        a_dtheta=np.degrees(np.asarray(a.dtheta, dtype=float)),
        b_dtheta=np.degrees(np.asarray(b.dtheta, dtype=float)),
        a_sense=np.asarray(a.initial_sense),
        b_sense=np.asarray(b.initial_sense),
        a_broken=np.asarray(a.broken),
        b_broken=np.asarray(b.broken),
        vote=vote,
    )


def _compare(p: dict) -> dict:
    """Agreement of engine b with engine a over the pushes neither broke: initial sense and the
    sign of dtheta (where both turned at least SENSE_MIN_DEG), |dtheta difference| median and
    90th percentile (deg), and among the pushes whose initial senses differ, how many of each
    engine's senses equal the MVT's."""
    ok = ~(p["a_broken"] | p["b_broken"])
    differ = ok & (p["a_sense"] != p["b_sense"])
    turned = (
        ok & (np.abs(p["a_dtheta"]) >= SENSE_MIN_DEG) & (np.abs(p["b_dtheta"]) >= SENSE_MIN_DEG)
    )
    diff = np.abs(p["a_dtheta"] - p["b_dtheta"])[ok]
    same_sign = np.sign(p["a_dtheta"]) == np.sign(p["b_dtheta"])
    return {
        "compared": int(ok.sum()),
        "a_broken": int(p["a_broken"].sum()),
        "b_broken": int(p["b_broken"].sum()),
        "sense_agree": int((ok & ~differ).sum()),
        "dtheta_sign_compared": int(turned.sum()),
        "dtheta_sign_agree": int((turned & same_sign).sum()),
        "dtheta_diff_deg_median": float(np.median(diff)) if diff.size else math.nan,
        "dtheta_diff_deg_p90": float(np.percentile(diff, 90)) if diff.size else math.nan,
        "sense_disagree": int(differ.sum()),
        "disagree_a_with_mvt": int((differ & (p["a_sense"] == p["vote"])).sum()),
        "disagree_b_with_mvt": int((differ & (p["b_sense"] == p["vote"])).sum()),
    }
