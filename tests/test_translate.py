"""evtjax.zmtep (issue 5): the modified ZMTEP's configurations against an independent shapely
computation, one- and two-push plans (Eq. 6), their execution with the two-finger pusher in
native MuJoCo, a configuration that violates the tolerance condition, and the command line.

The object is the rectangle with lead blocks A; its known CoM region is a regular octagon of
radius REGION_RADIUS_M around the true CoM; contacts are 64 points of the true outline with the
normal bound DELTA (about what perception gives at 2 px/mm, 12.1 deg on this object).
"""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.estimate.contacts import outline_contacts
from evtjax.objects import get_object
from evtjax.sim.push import make_params
from evtjax.sim.scene import SceneConfig, build_scene
from evtjax.zmtep import execute, planner

DELTA = math.radians(12.0)
MU_P = 0.8
MU_G = 0.4
REGION_RADIUS_M = 5e-3
# Margins and span coefficients within this of zero are borderline: float32 (jit) and float64
# (shapely) may disagree there, so those pairs are not compared.
BORDERLINE_M = 1e-5
# The acceptance bounds on the mean final error against the target.
MEAN_TRANSLATION_TOL_M = 2e-3
MEAN_ROTATION_TOL_DEG = 2.0
# Eq. 6 runs over one configuration per 1-deg direction bin; against every configuration the
# least total distance can only be this much (relative) shorter.
BIN_TOTAL_TOL = 0.02
# "Rotates measurably more": the violating push must turn at least this much more.
VIOLATION_MARGIN_DEG = 2.0
# The violating direction's tolerance range (true friction cones) misses the CoM by this much.
VIOLATION_DEPTH_M = 5e-3
# A finger approaching its edge obliquely is within the touch tolerance (0.2 mm) that much earlier
# in travel: simultaneous touches read up to about 0.6 mm apart.
TOUCH_BIAS_M = 0.7e-3
LONG_M = 1.0  # half-length of the lines and cones drawn in shapely


@pytest.fixture(scope="module")
def setup():
    spec = get_object("rectangle")
    com = spec.mass_properties("A").com_xy
    ring = np.asarray(Point(com).buffer(REGION_RADIUS_M, quad_segs=2).exterior.coords)[:-1]
    region = planner.PlanningRegion.from_outline(ring)
    contacts = outline_contacts(spec, 64, DELTA)
    # The nominal friction tan(2 DELTA): its "friction" limits are the normal bounds.
    stable = planner.plan_configurations(spec, contacts, region, jax.random.key(0))
    return dict(spec=spec, com=com, region=region, contacts=contacts, stable=stable)


@pytest.fixture(scope="module")
def jaw_scene(setup):
    return build_scene(setup["spec"], SceneConfig(pusher="jaw"))


# ---------------------------------------------------------------------------------------------
# Independent geometry (shapely, float64)


def _in_cone(a, b, v) -> tuple[bool, float]:
    """v inside the cone spanned by a and b (the triangle 0, La, Lb contains v), and the distance
    of v from the cone's boundary (to skip borderline cases)."""
    cone = Polygon([(0, 0), tuple(LONG_M * a), tuple(LONG_M * b)])
    point = Point(v * 1e-2)  # well inside the triangle's reach for cones up to 179 deg
    return bool(cone.buffer(0).covers(point)), cone.exterior.distance(point) * 1e2


def _line(p, d) -> LineString:
    return LineString([tuple(p - LONG_M * d), tuple(p + LONG_M * d)])


def _check_pair(p, n_l, n_r, nd, hull: Polygon, region: Polygon) -> dict:
    """Both sufficient conditions for one configuration, from scratch: left limits and right
    limits positively span n_d; the strip along n_d through R_l^i ∩ R_l^j and R_r^i ∩ R_r^j,
    cut by the hull, covers the region and neither of its lines meets the region."""
    span_l, dist_l = _in_cone(n_l[0], n_l[1], nd)
    span_r, dist_r = _in_cone(n_r[0], n_r[1], nd)
    x_l = _line(p[0], n_l[0]).intersection(_line(p[1], n_l[1]))
    x_r = _line(p[0], n_r[0]).intersection(_line(p[1], n_r[1]))
    if x_l.geom_type != "Point" or x_r.geom_type != "Point":
        return dict(spans=span_l and span_r, covers=False, borderline=False, strip=None)
    x_l, x_r = np.array([x_l.x, x_l.y]), np.array([x_r.x, x_r.y])
    strip = Polygon(
        [
            tuple(x_l - LONG_M * nd),
            tuple(x_l + LONG_M * nd),
            tuple(x_r + LONG_M * nd),
            tuple(x_r - LONG_M * nd),
        ]
    ).buffer(0)
    line_l, line_r = _line(x_l, nd), _line(x_r, nd)
    covers = (
        strip.intersection(hull).covers(region)
        and not line_l.intersects(region)
        and not line_r.intersects(region)
    )
    # A line that comes within BORDERLINE_M of the region without crossing its core.
    core = region.buffer(-BORDERLINE_M)
    grazes = any(
        line.distance(region) < BORDERLINE_M and not line.intersects(core)
        for line in (line_l, line_r)
    )
    borderline = min(dist_l, dist_r) < 1e-6 or grazes
    return dict(spans=span_l and span_r, covers=covers, borderline=borderline, strip=strip)


def test_configurations_meet_both_sufficient_conditions(setup):
    spec, region, contacts = setup["spec"], setup["region"], setup["contacts"]
    config = planner.TranslateConfig()
    pairs = planner.sample_pairs(jax.random.key(0), 64, config.n_pairs)
    ok = planner.admissible_pairs(spec, contacts, pairs, config)
    hull = Polygon(region.hull)
    padded = np.concatenate([hull.exterior.coords[:-1]] * 2)
    out = planner.evaluate_pairs(
        contacts,
        pairs,
        ok,
        region.centroid.astype(np.float32),
        padded.astype(np.float32),
        np.float32(config.finger_radius),
        np.float32(config.max_stroke),
        np.float32(config.min_press),
    )
    p, n_l, n_r = (np.asarray(x, float)[pairs] for x in (contacts.p, contacts.n_l, contacts.n_r))
    n = np.asarray(contacts.n, float)[pairs]
    nd = np.asarray(out.direction, float)
    region_poly = Polygon(region.vertices)
    object_hull = Polygon(spec.hull)
    compared = 0
    for k in np.flatnonzero(ok):
        ref = _check_pair(p[k], n_l[k], n_r[k], nd[k], object_hull, region_poly)
        if ref["borderline"]:
            continue
        compared += 1
        assert bool(out.spans[k]) == ref["spans"], k
        assert bool(out.covers[k]) == ref["covers"], k
        if out.kept[k]:
            assert ref["spans"] and ref["covers"]
            # n_d: along the line from the centroid through the normals' intersection, and in
            # the cone of the two normals.
            x = _line(p[k, 0], n[k, 0]).intersection(_line(p[k, 1], n[k, 1]))
            assert _line(region.centroid, nd[k]).distance(x) < BORDERLINE_M
            assert _in_cone(n[k, 0], n[k, 1], nd[k])[0]
    assert compared > 0.9 * ok.sum()
    # The stable set holds only such configurations, and some in every quadrant.
    stable = setup["stable"]
    c = stable.configs
    for k in range(len(stable)):
        rot = lambda v, a: np.array(  # noqa: E731
            [math.cos(a) * v[0] - math.sin(a) * v[1], math.sin(a) * v[0] + math.cos(a) * v[1]]
        )
        nl = np.stack([rot(v, DELTA) for v in c["normals"][k]])
        nr = np.stack([rot(v, -DELTA) for v in c["normals"][k]])
        ref = _check_pair(c["contacts"][k], nl, nr, c["direction"][k], object_hull, region_poly)
        assert ref["spans"] and (ref["covers"] or ref["borderline"])
    assert stable.spans_plane
    assert np.all(c["width"] <= config.max_stroke)


def test_friction_condition_is_eq5(setup):
    spec, region, contacts = setup["spec"], setup["region"], setup["contacts"]
    key = jax.random.key(0)

    def normal_limits(mu):
        config = planner.TranslateConfig(limits="normal", assumed_mu_p=mu)
        return planner.plan_configurations(spec, contacts, region, key, config=config)

    below = normal_limits(math.tan(2 * DELTA) * 0.99)
    above = normal_limits(math.tan(2 * DELTA) * 1.01)
    assert not below.friction_ok.any() and above.friction_ok.all()
    # The default assumption is the nominal friction, the least that meets Eq. 5.
    assert setup["stable"].assumed_mu_p == pytest.approx(math.tan(2 * DELTA), rel=1e-5)
    assert setup["stable"].friction_ok.all()


def test_plans_one_and_two_pushes(setup):
    stable = setup["stable"]
    c = stable.configs
    d = c["direction"]
    tol = planner.TranslateConfig().tolerance
    # One push: a target along a stable direction gets the widest configuration whose
    # direction misses it by at most the tolerance (closed form: D |sin phi|, cos phi > 0).
    k = int(np.argmax(c["width"]))
    plan = planner.plan_translation(stable, 0.1 * d[k])
    phi = np.arctan2(_cross2(d[k], d), d @ d[k])
    near = (np.cos(phi) > 0) & (0.1 * np.abs(np.sin(phi)) <= tol)
    assert len(plan.pushes) == 1
    assert plan.pushes[0].width == pytest.approx(c["width"][near].max())
    # Two pushes: the direction farthest from every stable one.
    angles = np.radians(np.arange(-180.0, 180.0, 0.5))
    cand = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    target = 0.15 * cand[np.argmax((1 - cand @ d.T).min(axis=1))]
    plan = planner.plan_translation(stable, target)
    assert len(plan.pushes) == 2
    reached = sum(s.distance * s.direction for s in plan.pushes)
    np.testing.assert_allclose(reached, target, atol=1e-9)
    assert all(s.distance >= 0 for s in plan.pushes)
    best = np.inf
    for i in range(len(d)):
        for j in range(len(d)):
            m = np.stack([d[i], d[j]], axis=1)
            if abs(np.linalg.det(m)) > 1e-3:
                di, dj = np.linalg.solve(m, target)
                if di >= 0 and dj >= 0:
                    best = min(best, di + dj)
    total = sum(s.distance for s in plan.pushes)
    assert best <= total <= best * (1 + BIN_TOTAL_TOL)


def _cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def test_one_push_only_within_the_tolerance(setup):
    """Over targets every 0.25 deg at 20, 100 and 180 mm: one push exactly when some stable
    direction's lateral miss D |sin phi| (cos phi > 0) is within the 1 mm tolerance, and then
    it stops within it; otherwise two pushes (Eq. 6) that add up to the target exactly."""
    stable = setup["stable"]
    d = stable.configs["direction"]
    tol = planner.TranslateConfig().tolerance
    counts = {1: 0, 2: 0}
    for distance in (0.02, 0.1, 0.18):
        for angle in np.radians(np.arange(-180.0, 180.0, 0.25)):
            target = distance * np.array([math.cos(angle), math.sin(angle)])
            along, miss = d @ target, np.abs(_cross2(d, target))
            expect_one = np.any((along > 0) & (miss <= tol))
            plan = planner.plan_translation(stable, target)
            reached = sum(s.distance * s.direction for s in plan.pushes)
            counts[len(plan.pushes)] += 1
            assert (len(plan.pushes) == 1) == expect_one, (distance, math.degrees(angle))
            if expect_one:
                assert np.linalg.norm(reached - target) <= tol + 1e-12
            else:
                np.testing.assert_allclose(reached, target, atol=1e-9)
    print(f"one push: {counts[1]}, two pushes: {counts[2]}")
    assert counts[1] > 0 and counts[2] > 0
    # The first version's rule, where asked for: one push exactly within the cosine distance.
    cosine = planner.TranslateConfig(cosine_threshold=0.005)
    for angle in np.radians(np.arange(-180.0, 180.0, 1.0)):
        target = 0.1 * np.array([math.cos(angle), math.sin(angle)])
        expect_one = np.any(1.0 - d @ (target / 0.1) <= 0.005)
        assert (len(planner.plan_translation(stable, target, cosine).pushes) == 1) == expect_one
    # A looser tolerance allows one push to more targets, never fewer.
    loose = planner.TranslateConfig(tolerance=5e-3)
    target = 0.18 * np.array([math.cos(0.3), math.sin(0.3)])
    assert len(planner.plan_translation(stable, target, loose).pushes) <= len(
        planner.plan_translation(stable, target).pushes
    )


def test_bad_targets_and_setups(setup):
    spec, region, contacts, stable = (setup[k] for k in ("spec", "region", "contacts", "stable"))
    with pytest.raises(EvtjaxError, match="non-zero length"):
        planner.plan_translation(stable, [0.0, 0.0])
    # Directions in one quadrant only: the opposite target is unreachable.
    a = stable.angles
    keep = (a > 0) & (a < math.pi / 2)
    half = planner.StableSet(
        {k: v[keep] for k, v in stable.configs.items()},
        stable.friction_ok[keep],
        stable.evaluated,
        region,
        MU_P,
    )
    assert not half.spans_plane
    with pytest.raises(EvtjaxError, match="not reachable"):
        planner.plan_translation(half, [-0.1, -0.1])
    with pytest.raises(EvtjaxError, match=r"stroke of 20 mm .* --assumed-mu-p"):
        planner.plan_configurations(
            spec,
            contacts,
            region,
            jax.random.key(0),
            config=planner.TranslateConfig(max_stroke=20e-3),
        )
    whole = planner.PlanningRegion.from_outline(spec.hull)
    with pytest.raises(EvtjaxError, match="no stable configuration"):
        planner.plan_configurations(spec, contacts, whole, jax.random.key(0))


# ---------------------------------------------------------------------------------------------
# Simulation


def test_planned_translations_reach_the_target(setup, jaw_scene):
    """The issue's matrix: one- and two-push targets at 100 and 180 mm, 30 and 150 mm/s
    (N = 8 plans, one each, deterministic native MuJoCo)."""
    spec, stable, com = setup["spec"], setup["stable"], setup["com"]
    d = stable.configs["direction"]
    one = d[int(np.argmax(stable.configs["width"]))]
    angles = np.radians(np.arange(-180.0, 180.0, 0.5))
    cand = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    two = cand[np.argmax((1 - cand @ d.T).min(axis=1))]
    plans, speeds = [], []
    for distance in (0.1, 0.18):
        for speed in (0.03, 0.15):
            for direction in (one, two):
                plans.append(planner.plan_translation(stable, distance * direction))
                speeds.append(speed)
    n_pushes = np.array([len(p.pushes) for p in plans])
    assert set(n_pushes) == {1, 2}
    params = make_params(
        spec, len(plans), config="A", com=com, mu_p=MU_P, mu_g=MU_G, speed=np.array(speeds)
    )
    result = execute.execute_plans(jaw_scene, params, plans, engine="mujoco")
    assert not result.broken.any()
    assert np.all(result.n_pushes <= 2) and np.all(result.touched[n_pushes == 2, 1])
    t_mm = result.translation_error * 1e3
    r_deg = np.degrees(np.abs(result.rotation_error))
    for i, p in enumerate(plans):
        print(
            f"{np.linalg.norm(p.target) * 1e3:5.0f} mm {speeds[i] * 1e3:4.0f} mm/s "
            f"{len(p.pushes)} push(es): target error {t_mm[i]:.2f} mm {r_deg[i]:.2f} deg; "
            f"relative {np.round(result.relative_translation[i] * 1e3, 2)} mm "
            f"{np.round(np.degrees(result.relative_rotation[i]), 2)} deg"
        )
    print(f"mean: {t_mm.mean():.2f} mm, {r_deg.mean():.2f} deg")
    assert t_mm.mean() <= MEAN_TRANSLATION_TOL_M * 1e3
    assert r_deg.mean() <= MEAN_ROTATION_TOL_DEG


def test_violating_configuration_rotates_more(setup, jaw_scene):
    """A kept configuration, and the same contacts pushed along a direction turned until the
    true friction cones' tolerance range (exact normals, alpha = atan mu_p) misses the true CoM
    by VIOLATION_DEPTH_M: the second turns measurably more. A third push repeats the first with finger 1 touching
    3 mm late, and the measured asynchrony says so."""
    spec, stable, com = setup["spec"], setup["stable"], setup["com"]
    c = stable.configs
    alpha = math.atan(MU_P)
    press = np.min(np.einsum("kfi,ki->kf", c["normals"], c["direction"]), axis=1)
    k = int(np.argmax(press))  # both fingers press firmly: the violation is the direction alone
    p, n, d0 = c["contacts"][k], c["normals"][k], c["direction"][k]
    rot = lambda v, a: np.array(  # noqa: E731
        [math.cos(a) * v[0] - math.sin(a) * v[1], math.sin(a) * v[0] + math.cos(a) * v[1]]
    )
    true_l = np.stack([rot(v, alpha) for v in n])
    true_r = np.stack([rot(v, -alpha) for v in n])
    bad = None
    for turn in np.radians(np.arange(5.0, 60.0, 5.0)):
        for sign in (1, -1):
            dv = rot(d0, sign * turn)
            if np.min(n @ dv) < 0.3:
                continue
            ref = _check_pair(p, true_l, true_r, dv, Polygon(spec.hull), Point(com))
            if ref["strip"] is not None and ref["strip"].distance(Point(com)) >= VIOLATION_DEPTH_M:
                bad = dv
                break
        if bad is not None:
            break
    assert bad is not None
    push = planner.PlannedPush(p, d0, 0.06, float(c["width"][k]), 0.0, True)
    violating = planner.PlannedPush(p, bad, 0.06, float(c["width"][k]), 0.0, True)
    plans = [
        planner.Plan(0.06 * d0, (push,)),
        planner.Plan(0.06 * bad, (violating,)),
        planner.Plan(0.06 * d0, (push,)),
    ]
    params = make_params(spec, 3, config="A", com=com, mu_p=MU_P, mu_g=MU_G, speed=0.03)
    result = execute.execute_plans(
        jaw_scene, params, plans, asynchrony=np.array([0.0, 0.0, 3e-3]), engine="mujoco"
    )
    turn = np.degrees(np.abs(result.relative_rotation[:, 0]))
    print(f"planned {turn[0]:.2f} deg, violating {turn[1]:.2f} deg, asynchrony 3 mm {turn[2]:.2f}")
    assert turn[1] >= turn[0] + VIOLATION_MARGIN_DEG
    # Finger 0 moves the object before finger 1 arrives, so the measured lag is at least the
    # commanded one (less the touch-detection bias of an oblique approach).
    assert result.touch_asynchrony[2, 0] >= 3e-3 - TOUCH_BIAS_M
    assert abs(result.touch_asynchrony[0, 0]) < TOUCH_BIAS_M


# ---------------------------------------------------------------------------------------------
# Command line


def test_cli_translate_json(setup, tmp_path, capsys):
    region_file = tmp_path / "region.json"
    region_file.write_text(json.dumps({"region_mm": (setup["region"].vertices * 1e3).tolist()}))
    base = [
        "translate",
        "--object",
        "rectangle",
        "--blocks",
        "A",
        "--region-from",
        str(region_file),
    ]
    # 30 mm/s: the pushes' rollout length is that of test_study.py's translation smoke test, so
    # their outcome reduction compiles once.
    base += ["--exact-normals", "--assumed-mu-p", "0.8", "--speed-mm-s", "30"]
    assert main([*base, "--target-mm", "40,0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "plan",
        "translation_error_mm",
        "rotation_error_deg",
        "relative_translation_mm",
        "relative_rotation_deg",
        "n_pushes",
        "spans_plane",
        "friction_condition_ok",
    ):
        assert key in out
    assert 1 <= out["n_pushes"] <= 2 and out["n_pushes"] == len(out["plan"])
    assert set(out["plan"][0]) >= {"contacts_mm", "direction_deg", "distance_mm"}
    reached = sum(
        p["distance_mm"]
        * np.array(
            [math.cos(math.radians(p["direction_deg"])), math.sin(math.radians(p["direction_deg"]))]
        )
        for p in out["plan"]
    )
    assert out["assumed_mu_p"] == 0.8
    # One push ends within the 1 mm tolerance; two (Eq. 6) add up to the target.
    assert np.linalg.norm(reached - [40.0, 0.0]) <= 1.0 + 1e-3
    # Bad input: one line, status 2, no traceback.
    assert main([*base, "--target-mm", "0,0"]) == 2
    assert "non-zero length" in capsys.readouterr().err
    assert main([*base, "--target-mm", "40,0", "--max-stroke-mm", "10"]) == 2
    assert "stroke" in capsys.readouterr().err
    region_file.write_text(json.dumps({"estimate_mm": [0, 0]}))
    assert main([*base, "--target-mm", "40,0"]) == 2
    assert "region_mm" in capsys.readouterr().err


def test_error_table_counts_pushes_and_plans():
    nan = np.nan
    result = execute.TranslationResult(
        pose_end=np.zeros((3, 3)),
        translation_error=np.array([1e-3, 3e-3, 2e-3]),
        rotation_error=np.radians([1.0, -3.0, 2.0]),
        relative_translation=np.array([[1e-3, nan], [2e-3, 4e-3], [5e-3, nan]]),
        relative_rotation=np.radians([[1.0, nan], [-1.0, 3.0], [2.0, nan]]),
        touch_asynchrony=np.zeros((3, 2)),
        touched=np.ones((3, 2, 2), bool),
        broken=np.zeros(3, bool),
        slid=np.zeros((3, 2, 2)),
        contact_lost=np.zeros((3, 2, 2), bool),
        n_pushes=np.array([1, 2, 1]),
    )
    rows = execute.error_table(["a", "a", "b"], result)
    assert [r["category"] for r in rows] == ["a", "b"]
    a = rows[0]
    assert a["n_pushes"] == 3 and a["n_plans"] == 2
    np.testing.assert_allclose(
        a["relative_translation_mm"], [np.mean([1, 2, 4]), np.std([1, 2, 4])]
    )
    np.testing.assert_allclose(a["relative_rotation_deg"], [np.mean([1, 1, 3]), np.std([1, 1, 3])])
    np.testing.assert_allclose(a["target_rotation_deg"], [2.0, 1.0])
