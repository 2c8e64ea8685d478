"""Issue 35: the planner reaches every target inside the positive span of the stable directions.

Planning only (no simulation): on every convex and MIT object, CoMs drawn uniformly in the
convex hull shrunk by COM_MARGIN_M (N_COMS per object, seeded), the CoM region the octagon of
REGION_RADIUS_M around each, 64 outline contacts with the normal bound DELTA, and N_TARGETS
target directions at TARGET_M. The reference for "inside the positive span" is a non-negative
least-squares fit of the target by every stable direction (scipy.optimize.nnls), not the
planner's own angular-gap test. Every target inside it must be planned, and the pushes must
add up to the target (or, for one push, stop within the tolerance); every target outside it
must be refused as not reachable.
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from scipy.optimize import nnls

from evtjax.errors import EvtjaxError
from evtjax.estimate.contacts import outline_contacts
from evtjax.objects import load_library, sample_in_convex_polygon
from evtjax.zmtep import planner

DELTA = math.radians(3.0)
REGION_RADIUS_M = 3e-3
COM_MARGIN_M = 5e-3
N_COMS = 3
N_TARGETS = 9
TARGET_M = 0.1
SPAN_RESIDUAL_M = 1e-6  # the nnls residual of a target inside the positive span (float32 dirs)
EXACT_M = 1e-9


def _objects():
    library = load_library()
    return [
        name
        for name, spec in library.items()
        if spec.category.startswith("convex") or name.startswith("mit-")
    ]


def _stable_sets(name: str):
    """(CoM, StableSet or None) for N_COMS CoMs uniform in the shrunk hull of `name`."""
    spec = load_library()[name]
    inner = spec.polygon.convex_hull.buffer(-COM_MARGIN_M)
    vertices = np.asarray(inner.exterior.coords)[:-1]
    key = jax.random.fold_in(jax.random.key(35), sum(map(ord, name)))
    coms = np.asarray(sample_in_convex_polygon(key, vertices, N_COMS), dtype=float)
    contacts = outline_contacts(spec, 64, DELTA)
    octagon = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], 1)
    out = []
    for com in coms:
        region = planner.PlanningRegion.from_outline(com + REGION_RADIUS_M * octagon)
        try:
            stable = planner.plan_configurations(spec, contacts, region, jax.random.key(0))
        except EvtjaxError:
            stable = None  # no configuration at all: nothing to plan with
        out.append((com, stable))
    return out


@pytest.mark.parametrize("name", _objects())
def test_every_target_in_the_positive_span_is_planned(name):
    tol = planner.TranslateConfig().tolerance
    counts = {"planned": 0, "outside": 0, "beyond_detour": 0}
    angles = np.radians(np.arange(N_TARGETS) * 360.0 / N_TARGETS + 7.0)
    for com, stable in _stable_sets(name):
        if stable is None:
            continue
        d = stable.configs["direction"]
        for angle in angles:
            target = TARGET_M * np.array([math.cos(angle), math.sin(angle)])
            _, residual = nnls(d.T.astype(float), target)
            inside = residual <= SPAN_RESIDUAL_M
            where = f"{name} CoM {np.round(com * 1e3, 1)} target {math.degrees(angle):.0f} deg"
            if not inside:
                with pytest.raises(EvtjaxError, match="not reachable"):
                    planner.plan_translation(stable, target)
                counts["outside"] += 1
                continue
            plan = planner.plan_translation(stable, target)  # must not raise
            reached = sum(p.distance * p.direction for p in plan.pushes)
            assert all(p.distance >= 0 for p in plan.pushes), where
            if len(plan.pushes) == 1:
                assert np.linalg.norm(reached - target) <= tol + EXACT_M, where
            else:
                np.testing.assert_allclose(reached, target, atol=EXACT_M, err_msg=where)
            counts["planned"] += 1
            counts["beyond_detour"] += plan.note is not None
            assert (plan.note is not None) == (plan.detour > planner.TranslateConfig().max_detour)
    print(name, counts)
    assert counts["planned"] > 0, counts


def test_least_detour_pair_beyond_the_limit():
    """Two stable directions 170 deg apart span a target between them only with a long detour:
    beyond max_detour the pair is still planned, with a note, and its distances are Eq. 6's."""
    a, b = math.radians(85.0), math.radians(-85.0)
    directions = np.array([[math.cos(a), math.sin(a)], [math.cos(b), math.sin(b)]])
    spec = load_library()["rectangle"]
    region = planner.PlanningRegion.from_outline(spec.hull * 0.1)
    configs = {
        "contacts": np.zeros((2, 2, 2)),
        "direction": directions,
        "width": np.array([0.05, 0.05]),
        "margin": np.array([1e-3, 1e-3]),
        "delta": np.zeros(2),
    }
    stable = planner.StableSet(configs, np.array([True, True]), 2, region, 0.8)
    target = np.array([0.1, 0.0])
    plan = planner.plan_translation(stable, target)
    # Closed form: each push travels |t| / (2 cos 85 deg) along its direction.
    expected = 0.1 / (2 * math.cos(a))
    assert [p.distance for p in plan.pushes] == pytest.approx([expected, expected])
    assert plan.detour == pytest.approx(1 / math.cos(a))
    assert plan.note is not None and "least detour" in plan.note
    # Within a limit that allows it, the same pair and no note.
    roomy = planner.TranslateConfig(max_detour=20.0)
    assert planner.plan_translation(stable, target, roomy).note is None
    with pytest.raises(EvtjaxError, match="max_detour"):
        planner.TranslateConfig(max_detour=0.5)
    # The opposite target lies outside their positive span: refused, naming the gap.
    with pytest.raises(EvtjaxError, match="not reachable.*largest gap"):
        planner.plan_translation(stable, -target)
