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


# Issue 14's discriminating set: low pusher friction, pushes inside the cone whose ray and the
# contact normal's ray pass on opposite sides of the CoM, so a contact that sticks turns the
# slider one way (the push ray decides, EVT 2) and one that slips turns it the other.
DISCRIMINATING_MU = (0.05, 0.3)
DISCRIMINATING_CONE_SHARE = 0.9  # directions within this share of alpha of the normal
DISCRIMINATING_MIN_ARM = 1e-3  # m, both rays at least this far from the CoM


def discriminating_pushes(spec, n: int, key: jax.Array) -> AgreementPushes:
    """n pushes on spec as `agreement_pushes` draws them, mu_p U[0.05, 0.3] and directions within
    0.9 alpha of the normal, kept where the push ray and the normal ray pass the CoM on opposite
    sides, each at least 1 mm from it (drawn in rounds of 8 n until n are kept)."""
    rows = []
    for k in range(1000):
        draw = agreement_pushes(spec, 8 * n, jax.random.fold_in(key, k), math.pi / 2)
        mu = np.asarray(
            jax.random.uniform(
                jax.random.fold_in(key, 10_000 + k),
                (8 * n,),
                minval=DISCRIMINATING_MU[0],
                maxval=DISCRIMINATING_MU[1],
            )
        )
        turn = geometry.cross(draw.normal, draw.direction)  # sin of the drawn angle
        angle = (
            np.arcsin(np.clip(turn, -1, 1)) * DISCRIMINATING_CONE_SHARE * np.arctan(mu) * 2 / np.pi
        )
        direction = geometry.rotate(draw.normal, angle)
        arm_push = geometry.cross(direction, draw.com - draw.contact)
        arm_normal = geometry.cross(draw.normal, draw.com - draw.contact)
        keep = (arm_push * arm_normal < 0) & (
            np.minimum(np.abs(arm_push), np.abs(arm_normal)) >= DISCRIMINATING_MIN_ARM
        )
        rows += [
            (draw.contact[i], draw.normal[i], direction[i], draw.com[i], mu[i])
            for i in np.flatnonzero(keep)
        ]
        if len(rows) >= n:
            return AgreementPushes(*(np.array(x) for x in zip(*rows[:n], strict=True)))
    raise RuntimeError(f"{spec.name}: fewer than {n} discriminating pushes in 1000 rounds")


def mvt_senses(pushes: AgreementPushes) -> np.ndarray:
    """(B,) int, the sense the MVT gives each push (0: the deciding ray meets the CoM)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    vote = voting.mvt_votes(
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
    discriminating: bool = False,
) -> dict:
    """Runs the same pushes on native MuJoCo and the quasi-static engine with each limit
    surface and compares them (`discriminating`: issue 14's set, `discriminating_pushes`, instead
    of the random one). Returns {"pushes": N, "exact": ..., "ellipsoid": ...} (native
    against each surface), "ellipsoid_vs_exact" (the approximation against the exact surface)
    and "per_object" (the same per object); each a `_compare` summary."""
    key = jax.random.PRNGKey(seed)
    pairs = {"exact": [], "ellipsoid": [], "ellipsoid_vs_exact": []}
    per_object = {}
    for i, name in enumerate(objects):
        spec = get_object(name)
        scene = build_scene(spec, SceneConfig(pressure=pressure))
        key_i = jax.random.fold_in(key, i)
        if discriminating:
            pushes = discriminating_pushes(spec, n_per_object, key_i)
        else:
            pushes = agreement_pushes(spec, n_per_object, key_i, math.radians(max_angle_deg))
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
