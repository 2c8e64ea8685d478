"""Algorithm 1 batched over trials: containment, shrinking regions, the paper's accuracy, the CLI."""

from __future__ import annotations

import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evtjax import region
from evtjax.cli import main
from evtjax.estimate.algorithm1 import EstimateConfig, choose_pushes, run_algorithm1
from evtjax.estimate.contacts import outline_contacts
from evtjax.estimate.push_sources import mvt_push_fn, physics_push_fn
from evtjax.objects import PAPER_OBJECTS, get_object

N_IDEAL = 48  # trials per object with the ideal-MVT engine


def batch_contacts(contacts, b):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (b, *x.shape)), contacts)


@pytest.mark.parametrize("name", ["rectangle", "triangle", "ellipse", "l-shape", "crescent"])
@pytest.mark.parametrize("variant", ["band", "evt1"])
def test_exact_normals_no_execution_error_contain_and_shrink(name, variant):
    """Exact normals (delta = 0.2 deg), no applied execution error, the MVT deciding: the true
    CoM stays in every region, and every push shrinks the region until the trial stops.
    N = 48 CoMs uniform in the hull per object, seed 0, friction mu_p in [0.05, 1]."""
    spec = get_object(name)
    grid = region.make_grid([spec.hull], n=128)[0]
    key_com, key_mu, key_run = jax.random.split(jax.random.key(0), 3)
    com = np.asarray(spec.sample_com_in_hull(key_com, N_IDEAL))
    mu = np.asarray(jax.random.uniform(key_mu, (N_IDEAL,), minval=0.05, maxval=1.0))
    contacts = batch_contacts(outline_contacts(spec, 64, delta=math.radians(0.2)), N_IDEAL)
    config = EstimateConfig(variant=variant, applied_scale=0.0)
    rec = run_algorithm1(spec, grid, contacts, com, mvt_push_fn(spec, com, mu), key_run, config)
    assert rec.contained.all()
    areas = np.concatenate([rec.initial_area[:, None], rec.area], axis=1)
    shrink = np.diff(areas, axis=1)
    assert (shrink[rec.pushed] < 0).all()  # each push that ran made the region smaller
    assert (shrink[~rec.pushed] == 0).all()  # a stopped trial keeps its region
    assert np.mean(rec.area[:, -1] / rec.initial_area) < 0.5  # at least halved on average


def ideal_run(spec, com, mu, variant, key, n_grid=128, pushes=8):
    """Algorithm 1 on the ideal engine (the MVT decides), exact normals, execution errors drawn
    from `key` within d_e 2 mm and theta_e 3 deg: (B,) contained after every push,
    inconsistent."""
    grid = region.make_grid([spec.hull], n=n_grid)[0]
    config = EstimateConfig(variant=variant, pushes=pushes)
    contacts = batch_contacts(outline_contacts(spec, 64, d_e=config.d_e), len(com))
    rec = run_algorithm1(spec, grid, contacts, com, mvt_push_fn(spec, com, mu), key, config)
    return rec.contained.all(axis=1), rec.inconsistent, rec


@pytest.mark.parametrize("variant", ["band", "evt1"])
def test_ideal_engine_never_loses_the_com_on_any_object(variant):
    """The MVT deciding, so only the update rules can lose the CoM: d_e 2 mm and theta_e 3 deg
    applied within their bounds, exact normals, on all ten objects; 24 CoMs in the hull and 24
    from the lead blocks per object, mu_p uniform in [0.12, 0.85] (EVT 1 is provable there:
    alpha >= 6.8 deg > delta - theta_e for the curvature bounds of exact normals). Before the exact
    rules the concave objects lost it in 7 of 360 such trials."""
    for k, name in enumerate(PAPER_OBJECTS):
        spec = get_object(name)
        key_com, key_mu = jax.random.split(jax.random.key(100 + k))
        hull = np.asarray(spec.sample_com_in_hull(key_com, 24))
        names = sorted(spec.configs)
        blocks = np.stack([spec.mass_properties(names[i % len(names)]).com_xy for i in range(24)])
        com = np.concatenate([hull, blocks])
        mu = np.asarray(jax.random.uniform(key_mu, (48,), minval=0.12, maxval=0.85))
        contained, inconsistent, rec = ideal_run(spec, com, mu, variant, jax.random.key(k))
        assert contained.all(), (name, np.flatnonzero(~contained))
        assert not inconsistent.any(), name
        assert (rec.finger_contacts[rec.pushed] == 1).all()


def hull_grid(spec, step: float) -> np.ndarray:
    """(K, 2) m, the points of a `step` grid that lie inside the object's convex hull."""
    import shapely

    lo, hi = spec.hull.min(axis=0), spec.hull.max(axis=0)
    xs, ys = np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step)
    points = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    inside = shapely.contains_xy(
        shapely.Polygon(spec.hull).buffer(-1e-4), points[:, 0], points[:, 1]
    )
    return points[inside]


# The full check of issue 10 (5 mm grid, seeds 0-4) takes about ten minutes on the 2-core
# machine; the suite runs a 10 mm grid with seed 0. EVTJAX_FULL_GRID=1 runs the full one.
FULL_GRID = os.environ.get("EVTJAX_FULL_GRID") == "1"
# The 10 mm grids hold 81-108 CoMs: they run in batches of N_IDEAL (a multiple of SCORE_GROUP,
# 8), so every test of Algorithm 1 on the ideal engine here shares one compile per variant.
GRID_BATCH = N_IDEAL


@pytest.mark.parametrize("name", ["l-shape", "t-shape", "u-shape", "crescent", "c-ring"])
def test_ideal_engine_keeps_every_com_on_a_grid_over_concave_objects(name, capsys):
    """Every CoM on a grid over the hull of a concave object (the U's notch and the c-ring's
    hole included, where the CoM lies behind contacts), mu_p 0.12 and 0.85, both variants:
    contained after every push and never inconsistent. Ideal engine, exact normals, execution
    errors within d_e 2 mm and theta_e 3 deg."""
    spec = get_object(name)
    step, seeds = (5e-3, range(5)) if FULL_GRID else (10e-3, range(1))
    com = hull_grid(spec, step)
    # Padded (the last CoM repeated) to a multiple of GRID_BATCH, so the five objects share
    # one compile per variant; the padding is dropped from the counts. Each batch draws its
    # execution errors from its own key.
    padded = np.concatenate([com, np.repeat(com[-1:], -len(com) % GRID_BATCH, axis=0)])
    lost = inconsistent = 0
    for seed in seeds:
        for mu_p in (0.12, 0.85):
            for variant in ("band", "evt1"):
                for start in range(0, len(padded), GRID_BATCH):
                    batch = padded[start : start + GRID_BATCH]
                    mu = np.full(len(batch), mu_p)
                    key = jax.random.fold_in(jax.random.key(seed), start)
                    contained, bad, _ = ideal_run(spec, batch, mu, variant, key)
                    real = len(com) - start  # the batch's CoMs before the padding
                    lost += int(np.sum(~contained[:real]))
                    inconsistent += int(np.sum(bad[:real]))
    with capsys.disabled():
        print(
            f"\n{name}: {len(com)} CoMs on a {step * 1e3:g} mm grid x {len(seeds)} seeds x 2 "
            f"frictions x 2 variants: lost {lost}, inconsistent {inconsistent}"
        )
    assert lost == 0 and inconsistent == 0


def test_no_recompile_across_rounds():
    # The grid, batch and candidate count of the tests above (N_IDEAL CoMs, 64 candidates, a
    # 128 grid): in a run of the file the one compile is theirs, and no round adds another.
    spec = get_object("hexagon")
    grid = region.make_grid([spec.hull], n=128)[0]
    com = np.asarray(spec.sample_com_in_hull(jax.random.key(3), N_IDEAL))
    contacts = batch_contacts(outline_contacts(spec, 64, delta=math.radians(1.0)), N_IDEAL)
    before = choose_pushes._cache_size()
    run_algorithm1(
        spec,
        grid,
        contacts,
        com,
        mvt_push_fn(spec, com, np.full(N_IDEAL, 0.5)),
        jax.random.key(4),
        EstimateConfig(pushes=5),
    )
    assert (
        choose_pushes._cache_size() - before <= 1
    )  # one compile for this grid and batch, not one per round


def test_paper_settings_high_friction_convex_polygons():
    """Simulated pushes (native MuJoCo, pads), perceived-like normals (delta 1 deg), the paper's
    settings (8 pushes of 5 cm, d_e 2 mm, theta_e 3 deg, theta_PT 1 deg), mu_p 0.8: the true CoM
    stays contained and the mean error after 8 pushes on the convex polygons is at most 5 mm.
    N = 3 objects x 3 lead-block configurations, seed 1 (measured: see the printed mean)."""
    from evtjax.sim.push import make_params
    from evtjax.sim.scene import SceneConfig, build_scene

    errors = []
    for name in ("rectangle", "triangle", "hexagon"):
        spec = get_object(name)
        grid = region.make_grid([spec.hull])[0]
        configs = ["A", "B", "C"]
        com = np.stack([spec.mass_properties(c).com_xy for c in configs])
        params = jax.tree.map(
            lambda *xs: jnp.concatenate(xs),
            *[make_params(spec, 1, config=c, mu_p=0.8, mu_g=0.4, speed=0.05) for c in configs],
        )
        scene = build_scene(spec, SceneConfig(pressure="pads"))
        config = EstimateConfig()
        push_fn = physics_push_fn(scene, params, config.distance, config.theta_pt, "mujoco")
        contacts = batch_contacts(outline_contacts(spec, 64, delta=math.radians(1.0)), len(configs))
        rec = run_algorithm1(spec, grid, contacts, com, push_fn, jax.random.key(1), config)
        assert not rec.broken.any()
        assert rec.contained.all(), name
        errors.extend(rec.error[:, -1])
    mean_mm = 1e3 * float(np.mean(errors))
    print(
        f"\nAlgorithm 1, mu_p 0.8, convex polygons: mean error after 8 pushes {mean_mm:.2f} mm (N = {len(errors)})"
    )
    assert mean_mm <= 5.0


def test_estimate_cli_json(capsys):
    argv = [
        "estimate",
        "--object",
        "rectangle",
        "--blocks",
        "B",
        "--engine",
        "mvt",
        "--exact-normals",
        "--pushes",
        "4",
        "--json",
    ]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["pushes"]) == 4
    for rec in out["pushes"]:
        assert set(rec) >= {
            "contact_mm",
            "direction_deg",
            "actual_contact_mm",
            "actual_direction_deg",
            "dtheta_deg",
            "area_mm2",
            "estimate_mm",
            "error_mm",
            "contained",
        }
    assert out["contained"] and len(out["region_mm"]) >= 4
    assert out["error_mm"] == pytest.approx(
        math.dist(out["estimate_mm"], out["true_com_mm"]), abs=1e-2
    )
    areas = [p["area_mm2"] for p in out["pushes"]]
    assert areas == sorted(areas, reverse=True)


@pytest.mark.parametrize("method", ["qp-uniform", "qp-evt"])
def test_estimate_cli_qp_methods(capsys, method):
    """The QP baselines from the command line on simulated pushes (native MuJoCo, pads): keys of
    the JSON, one estimate per push, and the error within 5 mm after 6 pushes on the rectangle."""
    argv = [
        "estimate",
        "--object",
        "rectangle",
        "--blocks",
        "B",
        "--method",
        method,
        "--exact-normals",
        "--pushes",
        "6",
        "--engine",
        "mujoco",
        "--json",
    ]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == method and len(out["pushes"]) == 6
    assert {"region_mm", "estimate_mm", "error_mm", "contained"} <= set(out)
    assert out["error_mm"] < 5.0
    if method == "qp-evt":
        assert out["contained"] and out["pushes"][-1]["area_mm2"] > 0
    else:
        assert out["contained"] is None and out["region_mm"] == []


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--object", "nope"], "unknown object 'nope'"),
        (["--object", "rectangle", "--com-mm", "500,0"], "inside the convex hull"),
        (["--object", "mit-hex", "--blocks", "A"], "no lead-block configuration A"),
        (["--object", "rectangle", "--pushes", "0"], "--pushes: expected at least 1"),
    ],
)
def test_estimate_cli_bad_input(capsys, argv, message):
    assert main(["estimate", *argv, "--engine", "mvt", "--exact-normals"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_bench_estimate_json(capsys):
    assert (
        main(
            ["bench", "estimate", "--trials", "8", "--candidates", "16", "--repeats", "1", "--json"]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["ratio"] > 0 and out["raster_rounds_per_s"] > 0 and out["shapely_rounds_per_s"] > 0
    assert out["raster_over_exact_area_median"] >= 1.0  # the raster covers the exact region
