"""Calibration (issue 18): binned failure counts and their bounds, the union-bound choice of
Algorithm 1's pushes, and the files' refusals. The bounds are checked against
scipy.stats.beta.ppf (the one-sided Clopper–Pearson upper bound is the beta quantile), the
counts exactly; one tiny study on the MVT engine (32 single pushes) feeds the commands."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from shapely.geometry import Polygon

from evtjax import calibrated, calibration, region
from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.estimate.algorithm1 import EstimateConfig, run_algorithm1
from evtjax.estimate.contacts import outline_contacts
from evtjax.estimate.push_sources import mvt_push_fn
from evtjax.objects import get_object

KEY = {"category": "convex_polygonal", "edge": "straight", "d_e_mm": 2.0, "theta_e_deg": 3.0}


def _beta_upper(k: int, n: int) -> float:
    """One-sided 95% Clopper–Pearson upper bound, from the beta quantile directly."""
    return 1.0 if k == n else float(stats.beta.ppf(0.95, k + 1, n - k))


def _rows(x, failed, **extra) -> dict:
    n = len(x)
    cols = {k: np.full(n, v, dtype=object if isinstance(v, str) else float) for k, v in KEY.items()}
    cols |= {"applied_scale": np.ones(n), "normal_error_scale": np.ones(n)}
    cols |= {"delta_minus_alpha_deg": np.asarray(x, float)}
    return cols | {"failed": np.asarray(failed, bool)} | extra


def test_synthetic_table_recovers_counts_and_bounds():
    # Bins of delta - alpha at -10, -5, 0, 5 deg (edges every 2.5 deg) with known counts.
    planted = {-8.0: (200, 0), -4.0: (150, 3), 1.0: (100, 10), 6.0: (50, 20)}
    x = np.concatenate([np.full(n, v) for v, (n, _) in planted.items()])
    failed = np.concatenate([np.arange(n) < k for n, k in planted.values()])
    bins = calibration.bin_rule("evt1", _rows(x, failed))
    found = {b["bin"]: b for b in bins}
    edges = calibrated.DELTA_MINUS_ALPHA_EDGES_DEG
    for v, (n, k) in planted.items():
        b = found[int(calibration.bin_index([v], edges)[0])]
        assert (b["n"], b["failures"]) == (n, k)
        assert b["lo"] <= v < b["hi"]
        assert b["upper"] == pytest.approx(_beta_upper(k, n), rel=1e-9)
    assert sum(b["n"] for b in bins) == len(x)
    mono = [b["upper_monotone"] for b in sorted(bins, key=lambda b: b["bin"])]
    assert all(a <= b for a, b in zip(mono, mono[1:], strict=False))
    # The monotone bound of a bin is the pooled bound of it and every later bin (or more).
    b1 = found[int(calibration.bin_index([1.0], edges)[0])]
    assert b1["upper_monotone"] >= _beta_upper(30, 150)
    assert b1["upper_monotone"] == pytest.approx(max(_beta_upper(33, 300), _beta_upper(30, 150)))


def test_known_rates_lie_under_their_bounds():
    # Rates growing with delta - alpha, drawn with a fixed seed (N = 40,000): each bin's true
    # rate lies below its bound and inside the two-sided interval of what was counted.
    rng = np.random.default_rng(0)
    x = rng.uniform(-20.0, 20.0, 40_000)
    rate = np.clip(0.002 + 0.01 * (x + 20.0) / 40.0, 0, 1)
    failed = rng.uniform(size=x.size) < rate
    bins = calibration.bin_rule("band", _rows(x, failed))
    for b in bins:
        if b["n"] < 100 or b["lo"] is None or b["hi"] is None:
            continue
        k, n = b["failures"], b["n"]
        mid = 0.002 + 0.01 * ((b["lo"] + b["hi"]) / 2 + 20.0) / 40.0  # the bin's mean rate
        assert mid <= b["upper_monotone"]
        lo = 0.0 if k == 0 else stats.beta.ppf(0.0005, k, n - k + 1)
        assert lo <= mid <= stats.beta.ppf(0.9995, k + 1, n - k)  # 99.9% two-sided


def test_monotone_the_other_way_for_alpha_over_delta():
    # ZMTEP: the failure rate only grows as alpha / delta shrinks.
    bounds = calibration.monotone_bounds([10, 0, 40, 100], [5, 0, 2, 0], grows=False)
    assert all(a >= b for a, b in zip(bounds, bounds[1:], strict=False))
    # The largest ratio's rate is at most the pooled rate of all four bins (7 in 150), the
    # next one's at most that of the first three (7 in 50), the empty bin's that of the first.
    assert bounds[3] == pytest.approx(_beta_upper(7, 150))
    assert bounds[2] == pytest.approx(_beta_upper(7, 50))
    assert bounds[1] == bounds[0] == pytest.approx(_beta_upper(5, 10))


def test_union_bound_choice_meets_the_target_at_least_cost():
    costs, uppers = [1.0, 2.0, 3.0], [0.01, 0.002, 0.0001]
    for target, rounds in ((0.99, 8), (0.999, 8), (0.9, 8), (0.99, 3)):
        chosen = calibrated.choose_schedule(costs, uppers, rounds, target)
        assert len(chosen) == rounds
        assert sum(uppers[i] for i in chosen) <= 1 - target
        total = sum(costs[i] for i in chosen)
        uniform = [
            rounds * c for c, u in zip(costs, uppers, strict=True) if rounds * u <= 1 - target
        ]
        assert total <= min(uniform)
    # 0.99 over 8 pushes: 4 pushes at 0.002 and 4 at 0.0001 (0.0084), cheaper than 8 at 0.0001.
    assert sorted(calibrated.choose_schedule(costs, uppers, 8, 0.99)) == [1] * 4 + [2] * 4
    with pytest.raises(EvtjaxError, match="cannot be met"):
        calibrated.choose_schedule(costs, uppers, 8, 0.99999)


TINY = """\
# Issue 18's calibration test: 32 single pushes on the MVT engine.
name = "calib_tiny"
experiment = "single_push"
objects = ["rectangle"]
trials = 32
chunk_size = 16
seed = 4

[physics]
engine = "mvt"

[true]
mu_p = {uniform = [0.02, 0.04]}

[assumed]
delta_deg = 3.0
"""


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("calib")
    study = root / "tiny.toml"
    study.write_text(TINY)
    assert main(["run", str(study), "--out", str(root / "run")]) == 0
    assert main(["calibrate", str(root / "run"), "--out", str(root / "calib.json")]) == 0
    return root


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_calibrate_records_the_sources(tiny_run):
    calib = json.loads((tiny_run / "calib.json").read_text())
    assert calib["format_version"] == calibration.FORMAT_VERSION
    (source,) = calib["sources"]
    manifest = json.loads((tiny_run / "run" / "manifest.json").read_text())
    assert source["study_sha256"] == manifest["study_sha256"]
    assert (source["seed"], source["engine"], source["rows"]) == (4, "mvt", 32)
    assert source["versions"]["evtjax"] == manifest["versions"]["evtjax"]
    band = calib["rules"]["band"]
    assert sum(b["n"] for b in band) == 32  # MVT engine: the band rule is sound, no failures
    assert sum(b["failures"] for b in band) == 0
    filled = [b for b in band if b["n"]]
    assert [b["upper"] for b in filled] == [pytest.approx(_beta_upper(0, 32))]


def test_unfinished_run_is_refused(tiny_run, capsys):
    part = tiny_run / "part"
    assert main(["run", str(tiny_run / "tiny.toml"), "--out", str(part), "--chunks", "0:1"]) == 0
    capsys.readouterr()
    assert main(["calibrate", str(part), "--out", str(tiny_run / "x.json")]) == 2
    line = _one_line(capsys)
    assert str(part) in line and "not a finished run (1/2 chunks done" in line
    assert not (tiny_run / "x.json").exists()


FRICTION = """\
# Issue 18's zmtep_push test: 6 single ZMTEP pushes on the quasi-static engine.
name = "friction_tiny"
experiment = "friction_condition"
objects = ["rectangle"]
trials = 6
chunk_size = 6
seed = 5

[physics]
engine = "quasistatic"
distance_mm = 40.0

[planner]
max_stroke_mm = 200.0
"""


@pytest.fixture(scope="module")
def friction_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("friction")
    (root / "friction.toml").write_text(FRICTION)
    assert main(["run", str(root / "friction.toml"), "--out", str(root / "run"), "--quiet"]) == 0
    return root


def test_friction_condition_records_the_separation(friction_run):
    from evtjax.study.store import read_results

    r = read_results(friction_run / "run")
    planned = r["planned"]
    assert planned.any()
    # Against the executed contacts' columns, and the 5 mm octagon's extent across any
    # direction: between its two widths, 2 r cos(22.5 deg) and 2 r.
    dx, dy = (r[f"contact_1_{a}_mm"] - r[f"contact_0_{a}_mm"] for a in "xy")
    np.testing.assert_allclose(r["contact_separation_mm"][planned], np.hypot(dx, dy)[planned])
    width = r["region_width_mm"][planned]
    assert np.all((width >= 10 * np.cos(np.pi / 8) - 1e-9) & (width <= 10 + 1e-9))
    ratio = r["separation_over_region_width"]
    np.testing.assert_allclose(ratio[planned], r["contact_separation_mm"][planned] / width)
    assert np.isnan(ratio[~planned]).all()
    out = friction_run / "calib.json"
    assert main(["calibrate", str(friction_run / "run"), "--out", str(out)]) == 0
    bins = json.loads(out.read_text())["rules"]["zmtep_push"]
    kept = planned & ~r["broken"]
    assert {b["separation_bin"] for b in bins} == set(calibrated.separation_bin(ratio[kept]))
    assert sum(b["n"] for b in bins) == kept.sum()


def test_friction_run_without_the_separation_is_refused(friction_run, capsys, monkeypatch):
    # A run from before the column: its results as they were, less that column.
    read = calibration.read_results

    def older(run_dir):
        return {k: v for k, v in read(run_dir).items() if k != "separation_over_region_width"}

    monkeypatch.setattr(calibration, "read_results", older)
    out = friction_run / "old.json"
    assert main(["calibrate", str(friction_run / "run"), "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert f"{friction_run / 'run'}: no column separation_over_region_width (" in line
    assert "rerun it" in line and not out.exists()


def _estimate(calib: Path, *extra) -> list[str]:
    return [
        "estimate",
        "--object",
        "rectangle",
        "--com-mm",
        "10,5",
        "--engine",
        "mvt",
        "--exact-normals",
        "--calibration",
        str(calib),
        *extra,
    ]


def test_other_format_version_or_bins_refused(tiny_run, tmp_path, capsys):
    calib = json.loads((tiny_run / "calib.json").read_text())
    other = tmp_path / "other.json"
    other.write_text(json.dumps(calib | {"format_version": 1}))  # before separation_bin
    assert main(_estimate(other, "--target-containment", "0.5")) == 2
    assert _one_line(capsys).endswith(f"{other}: format_version: expected 2, got 1")
    # The file's bins are for d_e 2 mm: an estimate assuming 5 mm is refused, naming the field.
    assert (
        main(_estimate(tiny_run / "calib.json", "--target-containment", "0.5", "--d-e-mm", "5"))
        == 2
    )
    line = _one_line(capsys)
    assert f"{tiny_run / 'calib.json'}: rules.band.d_e_mm: expected a bin for 5.0" in line


def test_estimate_meets_the_target_by_the_union_bound(tiny_run, capsys):
    argv = _estimate(tiny_run / "calib.json", "--target-containment", "0.8", "--pushes", "2")
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    c = out["calibration"]
    assert [p["upper"] for p in c["pushes"]] == [pytest.approx(_beta_upper(0, 32), abs=1e-6)] * 2
    assert out["predicted_containment"] == c["predicted_containment"]
    made = out["n_pushes"]
    assert out["predicted_containment"] == pytest.approx(1 - made * _beta_upper(0, 32), abs=1e-5)
    assert out["predicted_containment"] >= 0.8
    assert c["area_cost_mm2"] == pytest.approx(c["area_mm2"] - c["uncalibrated_area_mm2"], abs=1e-3)
    # 32 pushes bound one push's failure at 0.089: three pushes cannot keep 0.8.
    assert (
        main(_estimate(tiny_run / "calib.json", "--target-containment", "0.8", "--pushes", "3"))
        == 2
    )
    assert "cannot be met" in _one_line(capsys)


def test_estimate_flags_go_together(tiny_run, capsys):
    assert main(_estimate(tiny_run / "calib.json")) == 2
    assert _one_line(capsys).endswith("--calibration: needs --target-containment P for estimate")
    argv = ["estimate", "--object", "rectangle", "--engine", "mvt", "--target-containment", "0.9"]
    assert main(argv) == 2
    assert _one_line(capsys).endswith("--target-containment: needs --calibration CALIB.json")
    assert main(_estimate(tiny_run / "calib.json", "--target-containment", "1")) == 2
    assert "--target-containment" in _one_line(capsys)


def test_without_calibration_nothing_changes(capsys):
    # No calibration keys in the JSON; and a schedule of the variant at scale 1 for every push
    # is the uncalibrated run, field for field (the schedule path changes nothing by itself).
    argv = ["estimate", "--object", "rectangle", "--com-mm", "10,5", "--engine", "mvt"]
    assert main([*argv, "--exact-normals", "--pushes", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "predicted_containment" not in out and "calibration" not in out
    # Four trials on a 64 grid, 64 candidates: the batch of COM_STUDY below (one compile).
    spec = get_object("triangle")
    grid = region.make_grid([spec.hull], n=64)[0]
    com = np.array([[0.004, -0.002], [-0.01, 0.003], [0.0, 0.01], [0.008, 0.004]])
    contacts = jax.tree.map(lambda x: jnp.broadcast_to(x, (4, *x.shape)), outline_contacts(spec))
    push_fn = mvt_push_fn(spec, com, np.array([0.1, 0.6, 0.3, 0.9]))
    base = EstimateConfig(variant="evt1", pushes=3)
    scheduled = dataclasses.replace(base, schedule=(("evt1", 1.0),) * 3)
    a, b = (
        run_algorithm1(spec, grid, contacts, com, push_fn, jax.random.key(2), c)
        for c in (base, scheduled)
    )
    for field in dataclasses.fields(a):
        if field.name != "regions":
            np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name))
    np.testing.assert_array_equal(a.regions.bits, b.regions.bits)


def _zmtep_rows(planted: dict) -> dict:
    """zmtep_push rows of the convex polygonal category, shuffled (seed 0): planted maps
    (separation over region width, alpha / delta) to (pushes, failures)."""
    sep = np.concatenate([np.full(n, s) for (s, _), (n, _) in planted.items()])
    ratio = np.concatenate([np.full(n, r) for (_, r), (n, _) in planted.items()])
    failed = np.concatenate([np.arange(n) < k for n, k in planted.values()])
    order = np.random.default_rng(0).permutation(len(sep))
    return {
        "category": np.full(len(sep), "convex_polygonal"),
        "separation_bin": calibrated.separation_bin(sep[order]),
        "alpha_over_delta": ratio[order],
        "failed": failed[order],
    }


def _zmtep_calibration(tmp_path: Path, planted: dict | None = None) -> dict:
    """A calibration file with zmtep_push bins only; by default, in every separation bin, 40
    pushes at alpha / delta 1.2 of which 8 rotated and 200 at 3.5 with none."""
    if planted is None:
        middles = [1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 14.0, 20.0]  # one per separation bin
        planted = {(s, r): c for s in middles for r, c in ((1.2, (40, 8)), (3.5, (200, 0)))}
    calib = {
        "format": calibration.FORMAT,
        "format_version": calibration.FORMAT_VERSION,
        "bin_edges": calibrated.bin_edges(),
        "rules": {"zmtep_push": calibration.bin_rule("zmtep_push", _zmtep_rows(planted))},
    }
    path = tmp_path / "zmtep.json"
    calibration.write_calibration(path, calib)
    return calibrated.load_calibration(path)


def test_zmtep_rates_are_recovered_per_separation_bin(tmp_path):
    # Separations 3 (bin [2, 4)) and 9 ([8, 10)) region widths: 20 in 100 rotated at alpha /
    # delta 3.5 in the first, none of 100 in the second (and 5 in 50 at 1.2).
    planted = {(3.0, 3.5): (100, 20), (9.0, 3.5): (100, 0), (9.0, 1.2): (50, 5)}
    bins = calibration.bin_rule("zmtep_push", _zmtep_rows(planted))
    at = {(b["separation_bin"], b["bin"]): b for b in bins}
    assert {b["separation_bin"] for b in bins} == set(calibrated.separation_bin([3, 9])) == {1, 4}
    for (s, r), (n, k) in planted.items():
        (sep,) = calibrated.separation_bin([s])
        (b,) = calibration.bin_index([r], calibrated.ALPHA_OVER_DELTA_EDGES)
        assert (at[(sep, b)]["n"], at[(sep, b)]["failures"]) == (n, k)
        assert at[(sep, b)]["upper"] == pytest.approx(_beta_upper(k, n), rel=1e-9)
    assert sum(b["n"] for b in bins) == 250
    # Monotone within a separation bin only: at 3.5 ([3, 4), bin 7) the second's bound pools
    # its own bins at and below 3.5 (5 in 150), never the first bin's 20 failures (25 in 250).
    assert at[(4, 7)]["upper_monotone"] == pytest.approx(_beta_upper(5, 150))
    assert at[(1, 7)]["upper_monotone"] == pytest.approx(_beta_upper(20, 100))
    calib = _zmtep_calibration(tmp_path, planted)
    alpha, delta = np.radians(7.0), np.radians([2.0, 2.0, 2.0])  # alpha / delta 3.5
    success = calibrated.configuration_success(
        calib, "convex_polygonal", alpha, delta, [3.0, 9.0, 30.0]
    )
    # 30 region widths: a separation bin no push fell in, so nothing is known (bound 1).
    assert success == pytest.approx([1 - _beta_upper(20, 100), 1 - _beta_upper(5, 150), 0.0])


def test_configuration_success_uses_its_own_separation(tmp_path):
    from evtjax.zmtep.planner import PlanningRegion, StableSet, separation_over_region_width

    calib = _zmtep_calibration(tmp_path, {(3.0, 3.5): (100, 20), (9.0, 3.5): (100, 0)})
    # A 10 mm square region and two configurations pushing along +x with the same delta:
    # contacts 30 mm and 90 mm apart (3 and 9 region widths across the push).
    square = np.array([[0, 0], [0.01, 0], [0.01, 0.01], [0, 0.01]])
    region = PlanningRegion.from_outline(square, "test")
    contacts = np.array([[[0.0, -0.01], [0.0, 0.02]], [[0.0, -0.04], [0.0, 0.05]]])
    directions = np.array([[1.0, 0.0], [1.0, 0.0]])
    separation, width, ratio = separation_over_region_width(contacts, directions, region.hull)
    miny, maxy = Polygon(square).bounds[1::2]  # the extent across +x, from shapely
    np.testing.assert_allclose(width, [maxy - miny] * 2, atol=1e-12)
    np.testing.assert_allclose((separation, ratio), ([0.03, 0.09], [3.0, 9.0]), atol=1e-12)
    configs = {
        "direction": directions,
        "width": np.array([0.08, 0.08]),
        "contacts": contacts,
        "margin": np.array([0.01, 0.01]),
        "delta": np.radians([2.0, 2.0]),
    }
    stable = StableSet(configs, np.array([True, True]), 2, region, float(np.tan(np.radians(7.0))))
    ranked = calibrated.calibrated_stable(calib, "convex_polygonal", stable)
    assert ranked.success == pytest.approx([1 - _beta_upper(20, 100), 1 - _beta_upper(0, 100)])
    # The other way round, each keeps its own bin's bound.
    swapped = dataclasses.replace(stable, configs=configs | {"contacts": contacts[::-1]})
    again = calibrated.calibrated_stable(calib, "convex_polygonal", swapped)
    assert again.success == pytest.approx(ranked.success[::-1])


def test_translate_prefers_the_highest_calibrated_success(tmp_path):
    from evtjax.zmtep.planner import PlanningRegion, StableSet, TranslateConfig, plan_translation

    calib = _zmtep_calibration(tmp_path)
    alpha = np.radians(10.0)
    delta = np.radians([10.0 / 1.2, 10.0 / 3.5])  # alpha / delta 1.2 and 3.5
    success = calibrated.configuration_success(calib, "convex_polygonal", alpha, delta, [9, 9])
    # 1.2 lies in the bin [1, 1.5): its rate is at most the pooled one of it and the bins below
    # (8 in 40); 3.5 in [3, 4): pooled with everything below it (8 in 240).
    assert success == pytest.approx([1 - _beta_upper(8, 40), 1 - _beta_upper(8, 240)])
    with pytest.raises(EvtjaxError, match=r"rules\.zmtep_push\.category: expected a bin for"):
        calibrated.configuration_success(calib, "concave_curved", alpha, delta, [9, 9])
    # Two configurations along the target: the wider one is the uncalibrated choice, the one
    # with the larger alpha / delta the calibrated one.
    configs = {
        "direction": np.array([[1.0, 0.0], [1.0, 0.0]]),
        "width": np.array([0.08, 0.05]),
        "contacts": np.zeros((2, 2, 2)),
        "margin": np.array([0.01, 0.01]),
        "delta": delta,
    }
    region = PlanningRegion.from_outline(np.array([[0, 0], [0.01, 0], [0, 0.01]]), "test")
    stable = StableSet(configs, np.array([True, True]), 2, region, float(np.tan(alpha)))
    target = np.array([0.08, 0.0])
    assert plan_translation(stable, target, TranslateConfig()).pushes[0].width == 0.08
    ranked = dataclasses.replace(stable, success=success)
    (push,) = plan_translation(ranked, target, TranslateConfig()).pushes
    assert (push.width, push.success) == (0.05, pytest.approx(success[1]))


# ---------------------------------------------------------------------------------------------
# Studies with a calibration (com_estimation, translation): the fields, the columns, the report

# 4 trials, 64 candidates (the default) on a 64 grid: the batch of test_study.py's suite and
# smoke estimates, so in a run of the whole suite the variants' compiles are shared.
COM_STUDY = """\
# held-out check, tiny
name = "com_cal"
experiment = "com_estimation"
objects = ["rectangle"]
trials = 4
chunk_size = 4
seed = 3
[physics]
engine = "mvt"
[true]
com = "hull"
[normals]
source = "exact"
[algorithm]
methods = ["evt"]
pushes = 2
grid = 64
"""


def _study(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("extra", "field", "expected"),
    [
        (
            'calibration = "missing.json"\ntarget_containment = 0.9\n',
            "algorithm.calibration",
            "no such calibration file",
        ),
        ("calibration = 3\ntarget_containment = 0.9\n", "algorithm.calibration", "a file path"),
        (
            'calibration = "c.json"\ntarget_containment = 1.0\n',
            "algorithm.target_containment",
            "expected a number in (0, 1), got 1.0",
        ),
        (
            'calibration = "c.json"\ntarget_containment = 0\n',
            "algorithm.target_containment",
            "expected a number in (0, 1), got 0.0",
        ),
        (
            "target_containment = 0.9\n",
            "algorithm.target_containment",
            "expected algorithm.calibration beside it",
        ),
        (
            'calibration = "c.json"\n',
            "algorithm.calibration",
            "expected algorithm.target_containment beside it",
        ),
        (
            'calibration = "bad.json"\ntarget_containment = 0.9\n',
            "algorithm.calibration",
            'format: expected "evtjax-calibration"',
        ),
    ],
)
def test_study_calibration_fields_are_checked(tiny_run, tmp_path, extra, field, expected):
    from evtjax.study.loading import load_studies

    (tmp_path / "c.json").write_bytes((tiny_run / "calib.json").read_bytes())
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    path = _study(tmp_path, COM_STUDY + extra)
    with pytest.raises(EvtjaxError) as err:
        load_studies(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {field}: "), message
    assert expected in message and "\n" not in message


def test_translation_calibration_field_is_checked(tmp_path):
    from evtjax.study.loading import load_studies

    text = 'name = "t"\nexperiment = "translation"\nobjects = ["rectangle"]\ntrials = 1\n'
    path = _study(tmp_path, text + '[planner]\ncalibration = "nowhere/c.json"\n')
    with pytest.raises(EvtjaxError, match=r"planner\.calibration: expected a calibration file"):
        load_studies(path)


def test_calibrated_com_estimation_columns_and_report(tiny_run, tmp_path):
    """4 trials on the MVT engine at targets 0.8 (met: 2 pushes bounded at 0.0895 each by the
    tiny run's 32 pushes) and 0.99 (refused); the evt columns are those of the same study
    without a calibration, value for value."""
    from evtjax.study.store import read_results

    calib = tiny_run / "calib.json"
    parts = []
    for name, target in (("met", 0.8), ("refused", 0.99)):
        lines = COM_STUDY.splitlines()[2:]
        body = "".join(f"[parts.{x[1:]}\n" if x.startswith("[") else f"{x}\n" for x in lines)
        parts.append(
            f'[[parts]]\nname = "{name}"\n{body}calibration = "{calib}"\n'
            f"target_containment = {target}\n"
        )
    suite = _study(tmp_path, '# tiny\nname = "s"\n' + "\n".join(parts), "suite.toml")
    plain = _study(tmp_path, COM_STUDY, "plain.toml")
    assert main(["run", str(suite), "--out", str(tmp_path / "cal"), "--quiet"]) == 0
    assert main(["run", str(plain), "--out", str(tmp_path / "plain"), "--quiet"]) == 0
    met, refused = (read_results(tmp_path / "cal" / p) for p in ("met", "refused"))
    without = read_results(tmp_path / "plain")
    union = 1.0 - met["evt_calibrated_n_pushes"] * calibration.upper_bound(0, 32)
    np.testing.assert_allclose(met["predicted_containment"], union, atol=1e-9)
    assert (met["calibration_refused"] == "").all() and met["evt_calibrated_contained"].all()
    assert "cannot be met" in refused["calibration_refused"][0]
    assert np.isnan(refused["predicted_containment"]).all()
    for name, column in without.items():
        if name not in ("trial",):
            np.testing.assert_array_equal(met[name], column, err_msg=name)
    assert not {k for k in without if "calibrat" in k or "predicted" in k}
    report = (tmp_path / "cal" / "report.md").read_text()
    assert report.count("## Held-out validation") == 2
    assert "| convex polygonal | 0.8 | 4 | 0 | 0.8" in report
    assert (
        "| convex polygonal | 0.99 | 0 | 4 |" in report and "Refused by the calibration" in report
    )
    assert "Held-out" not in (tmp_path / "plain" / "report.md").read_text()


def test_calibrated_translation_columns_and_report(tmp_path):
    """One plan on the quasi-static engine, ranked by a zmtep_push-only calibration: the
    predicted success per plan and push beside the observed one, and the report's section."""
    from evtjax.study.store import read_results

    _zmtep_calibration(tmp_path)
    text = (
        '# tiny\nname = "t"\nexperiment = "translation"\nobjects = ["rectangle"]\ntrials = 1\n'
        '[physics]\nengine = "quasistatic"\n[planner]\nmax_stroke_mm = 200.0\n'
        'calibration = "zmtep.json"\n[target]\ndirection_deg = 90.0\ndistance_mm = 60.0\n'
    )
    path = _study(tmp_path, text)
    assert main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    r = read_results(tmp_path / "run")
    assert r["calibrated_planned"].all()
    pushes = [r[f"predicted_success_{k}"] for k in range(1, r["calibrated_n_pushes"][0] + 1)]
    union = max(0.0, 1.0 - sum(1.0 - p[0] for p in pushes))
    assert r["predicted_success"][0] == pytest.approx(union)
    rotation = np.fmax(
        r["calibrated_relative_rotation_deg_1"], r["calibrated_relative_rotation_deg_2"]
    )
    assert r["calibrated_succeeded"][0] == (rotation[0] <= calibrated.PLAN_MAX_ROTATION_DEG)
    assert "## Held-out validation" in (tmp_path / "run" / "report.md").read_text()
