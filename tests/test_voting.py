"""The vote and the update rules: closed-form MVT cases and the soundness property of DESIGN.md.

Soundness (pure geometry, no physics): draw the friction half angle alpha, a true normal within
delta of the estimate, an actual contact within d_e along a straight boundary and a push within
theta_e of the estimate, and a CoM ahead of the boundary; let the MVT's three rays vote; apply the
rule for that sense; the CoM must still be kept. N = 20000 per case, seed fixed per case.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from evtjax import voting
from evtjax.types import Band, Line

N = 20_000
D_E = 2e-3
THETA_E = math.radians(3.0)


def test_mvt_closed_form_cases():
    normal = jnp.array([0.0, 1.0])  # pushing up (+y) at the origin
    contact = jnp.zeros(2)
    push = normal
    alpha = math.radians(20)
    # Pushing up left of the CoM (CoM right of the ray, x > 0) turns the body clockwise.
    assert voting.mvt_vote(alpha, normal, contact, push, jnp.array([0.01, 0.05])) == voting.CW
    assert voting.mvt_vote(alpha, normal, contact, push, jnp.array([-0.01, 0.05])) == voting.CCW
    assert voting.mvt_vote(alpha, normal, contact, push, jnp.array([0.0, 0.05])) == 0
    # A push 40 deg off the normal, outside a 20 deg cone: the cone edge decides, not R_p.
    push_off = voting.rotate(normal, math.radians(-40))  # pointing up-right
    decider = voting.deciding_direction(alpha, normal, push_off)
    np.testing.assert_allclose(decider, voting.rotate(normal, -alpha), atol=1e-7)
    # A CoM between R_p and the cone edge: R_p alone would say CCW, the cone edge (and with it
    # R_fr, so two of three rays) says CW, and the MVT follows the majority.
    com = jnp.array([0.03, 0.06])
    m_push = float(voting.moment(contact, push_off, com))
    m_edge = float(voting.moment(contact, decider, com))
    assert m_edge < 0 < m_push
    assert voting.mvt_vote(alpha, normal, contact, push_off, com) == voting.CW


def test_band_edges_hold_every_possible_ray():
    """Every ray with base within d_e and direction within the half angle lies, ahead of the
    contact, inside both edges (checked on points along 200 mm of each ray)."""
    key = jax.random.key(11)
    k_dir, k_base, k_ang = jax.random.split(key, 3)
    n = 2000
    angles = jax.random.uniform(k_dir, (n,), maxval=2 * math.pi)
    est = jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=1)
    half = math.radians(7)
    offsets = jax.random.uniform(k_base, (n, 2), minval=-1, maxval=1) * D_E / math.sqrt(2)
    dirs = voting.rotate(est, jax.random.uniform(k_ang, (n,), minval=-half, maxval=half))
    b = jax.vmap(lambda d: voting.band(jnp.zeros(2), d, half, D_E))(est)
    for t in (0.0, 0.01, 0.05, 0.2):
        points = offsets + t * dirs
        assert bool(jnp.all(voting.moment(b.left.point, b.left.direction, points) <= 1e-12))
        assert bool(jnp.all(voting.moment(b.right.point, b.right.direction, points) >= -1e-12))


def sample_pushes(
    key,
    n,
    delta_max,
    alpha_range,
    theta_e=THETA_E,
    d_e=D_E,
    com_box=(0.0, 0.15),
    worst_normal=False,
):
    """Random single pushes in a local frame: estimated normal +y at the origin, a straight
    boundary perpendicular to the TRUE normal through the actual contact. `worst_normal` puts
    the true normal on a bound (+-delta_max) instead of uniformly within it."""
    keys = jax.random.split(key, 7)
    est = jnp.tile(jnp.array([0.0, 1.0]), (n, 1))
    if worst_normal:
        delta = jnp.full((n,), delta_max)
        side = jnp.where(jax.random.bernoulli(keys[1], shape=(n,)), 1.0, -1.0)
    else:
        delta = jax.random.uniform(keys[0], (n,), maxval=delta_max)
        side = jax.random.uniform(keys[1], (n,), minval=-1, maxval=1)
    normal = voting.rotate(est, delta * side)
    tangent = voting.left_normal(normal)
    nominal_base = jnp.zeros((n, 2))
    contact = (
        nominal_base
        + (d_e * jax.random.uniform(keys[2], (n,), minval=-1, maxval=1))[:, None] * tangent
    )
    push = voting.rotate(est, theta_e * jax.random.uniform(keys[3], (n,), minval=-1, maxval=1))
    alpha = jax.random.uniform(keys[4], (n,), minval=alpha_range[0], maxval=alpha_range[1])
    ahead = jax.random.uniform(keys[5], (n,), minval=com_box[0], maxval=com_box[1])
    across = jax.random.uniform(keys[6], (n,), minval=-0.1, maxval=0.1)
    com = contact + ahead[:, None] * normal + across[:, None] * tangent
    return dict(
        est=est, delta=delta, normal=normal, contact=contact, push=push, alpha=alpha, com=com
    )


@jax.jit
def soundness_failures(s, b: Band):
    """Per sample: the vote, and whether the rule for it cut the true CoM away; for pure
    translations (vote 0 by construction: CoM on the deciding ray), whether the deciding ray
    lies in the band ahead of the contact."""
    vote = jax.vmap(voting.mvt_vote)(s["alpha"], s["normal"], s["contact"], s["push"], s["com"])
    kept = jax.vmap(voting.keeps_point)(b, vote, s["com"])
    decider = jax.vmap(voting.deciding_direction)(s["alpha"], s["normal"], s["push"])
    on_ray = (
        s["contact"][:, None] + jnp.array([0.0, 0.02, 0.08, 0.15])[None, :, None] * decider[:, None]
    )
    in_band = jax.vmap(
        lambda bb, pts: jax.vmap(lambda p: voting.keeps_point(bb, voting.TRANSLATION, p))(pts)
    )(b, on_ray)
    return vote, ~kept, ~jnp.all(in_band, axis=1)


def run_case(seed, variant, delta_max, alpha_range, theta_e=THETA_E, band_fn=None):
    s = sample_pushes(jax.random.key(seed), N, delta_max, alpha_range, theta_e=theta_e)
    if band_fn is None:
        if variant == "band":
            band_fn = jax.vmap(lambda p, e, d: voting.normal_band(p, e, d, D_E, theta_e))
        else:
            band_fn = jax.vmap(lambda p, e, d: voting.push_band(p, e, D_E, theta_e))
    b = band_fn(jnp.zeros((N, 2)), s["est"], s["delta"])
    vote, cut, translation_outside = soundness_failures(s, b)
    return s, np.asarray(vote), np.asarray(cut), np.asarray(translation_outside)


@pytest.mark.parametrize("delta_deg", [1.0, 3.0, 8.0])
def test_band_variant_is_sound_for_any_friction(delta_deg):
    """+C_n holds whatever alpha is, R_p inside or outside the friction cone."""
    _, vote, cut, translation_outside = run_case(
        seed=int(delta_deg * 10),
        variant="band",
        delta_max=math.radians(delta_deg),
        alpha_range=(0.0, math.radians(40)),
    )
    assert np.count_nonzero(vote == 1) > N / 4 and np.count_nonzero(vote == -1) > N / 4
    assert cut.sum() == 0
    assert translation_outside.sum() == 0


def test_evt1_variant_is_sound_when_alpha_exceeds_delta_plus_theta_e():
    delta_max = math.radians(5)
    s, _, cut, translation_outside = run_case(
        seed=7,
        variant="evt1",
        delta_max=delta_max,
        alpha_range=(delta_max + THETA_E + 1e-6, math.radians(40)),
    )
    assert cut.sum() == 0
    assert translation_outside.sum() == 0


def test_evt1_variant_outside_its_range_reports_failures(capsys):
    """Measured and printed: the EVT 1 variant (C_p) with the true normal on its 8 deg bound, for
    alpha below delta, between delta and delta + theta_e (the paper's alpha > delta holds but
    theta_e is neglected), and above delta + theta_e (provable: asserted zero)."""
    delta = math.radians(8)
    rows = []
    for lo_deg, hi_deg in [(0, 8), (8, 11), (11, 15)]:
        s = sample_pushes(
            jax.random.key(100 + lo_deg),
            N,
            delta,
            (math.radians(lo_deg), math.radians(hi_deg)),
            worst_normal=True,
        )
        b = jax.vmap(lambda p, e: voting.push_band(p, e, D_E, THETA_E))(jnp.zeros((N, 2)), s["est"])
        _, cut, _ = soundness_failures(s, b)
        rows.append((lo_deg, hi_deg, int(np.sum(np.asarray(cut)))))
    with capsys.disabled():
        print(f"\nEVT 1 variant (C_p), true normal 8 deg off, theta_e = 3 deg, N = {N} per row:")
        for lo, hi, cuts in rows:
            print(f"  alpha in [{lo}, {hi}) deg: CoM cut away in {cuts} pushes ({cuts / N:.3%})")
    assert rows[0][2] > 0  # below delta the push leaves the cone: the C_p rule must fail somewhere
    assert rows[2][2] == 0  # alpha > delta + theta_e: provable


def test_a_mirrored_rule_is_caught():
    s = sample_pushes(jax.random.key(5), N, math.radians(3), (0.0, math.radians(40)))
    b = jax.vmap(lambda p, e, d: voting.normal_band(p, e, d, D_E, THETA_E))(
        jnp.zeros((N, 2)), s["est"], s["delta"]
    )
    vote = jax.vmap(voting.mvt_vote)(s["alpha"], s["normal"], s["contact"], s["push"], s["com"])
    kept_mirrored = jax.vmap(voting.keeps_point)(b, -vote, s["com"])
    assert float(jnp.mean(~kept_mirrored)) > 0.3


def paper_bands(est, delta, region: Polygon) -> Band:
    """The paper's +C_n for a batch of pushes from the origin: R_nl and R_nr shifted only as far
    as needed to wrap C_p ∩ A_CoM (which can be less than d_e). Exact, with shapely.

    est: (n, 2) estimated normals; delta: (n,) rad.
    """
    n = est.shape[0]
    origin = jnp.zeros((n, 2))
    cp = jax.vmap(lambda e: voting.push_band(jnp.zeros(2), e, D_E, THETA_E))(est)
    far = 1.0
    corners = np.stack(
        [
            cp.left.point,
            cp.left.point + far * cp.left.direction,
            cp.right.point + far * cp.right.direction,
            cp.right.point,
        ],
        axis=1,
    )
    wrapped = shapely.intersection(shapely.polygons(corners), region)
    coords, owner = shapely.get_coordinates(wrapped, return_index=True)
    edges = jax.vmap(lambda e, d: voting.band(jnp.zeros(2), e, d, 0.0))(est, delta)
    m_left = np.asarray(voting.moment(edges.left.point[owner], edges.left.direction[owner], coords))
    m_right = np.asarray(
        voting.moment(edges.right.point[owner], edges.right.direction[owner], coords)
    )
    shift_l, shift_r = np.zeros(n), np.zeros(n)
    np.maximum.at(shift_l, owner, m_left)  # how far C_p ∩ A reaches left of the unshifted R_nl
    np.maximum.at(shift_r, owner, -m_right)
    left = Line(
        origin + shift_l[:, None] * voting.left_normal(edges.left.direction), edges.left.direction
    )
    right = Line(
        origin - shift_r[:, None] * voting.left_normal(edges.right.direction), edges.right.direction
    )
    return Band(left, right)


def test_the_papers_minimal_shift_is_caught(capsys):
    """A CoM region 40-120 mm ahead of the contact, delta > theta_e, alpha < delta: the paper's
    band wraps C_p ∩ A without shifting the full d_e and cuts true CoMs away."""
    n = 4000
    s = sample_pushes(
        jax.random.key(9),
        n,
        math.radians(8),
        (0.0, math.radians(2)),
        com_box=(0.04, 0.12),
        worst_normal=True,
    )
    region = shapely.box(-0.1, 0.035, 0.1, 0.125)
    b = paper_bands(s["est"], s["delta"], region)
    vote = jax.vmap(voting.mvt_vote)(s["alpha"], s["normal"], s["contact"], s["push"], s["com"])
    cut_paper = ~jax.vmap(voting.keeps_point)(b, vote, s["com"])
    ours = jax.vmap(lambda p, e, d: voting.normal_band(p, e, d, D_E, THETA_E))(
        jnp.zeros((n, 2)), s["est"], s["delta"]
    )
    cut_ours = ~jax.vmap(voting.keeps_point)(ours, vote, s["com"])
    with capsys.disabled():
        print(
            f"\npaper's minimally shifted +C_n: CoM cut away in {int(cut_paper.sum())} of {n} pushes; "
            f"+C_n shifted by d_e: {int(cut_ours.sum())}"
        )
    assert int(cut_ours.sum()) == 0
    assert int(cut_paper.sum()) > 0


def test_observed_sense_threshold():
    theta_pt = math.radians(1)
    dtheta = jnp.radians(jnp.array([-3.0, -0.5, 0.0, 0.9, 1.5]))
    np.testing.assert_array_equal(voting.observed_sense(dtheta, theta_pt), [-1, 0, 0, 0, 1])
