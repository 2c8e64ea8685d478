"""Issue 15: the modified ZMTEP with the defaults (85 mm stroke, perceived normals, the nominal
assumed friction) spans the plane on every object, and planning with an assumed friction is
sound for every true friction at least as large.

Spanning is checked against shapely (directions positively span R^2 exactly when the origin is
strictly inside the convex hull of their unit vectors); soundness in the quasi-static engine,
whose jaw solves the contact forces of the theory the planner relies on.
"""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest
from shapely.geometry import MultiPoint, Point

from evtjax.cli import main
from evtjax.objects import PAPER_OBJECTS, load_library
from evtjax.perception import Camera, perceive
from evtjax.sim.push import make_params
from evtjax.sim.scene import SceneConfig, build_scene
from evtjax.types import Contacts
from evtjax.zmtep import execute, planner

MIT_OBJECTS = tuple(f"mit-{n}" for n in ("butter", "ellip1", "ellip2", "ellip3", "hex"))
MIT_OBJECTS += tuple(f"mit-{n}" for n in ("rect1", "rect2", "rect3", "tri1", "tri2", "tri3"))
REGION_RADIUS_M = 5e-3  # the translation study's CoM region: an octagon around the true CoM
TARGET_STEP_DEG = 10.0
# Pure translation in the quasi-static engine: the theory's model, so no rotation at all.
TRANSLATES_DEG = 0.05
# Far below the assumed friction the limit rays leave the true cones: some push must turn.
TURNS_DEG = 1.0
OFFSET_M = 4e-3  # inside the octagon's inscribed circle (4.6 mm)
PUSH_M = 0.04


@pytest.fixture(scope="module")
def library():
    return load_library()


def _octagon(centre):
    a = np.arange(8) * np.pi / 4
    return planner.PlanningRegion.from_outline(
        centre + REGION_RADIUS_M * np.stack([np.cos(a), np.sin(a)], 1)
    )


def _coms(spec):
    """The study's true CoMs: each lead-block configuration, or the centroid (MIT objects)."""
    return [spec.mass_properties(c).com_xy for c in sorted(spec.configs)] or [np.zeros(2)]


def _spans_reference(directions) -> bool:
    hull = MultiPoint([tuple(d) for d in directions]).convex_hull
    return hull.geom_type == "Polygon" and hull.buffer(-1e-9).contains(Point(0.0, 0.0))


def test_defaults_span_the_plane_on_every_object(library):
    """Every object of the library and of the MIT set (perceived at 2 px/mm, seed 0, 64
    contacts), every study CoM: with TranslateConfig() (85 mm, nominal friction) the stable
    directions positively span R^2 (shapely agrees), and on the convex objects a plan exists
    for a 100 mm target every 10 deg, ending within the tolerance or exactly (Eq. 6)."""
    config = planner.TranslateConfig()
    assert config.max_stroke == pytest.approx(85e-3) and config.assumed_mu_p is None
    angles = np.radians(np.arange(0.0, 360.0, TARGET_STEP_DEG))
    targets = 0.1 * np.stack([np.cos(angles), np.sin(angles)], 1)
    for name in PAPER_OBJECTS + MIT_OBJECTS:
        spec = library[name]
        contacts = perceive(spec, Camera.fit(spec), jax.random.key(0), m=64)
        for com in _coms(spec):
            stable = planner.plan_configurations(spec, contacts, _octagon(com), jax.random.key(1))
            assert np.all(stable.configs["width"] <= config.max_stroke)
            assert stable.spans_plane and _spans_reference(stable.configs["direction"]), name
            if not spec.convex:
                continue
            for target in targets:
                plan = planner.plan_translation(stable, target)
                reached = sum(p.distance * p.direction for p in plan.pushes)
                assert np.linalg.norm(reached - target) <= config.tolerance + 1e-9, name
    # The reference itself: three directions 120 deg apart span, a half-plane's do not.
    third = np.radians([0.0, 120.0, 240.0])
    assert _spans_reference(np.stack([np.cos(third), np.sin(third)], 1))
    assert not _spans_reference(np.stack([np.cos(third / 2), np.sin(third / 2)], 1))
    assert planner.largest_gap(third) < math.pi <= planner.largest_gap(third / 2)


def test_nominal_friction_is_the_least_that_meets_eq5(library):
    spec = library["hexagon"]
    contacts = perceive(spec, Camera.fit(spec), jax.random.key(0), m=64)
    delta = np.asarray(contacts.delta)[np.asarray(contacts.valid)]
    mu = planner.nominal_mu_p(contacts)
    assert math.atan(mu) == pytest.approx(2 * delta.max(), rel=1e-6)
    stable = planner.plan_configurations(spec, contacts, _octagon(np.zeros(2)), jax.random.key(1))
    assert stable.assumed_mu_p == pytest.approx(mu) and stable.friction_ok.all()
    lower = planner.TranslateConfig(assumed_mu_p=0.9 * mu, limits="normal")
    below = planner.plan_configurations(
        spec, contacts, _octagon(np.zeros(2)), jax.random.key(1), config=lower
    )
    assert not below.friction_ok.all()


def test_assumed_friction_is_sound_at_or_above_it(library):
    """The rectangle (blocks A, perceived normals), its CoM region an octagon whose centre lies
    OFFSET_M from the true CoM (so the normals' lines alone do not meet on the CoM's push line,
    and friction must hold the moment): plans made with the nominal friction, three pushes per
    offset (+x, +y) across it, executed in the quasi-static engine. True frictions drawn above
    the assumed one (U[1, 3] times it, seed 15) translate without turning; far below it (0.1,
    0.05) the same pushes leave the cones and some turn."""
    spec = library["rectangle"]
    com = spec.mass_properties("A").com_xy
    contacts = perceive(spec, Camera.fit(spec), jax.random.key(0), m=64)
    plans, mu_a = [], set()
    for u in (np.array([1.0, 0.0]), np.array([0.0, 1.0])):
        stable = planner.plan_configurations(
            spec, contacts, _octagon(com + OFFSET_M * u), jax.random.key(1)
        )
        mu_a.add(round(stable.assumed_mu_p, 9))
        d = stable.configs["direction"]
        for k in np.argsort(-np.abs(d[:, 0] * u[1] - d[:, 1] * u[0]))[:3]:
            push = planner.configuration_push(stable, int(k), PUSH_M)
            plans.append(planner.Plan(PUSH_M * d[k], (push,)))
    (mu_a,) = mu_a  # the nominal friction depends on the perceived contacts only
    n = len(plans)
    above = mu_a * np.random.default_rng(15).uniform(1.0, 3.0, n)
    below = np.resize([0.1, 0.05], n)
    scene = build_scene(spec, SceneConfig(pusher="jaw"))
    params = make_params(
        spec, 2 * n, config="A", com=com, mu_p=np.concatenate([above, below]), speed=0.05
    )
    result = execute.execute_plans(scene, params, plans + plans, engine="quasistatic")
    turn = np.degrees(np.abs(result.relative_rotation[:, 0]))
    print(
        f"assumed mu_p {mu_a:.3f}; above: {np.round(turn[:n], 3)}, below: "
        f"{np.round(turn[n:], 2)} deg"
    )
    assert not result.broken.any()
    assert np.all(turn[:n] <= TRANSLATES_DEG)
    assert np.max(turn[n:]) >= TURNS_DEG


def test_translate_estimates_with_c_p_under_the_assumed_friction():
    """`evtjax translate` picks Algorithm 1's variant from the friction the plan asserts: C_p
    (evt1) where alpha_a >= delta - theta_e at every valid candidate (docs/theory.md's soundness
    bound for pushes along the perceived normal), which the nominal friction always meets, else
    +C_n (evt); with no assertion (estimate) +C_n."""
    from evtjax.pipeline import estimation_method

    delta = np.radians([4.0, 12.0, 30.0])
    n = np.tile([0.0, 1.0], (3, 1))
    contacts = Contacts(
        p=np.zeros((3, 2)),
        n=n,
        n_l=n,
        n_r=n,
        delta=delta,
        edge_id=np.zeros(3, np.int32),
        valid=np.array([True, True, False]),  # the invalid 30 deg candidate does not count
    )
    theta_e = math.radians(3.0)
    assert estimation_method(contacts, planner.nominal_mu_p(contacts), theta_e) == "evt1"
    assert estimation_method(contacts, math.tan(math.radians(9.0)), theta_e) == "evt1"
    assert estimation_method(contacts, math.tan(math.radians(8.9)), theta_e) == "evt"
    assert estimation_method(contacts, None, theta_e) == "evt"


def test_issue_15_example_translates_with_the_defaults(capsys):
    """Issue 15's own call, the defaults otherwise (85 mm stroke, perceived normals, the
    nominal assumed friction, native MuJoCo): the region estimated with C_p holds the true CoM,
    its stable directions span the plane, and one or two pushes end within the study's goals
    (2 mm, 1 deg) of the target. Before, +C_n left 1093 mm^2 and no configuration fitted."""
    argv = ["translate", "--object", "mit-rect1", "--target-mm=80,-60", "--com-mm=5,-3"]
    assert main([*argv, "--mu-p", "0.8", "--speed-mm-s", "30", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    print({k: out[k] for k in ("region_area_mm2", "n_configurations", "translation_error_mm")})
    assert out["estimate_method"] == "evt1" and out["true_com_in_region"]
    assert len(out["estimates"]) == 3  # the paper's three regions, intersected
    assert out["region_area_mm2"] <= min(e["area_mm2"] for e in out["estimates"]) + 1e-6
    assert out["spans_plane"] and 1 <= out["n_pushes"] <= 2
    assert out["translation_error_mm"] <= 2.0 and abs(out["rotation_error_deg"]) <= 1.0
    # Asked for explicitly, +C_n still runs: one estimate leaves the region too wide for 85 mm.
    assert main([*argv, "--method", "evt", "--estimates", "1", "--json"]) == 2
    assert "no stable configuration fits the stroke of 85 mm" in capsys.readouterr().err


def test_estimated_regions_intersect_or_contradict():
    """translate plans from where all its estimated regions agree: the common area of
    overlapping squares (shapely's own intersection as the reference); squares that only share
    an edge, or none, contradict the assumptions and are refused."""
    from shapely.geometry import box

    from evtjax.errors import EvtjaxError
    from evtjax.pipeline import intersect_regions

    squares = [box(0.0, 0.0, 0.02, 0.02), box(0.01, 0.005, 0.03, 0.025), box(0.0, 0.01, 0.02, 0.03)]
    region = intersect_regions(squares, "square")
    want = squares[0].intersection(squares[1]).intersection(squares[2])
    assert planner.region_area_mm2(region) == pytest.approx(want.area * 1e6)
    assert want.area * 1e6 == pytest.approx(100.0)  # x and y both in [10, 20] mm
    for apart in ([squares[0], box(0.02, 0.0, 0.04, 0.02)], [squares[0], box(0.05, 0, 0.06, 0.01)]):
        with pytest.raises(EvtjaxError, match="do not overlap"):
            intersect_regions(apart, "square")
