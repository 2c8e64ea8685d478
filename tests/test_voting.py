"""The vote and the update rules: closed-form MVT cases, and the soundness and tightness
properties of docs/theory.md ("The CoM region").

Soundness (pure geometry, no physics): draw the friction half angle alpha, a true normal within
delta of the estimate, an actual contact within d_e of the commanded one and a push within theta_e
of the command, and a CoM anywhere within 100 mm of the contact, ahead of it and behind it (and,
for the zero-moment rule, on the actual deciding line); let the MVT's three rays vote; apply the
rule for that sense; the CoM must still be kept. N >= 1e5 per variant and case, seeds fixed.
The two-line band of the first version is kept here as the known-wrong reference: it cuts CoMs
behind the contact, and the test must see that.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from evtjax import geometry, region, voting
from evtjax.types import Band, Line

N_SENSE = 100_000  # samples per variant and case (CCW, CW, zero moment)
D_E = 2e-3
THETA_E = math.radians(3.0)
REACH = 0.1  # CoMs within 100 mm of the contact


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
    push_off = geometry.rotate(normal, math.radians(-40))  # pointing up-right
    decider = voting.deciding_direction(alpha, normal, push_off)
    np.testing.assert_allclose(decider, geometry.rotate(normal, -alpha), atol=1e-7)
    # A CoM between R_p and the cone edge: R_p alone would say CCW, the cone edge (and with it
    # R_fr, so two of three rays) says CW, and the MVT follows the majority.
    com = jnp.array([0.03, 0.06])
    m_push = float(voting.moment(contact, push_off, com))
    m_edge = float(voting.moment(contact, decider, com))
    assert m_edge < 0 < m_push
    assert voting.mvt_vote(alpha, normal, contact, push_off, com) == voting.CW


def test_closed_form_keep_sets():
    """A push up (+y) at the origin, directions within 10 deg, d_e 2 mm, points behind it."""
    b = voting.band(jnp.zeros(2), jnp.array([0.0, 1.0]), math.radians(10), D_E)
    ccw, cw, zero = voting.CCW, voting.CW, voting.TRANSLATION
    # Far ahead on the push line: every rule keeps it (a line of the family passes through it).
    ahead = jnp.array([0.0, 0.08])
    assert all(bool(voting.keeps_point(b, s, ahead)) for s in (ccw, cw, zero))
    # 15 mm to the right, 50 mm behind: the d_l line (10 deg counter-clockwise of +y, leaning
    # left ahead and right behind) passes at x = 50 tan(10 deg) = 8.8 mm there, so the point is
    # 6.1 mm right of it, more than d_e, and farther right of the d_r line: right of every line
    # of the family. CW keeps it, CCW and the zero moment cut it.
    behind_right = jnp.array([0.015, -0.05])
    assert bool(voting.keeps_point(b, cw, behind_right))
    assert not bool(voting.keeps_point(b, ccw, behind_right))
    assert not bool(voting.keeps_point(b, zero, behind_right))
    # 7 mm left, 50 mm behind: between the two lines' traces behind the contact (x from -8.8 to
    # +8.8 mm), so some line passes through it: the bow tie keeps it, and so do both senses.
    behind_mid = jnp.array([-0.007, -0.05])
    assert all(bool(voting.keeps_point(b, s, behind_mid)) for s in (ccw, cw, zero))
    # An observed translation is undecided: it keeps even what the bow tie cuts.
    assert bool(voting.observation_keeps_point(b, zero, behind_right))


def two_line_keeps(left: Line, right: Line, sense, c):
    """The first version's rule (known wrong behind the contact): a band of two edge lines,
    d_l shifted left and d_r shifted right; CCW keeps what is left of either, CW what is right
    of either, a translation what lies between them."""
    left_of_l = voting.moment(left.point, left.direction, c) >= 0
    left_of_r = voting.moment(right.point, right.direction, c) >= 0
    right_of_l = voting.moment(left.point, left.direction, c) <= 0
    right_of_r = voting.moment(right.point, right.direction, c) <= 0
    return jnp.where(
        sense == voting.CCW,
        left_of_l | left_of_r,
        jnp.where(sense == voting.CW, right_of_l | right_of_r, right_of_l & left_of_r),
    )


def two_line_edges(b: Band) -> tuple[Line, Line]:
    return (
        Line(b.contact + b.d_e * geometry.left_normal(b.d_left), b.d_left),
        Line(b.contact - b.d_e * geometry.left_normal(b.d_right), b.d_right),
    )


def sample_pushes(key, n, delta_max, alpha_range, worst_normal=False, zero_moment=False):
    """Random single pushes in a local frame: estimated normal +y, commanded contact at the
    origin. The true normal is within delta (drawn per push up to delta_max; on the bound with
    `worst_normal`), the actual contact anywhere in the d_e disk, the push within theta_e of the
    estimate, alpha in alpha_range (rad; a callable of delta gives a per-push lower end). CoMs
    uniform in the disk of radius REACH about the contact (about half of them behind it), or,
    with `zero_moment`, on the actual deciding line, c = base + t d, t in [-REACH, REACH]."""
    keys = jax.random.split(key, 9)
    est = jnp.tile(jnp.array([0.0, 1.0]), (n, 1))
    delta = jax.random.uniform(keys[0], (n,), maxval=delta_max)
    if worst_normal:
        delta = jnp.full((n,), delta_max)
        side = jnp.where(jax.random.bernoulli(keys[1], shape=(n,)), 1.0, -1.0)
    else:
        side = jax.random.uniform(keys[1], (n,), minval=-1, maxval=1)
    normal = geometry.rotate(est, delta * side)
    radius = D_E * jnp.sqrt(jax.random.uniform(keys[2], (n,)))
    angle = jax.random.uniform(keys[3], (n,), maxval=2 * math.pi)
    contact = radius[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], 1)
    push = geometry.rotate(est, THETA_E * jax.random.uniform(keys[4], (n,), minval=-1, maxval=1))
    lo = alpha_range[0](delta) if callable(alpha_range[0]) else alpha_range[0]
    alpha = lo + jax.random.uniform(keys[5], (n,)) * (alpha_range[1] - lo)
    if zero_moment:
        decider = jax.vmap(voting.deciding_direction)(alpha, normal, push)
        t = jax.random.uniform(keys[6], (n,), minval=-REACH, maxval=REACH)
        com = contact + t[:, None] * decider
    else:
        r = REACH * jnp.sqrt(jax.random.uniform(keys[7], (n,)))
        phi = jax.random.uniform(keys[8], (n,), maxval=2 * math.pi)
        com = contact + r[:, None] * jnp.stack([jnp.cos(phi), jnp.sin(phi)], 1)
    return dict(
        est=est, delta=delta, normal=normal, contact=contact, push=push, alpha=alpha, com=com
    )


def bands_for(variant, s, theta_e=THETA_E):
    n = s["est"].shape[0]
    origin = jnp.zeros((n, 2))
    if variant == "band":
        return jax.vmap(lambda p, e, d: voting.normal_band(p, e, d, D_E, theta_e))(
            origin, s["est"], s["delta"]
        )
    return jax.vmap(lambda p, e: voting.push_band(p, e, D_E, theta_e))(origin, s["est"])


@functools.partial(jax.jit, static_argnames=("zero_moment",))
def _cuts(s, b: Band, zero_moment: bool):
    """Per sample: the sense the rule is applied for (the MVT's vote, or 0 on the deciding
    line), whether the exact rule cut the CoM, whether the old two-line rule did."""
    vote = jax.vmap(voting.mvt_vote)(s["alpha"], s["normal"], s["contact"], s["push"], s["com"])
    sense = jnp.where(zero_moment, 0, vote)
    exact = ~jax.vmap(voting.keeps_point)(b, sense, s["com"])
    left, right = jax.vmap(two_line_edges)(b)
    old = ~jax.vmap(two_line_keeps)(left, right, sense, s["com"])
    return sense, exact, old


def soundness(variant, seed, delta_max, alpha_range, worst_normal=False):
    """{case: (n samples, exact cuts, old-rule cuts behind the contact, old-rule cuts ahead)}."""
    rows = {}
    rotations = sample_pushes(
        jax.random.key(seed), 2 * N_SENSE + 40_000, delta_max, alpha_range, worst_normal
    )
    on_line = sample_pushes(
        jax.random.key(seed + 1), N_SENSE, delta_max, alpha_range, worst_normal, zero_moment=True
    )
    for case, s, zero in [("rotation", rotations, False), ("zero", on_line, True)]:
        sense, exact, old = (np.asarray(x) for x in _cuts(s, bands_for(variant, s), zero))
        behind = np.asarray(s["com"][:, 1]) < 0
        senses = [voting.CCW, voting.CW] if case == "rotation" else [0]
        for k in senses:
            sel = sense == k
            rows[{1: "ccw", -1: "cw", 0: "zero"}[k]] = (
                int(sel.sum()),
                int(exact[sel].sum()),
                int((old & sel & behind).sum()),
                int((old & sel & ~behind).sum()),
            )
    return rows


@pytest.mark.parametrize("variant", ["band", "evt1"])
def test_exact_rules_are_sound_ahead_and_behind_the_contact(variant, capsys):
    """Zero cuts for both variants and all three cases, over the range where each is provable:
    +C_n for any friction, C_p for alpha >= delta - theta_e (docs/theory.md); the old two-line band
    cuts CoMs behind the contact in the same samples."""
    delta_max = math.radians(8)
    lo = (lambda d: jnp.maximum(d - THETA_E, 0.0)) if variant == "evt1" else 0.0
    rows = soundness(variant, 10 if variant == "band" else 20, delta_max, (lo, math.radians(40)))
    with capsys.disabled():
        print(f"\n{variant}: case: n, exact-rule cuts, two-line cuts behind / ahead")
        for case, (n, exact, old_behind, old_ahead) in rows.items():
            print(f"  {case}: {n}, {exact}, {old_behind} / {old_ahead}")
    for case, (n, exact, _, _) in rows.items():
        assert n >= N_SENSE, case
        assert exact == 0, case
    assert sum(r[2] for r in rows.values()) > 0  # the known-wrong rule fails behind the contact


def test_evt1_rule_at_the_edge_of_its_range_and_below(capsys):
    """C_p with the true normal on its 8 deg bound: sound for alpha in [delta - theta_e, delta +
    theta_e] (asserted zero), and below delta - theta_e it fails (measured and printed)."""
    delta = math.radians(8)
    sound = soundness("evt1", 30, delta, (delta - THETA_E, delta + THETA_E), worst_normal=True)
    below = soundness("evt1", 40, delta, (0.0, delta - THETA_E - 1e-4), worst_normal=True)
    with capsys.disabled():
        print("\nEVT 1 (C_p), true normal 8 deg off, theta_e 3 deg:")
        for label, rows in [("alpha in [5, 11] deg", sound), ("alpha below 5 deg", below)]:
            for case, (n, cuts, _, _) in rows.items():
                print(f"  {label}, {case}: CoM cut in {cuts}/{n} ({cuts / n:.3%})")
    assert all(cuts == 0 for _, cuts, _, _ in sound.values())
    assert sum(cuts for _, cuts, _, _ in below.values()) > 0


def _brute_force(b: Band, points: np.ndarray, n_base=64, n_dir=721):
    """For each point (P, 2): is it left of some line of the family, right of some, on some?
    A dense sample: base points on the d_e circle (the extreme ones) and its centre, directions
    evenly over the span. Returns three (P,) bool arrays and (P,) the largest sampling error of
    the left distance (m), from the direction step and the circle's chords."""
    span = math.atan2(
        float(geometry.cross(b.d_right, b.d_left)), float(np.dot(b.d_right, b.d_left))
    )
    angles = np.linspace(0.0, span, n_dir)
    dirs = np.asarray(geometry.rotate(jnp.asarray(b.d_right)[None], jnp.asarray(angles)))
    phi = np.linspace(0, 2 * math.pi, n_base, endpoint=False)
    bases = np.concatenate(
        [np.zeros((1, 2)), float(b.d_e) * np.stack([np.cos(phi), np.sin(phi)], 1)]
    ) + np.asarray(b.contact)
    # The moments of every (base, direction) line about every point, (P, K, D), reduced to their
    # largest and smallest one base at a time: the same products as the whole (P, K, D) table
    # (so the same maxima, bit for bit) without its 0.8 GB of temporaries.
    m_max = np.full((len(points), n_dir), -np.inf)
    m_min = np.full((len(points), n_dir), np.inf)
    for base in bases:
        rel = base - points  # (P, 2)
        m = rel[:, 0:1] * dirs[None, :, 1] - rel[:, 1:2] * dirs[None, :, 0]  # (P, D)
        np.maximum(m_max, m, out=m_max)
        np.minimum(m_min, m, out=m_min)
    m_max, m_min = m_max.max(axis=1), m_min.min(axis=1)
    # On a line: a sign change of the moment between neighbouring directions, or a zero.
    on = (m_min <= 0) & (m_max >= 0)
    reach = np.linalg.norm(points - np.asarray(b.contact), axis=1) + float(b.d_e)
    error = reach * (span / (n_dir - 1)) + float(b.d_e) * (1 - math.cos(math.pi / n_base))
    return m_max > 0, m_min < 0, on, error


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rules_are_tight_against_brute_force_membership(seed):
    """The predicates keep exactly the points some line of the family explains, ahead of and
    behind the contact (a third of them within 5 mm of it): they agree with a dense brute force
    in both directions wherever the point is farther from the set's boundary than the sampling
    error, so a rule that keeps too much fails as surely as one that cuts too much."""
    rng = np.random.default_rng(seed)
    for _ in range(6):
        normal = rng.normal(size=2)
        normal /= np.linalg.norm(normal)
        left, right = np.radians(rng.uniform(0.0, 15.0, 2))
        b = voting.band(
            jnp.asarray(rng.uniform(-0.01, 0.01, 2)),
            jnp.asarray(normal),
            jnp.asarray(left),
            jnp.asarray(rng.uniform(0.0, 3e-3)),
            jnp.asarray(right),
        )
        far = rng.uniform(-REACH, REACH, (1400, 2))
        near = rng.uniform(-5e-3, 5e-3, (700, 2))
        points = np.asarray(b.contact) + np.concatenate([far, near])
        is_left, is_right, is_on, error = _brute_force(b, points)
        m_l, m_r = (np.asarray(x) for x in voting._left_distances(b, jnp.asarray(points)))
        d_e = float(b.d_e)
        margins = {
            voting.CCW: np.maximum(m_l, m_r) + d_e,  # > 0 inside the CCW keep set
            voting.CW: d_e - np.minimum(m_l, m_r),
        }
        margins[voting.TRANSLATION] = np.minimum(margins[voting.CCW], margins[voting.CW])
        truth = {voting.CCW: is_left, voting.CW: is_right, voting.TRANSLATION: is_on}
        for sense, brute in truth.items():
            kept = np.asarray(jax.vmap(lambda c, s=sense, b=b: voting.keeps_point(b, s, c))(points))
            clear = np.abs(margins[sense]) > error + 1e-9
            assert clear.mean() > 0.9
            np.testing.assert_array_equal(kept[clear], brute[clear])
            assert (kept | ~brute).all()  # nothing the brute force explains is ever cut


@pytest.mark.parametrize("variant", ["band", "evt1"])
def test_raster_rules_keep_every_kept_point_and_little_more(variant):
    """The raster update on a grid around the contact: every sample the exact predicate keeps is
    in the raster (conservative), and every set cell is within one cell diagonal of the exact
    set (tight). 300 bands x 400 CoMs ahead and behind, all three cases, grid 256 over 240 mm."""
    n_bands, per_band = 300, 400
    grid = region.make_grid([np.array([[-0.12, -0.12], [0.12, -0.12], [0.12, 0.12]])], n=256)[0]
    full = region.full(grid)
    lo = (lambda d: jnp.maximum(d - THETA_E, 0.0)) if variant == "evt1" else 0.0
    s = sample_pushes(jax.random.key(3), n_bands, math.radians(8), (lo, math.radians(40)))
    bands = bands_for(variant, s)
    coms = np.asarray(s["contact"])[:, None] + np.random.default_rng(4).uniform(
        -REACH, REACH, (n_bands, per_band, 2)
    )
    centres = np.asarray(region.cell_centres(grid)).reshape(-1, 2)
    diagonal = float(grid.h) * math.sqrt(2)

    @jax.jit
    def check(b, c, sense):
        raster = voting.update_region(grid, full, b, sense)
        kept = jax.vmap(lambda p: voting.keeps_point(b, sense, p))(c)
        inside = jax.vmap(lambda p: region.contains(grid, raster, p))(c)
        m_l, m_r = voting._left_distances(b, jnp.asarray(centres))
        ccw_gap = jnp.maximum(-(jnp.maximum(m_l, m_r) + b.d_e), 0.0)
        cw_gap = jnp.maximum(jnp.minimum(m_l, m_r) - b.d_e, 0.0)
        gap = jnp.where(
            sense == voting.CCW,
            ccw_gap,
            jnp.where(sense == voting.CW, cw_gap, jnp.maximum(ccw_gap, cw_gap)),
        )
        mask = region.to_mask(raster).reshape(-1)
        return jnp.sum(kept & ~inside), jnp.max(jnp.where(mask, gap, 0.0))

    for sense in (voting.CCW, voting.CW, voting.TRANSLATION):
        missing, worst_gap = jax.vmap(check, in_axes=(0, 0, None))(bands, jnp.asarray(coms), sense)
        assert int(np.sum(missing)) == 0
        assert float(np.max(worst_gap)) <= diagonal


def test_a_mirrored_rule_is_caught():
    # 4000 pushes, the batch of the paper's-shift test below: the eager ops compile once.
    s = sample_pushes(jax.random.key(5), 4000, math.radians(3), (0.0, math.radians(40)))
    b = bands_for("band", s)
    vote = jax.vmap(voting.mvt_vote)(s["alpha"], s["normal"], s["contact"], s["push"], s["com"])
    kept_mirrored = jax.vmap(voting.keeps_point)(b, -vote, s["com"])
    assert float(jnp.mean(~kept_mirrored)) > 0.3


def test_split_areas_are_what_the_updates_cut():
    """The push score's three areas come from the same rasters as the update: the area a CW
    (CCW) observation removes, and the rest."""
    grid = region.make_grid([np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])])[0]
    a_com = region.from_convex_polygon(
        grid, jnp.asarray([[-0.06, -0.04], [0.05, -0.05], [0.07, 0.06], [-0.05, 0.05]])
    )
    prefix = region.word_prefix(a_com)
    rng = np.random.default_rng(8)
    for _ in range(20):
        b = voting.band(
            jnp.asarray(rng.uniform(-0.05, 0.05, 2)),
            jnp.asarray(geometry.rotate(jnp.array([0.0, 1.0]), rng.uniform(0, 2 * math.pi))),
            jnp.asarray(np.radians(rng.uniform(0, 10))),
            jnp.asarray(D_E),
        )
        cut_cw, kept, cut_ccw = (float(x) for x in voting.split_areas(grid, a_com, prefix, b))
        total = float(region.area(grid, a_com))
        after_cw = float(region.area(grid, voting.update_region(grid, a_com, b, voting.CW)))
        after_ccw = float(region.area(grid, voting.update_region(grid, a_com, b, voting.CCW)))
        assert cut_cw == pytest.approx(total - after_cw, rel=1e-6, abs=1e-12)
        assert cut_ccw == pytest.approx(total - after_ccw, rel=1e-6, abs=1e-12)
        assert kept == pytest.approx(total - cut_cw - cut_ccw, rel=1e-6, abs=1e-12)


def test_an_observed_translation_cuts_nothing_and_wide_families_keep_all():
    grid = region.make_grid([np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1]])], n=64)[0]
    a_com = region.full(grid)
    b = voting.band(jnp.zeros(2), jnp.array([0.0, 1.0]), math.radians(5), D_E)
    same = voting.update_from_observation(grid, a_com, b, voting.TRANSLATION)
    assert (np.asarray(same.bits) == np.asarray(a_com.bits)).all()
    wide = voting.band(jnp.zeros(2), jnp.array([0.0, 1.0]), math.radians(95), D_E)
    for sense in (voting.CCW, voting.CW, voting.TRANSLATION):
        kept = voting.update_region(grid, a_com, wide, sense)
        assert float(region.area(grid, kept)) == float(region.area(grid, a_com))


def paper_bands(est, delta, region_polygon: Polygon) -> tuple[Line, Line]:
    """The paper's +C_n for a batch of pushes from the origin: R_nl and R_nr shifted only as far
    as needed to wrap C_p ∩ A_CoM (which can be less than d_e), as two edge lines. Exact, with
    shapely. est: (n, 2) estimated normals; delta: (n,) rad."""
    n = est.shape[0]
    origin = jnp.zeros((n, 2))
    cp_left, cp_right = jax.vmap(
        lambda e: two_line_edges(voting.push_band(jnp.zeros(2), e, D_E, THETA_E))
    )(est)
    far = 1.0
    corners = np.stack(
        [
            cp_left.point,
            cp_left.point + far * cp_left.direction,
            cp_right.point + far * cp_right.direction,
            cp_right.point,
        ],
        axis=1,
    )
    wrapped = shapely.intersection(shapely.polygons(corners), region_polygon)
    coords, owner = shapely.get_coordinates(wrapped, return_index=True)
    edges = jax.vmap(lambda e, d: voting.band(jnp.zeros(2), e, d, 0.0))(est, delta)
    d_l, d_r = np.asarray(edges.d_left), np.asarray(edges.d_right)
    m_left = np.asarray(voting.moment(np.zeros(2), d_l[owner], coords))
    m_right = np.asarray(voting.moment(np.zeros(2), d_r[owner], coords))
    shift_l, shift_r = np.zeros(n), np.zeros(n)
    np.maximum.at(shift_l, owner, m_left)  # how far C_p ∩ A reaches left of the unshifted R_nl
    np.maximum.at(shift_r, owner, -m_right)
    left = Line(origin + shift_l[:, None] * geometry.left_normal(d_l), d_l)
    right = Line(origin - shift_r[:, None] * geometry.left_normal(d_r), d_r)
    return left, right


def test_the_papers_minimal_shift_is_caught(capsys):
    """A CoM region 40-120 mm ahead of the contact, delta > theta_e, alpha < delta: the paper's
    band wraps C_p ∩ A without shifting the full d_e and cuts true CoMs away."""
    n = 4000
    s = sample_pushes(
        jax.random.key(9), n, math.radians(8), (0.0, math.radians(2)), worst_normal=True
    )
    # CoMs in the region only.
    rng = np.random.default_rng(9)
    com = np.stack([rng.uniform(-0.1, 0.1, n), rng.uniform(0.04, 0.12, n)], 1)
    s["com"] = jnp.asarray(com)
    region_polygon = shapely.box(-0.1, 0.035, 0.1, 0.125)
    left, right = paper_bands(s["est"], s["delta"], region_polygon)
    vote = jax.vmap(voting.mvt_vote)(s["alpha"], s["normal"], s["contact"], s["push"], s["com"])
    cut_paper = ~jax.vmap(two_line_keeps)(left, right, vote, s["com"])
    cut_ours = ~jax.vmap(voting.keeps_point)(bands_for("band", s), vote, s["com"])
    with capsys.disabled():
        print(
            f"\npaper's minimally shifted +C_n: CoM cut away in {int(cut_paper.sum())} of {n} pushes; "
            f"exact +C_n rule: {int(cut_ours.sum())}"
        )
    assert int(cut_ours.sum()) == 0
    assert int(cut_paper.sum()) > 0


def test_observed_sense_threshold():
    theta_pt = math.radians(1)
    dtheta = jnp.radians(jnp.array([-3.0, -0.5, 0.0, 0.9, 1.5]))
    np.testing.assert_array_equal(voting.observed_sense(dtheta, theta_pt), [-1, 0, 0, 0, 1])
