"""Studies end to end: validation, chunks, resume, merge, determinism, reports.

The experiment here is `single_push` with the ideal-MVT engine (no physics), so the runner's
machinery is tested in seconds; physics-backed studies have smoke tests of their own.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.study import MANIFEST, RESULTS, load_studies, load_study, read_results, run_study

TINY = """\
# A tiny study for the tests.
name = "tiny"
experiment = "single_push"
objects = ["rectangle", "ellipse"]
trials = 30
chunk_size = 12
seed = 7

[physics]
engine = "mvt"

[true]
mu_p = {grid = [0.05, 0.3, 0.8]}
com = "hull"

[assumed]
delta_deg = {uniform = [0.0, 8.0]}
"""


@pytest.fixture
def study_file(tmp_path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def results_bytes(out: Path) -> bytes:
    return (out / RESULTS).read_bytes()


def test_tiny_study_runs_and_reports(study_file, tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(study_file), "--out", str(out), "--quiet"]) == 0
    r = read_results(out)
    assert len(r["trial"]) == 60  # 2 objects x 30 trials; padding of the last chunk dropped
    assert sorted(set(r["object"])) == ["ellipse", "rectangle"]
    # Grid values are spread evenly over each object's trials.
    values, counts = np.unique(r["true_mu_p"][r["object"] == "rectangle"], return_counts=True)
    np.testing.assert_allclose(values, [0.05, 0.3, 0.8])
    assert counts.tolist() == [10, 10, 10]
    # The ideal MVT engine with the band rule: the guarantee holds in every trial.
    assert r["kept_band"].all()
    assert (r["sense"] == r["mvt_sense"]).all()
    report = (out / "report.md").read_text()
    assert "Clopper" in report and "0/60 = 0.00% (95% CI 0.00–" in report
    assert (out / "failure_vs_delta_minus_alpha.png").stat().st_size > 5000
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["chunks_done"] == [0, 1, 2, 3, 4, 5] and manifest["seed"] == 7
    assert manifest["versions"]["jax"] and len(manifest["study_sha256"]) == 64


def test_interrupted_and_resumed_equals_uninterrupted(study_file, tmp_path):
    study = load_study(study_file)
    whole = tmp_path / "whole"
    run_study(study, whole, progress=False)

    part = tmp_path / "part"

    def interrupt(chunk):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, part, progress=False, on_chunk=interrupt)
    manifest = json.loads((part / MANIFEST).read_text())
    assert manifest["chunks_done"] == [0]  # the finished chunk is kept
    assert len(read_results(part)["trial"]) == 12
    run_study(study, part, progress=False)
    assert results_bytes(part) == results_bytes(whole)


def test_chunks_run_apart_and_merged_equal_one_run(study_file, tmp_path):
    study = load_study(study_file)
    whole = tmp_path / "whole"
    run_study(study, whole, progress=False)
    a, b = tmp_path / "a", tmp_path / "b"
    # Later chunks first, on "another machine": the order must not matter.
    assert (
        main(["run", str(study_file), "--out", str(b), "--chunks", "3:", "--quiet", "--no-report"])
        == 0
    )
    assert (
        main(["run", str(study_file), "--out", str(a), "--chunks", ":3", "--quiet", "--no-report"])
        == 0
    )
    assert main(["merge", str(a), str(b), "--out", str(tmp_path / "merged")]) == 0
    assert results_bytes(tmp_path / "merged") == results_bytes(whole)


def test_changed_study_file_is_refused(study_file, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(study_file), "--out", str(out), "--chunks", "0:1", "--quiet"]) == 0
    study_file.write_text(TINY.replace("seed = 7", "seed = 8"))
    assert main(["run", str(study_file), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "different version" in err and str(study_file) in err
    assert json.loads((out / MANIFEST).read_text())["chunks_done"] == [0]


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("chunk_size = 12", "chunk_sise = 12", "chunk_sise"),
        ('engine = "mvt"', 'engin = "mvt"', "physics.engin"),
        ("trials = 30", 'trials = "thirty"', "trials"),
        (
            "delta_deg = {uniform = [0.0, 8.0]}",
            "delta_deg = {uniform = [8.0, 1.0]}",
            "assumed.delta_deg.uniform",
        ),
        ("delta_deg = {uniform = [0.0, 8.0]}", 'delta_deg = "wide"', "assumed.delta_deg"),
        ('objects = ["rectangle", "ellipse"]', 'objects = ["rectangle", "elipse"]', "objects[1]"),
        ("mu_p = {grid = [0.05, 0.3, 0.8]}", "mu_p = {grid = [-0.1, 0.3]}", "true.mu_p.grid"),
        ('com = "hull"', 'com = "center"', "true.com"),
        ('experiment = "single_push"', 'experiment = "push_once"', "experiment"),
        ("[true]", "[truth]", "truth"),
    ],
)
def test_malformed_study_gives_one_line_and_writes_nothing(
    study_file, tmp_path, capsys, old, new, field
):
    assert old in TINY
    study_file.write_text(TINY.replace(old, new, 1))
    out = tmp_path / "never"
    assert main(["run", str(study_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(study_file) in err and f": {field}: expected" in err
    assert not out.exists()


def test_bad_chunks_range_and_missing_dirs(study_file, tmp_path, capsys):
    assert main(["run", str(study_file), "--out", str(tmp_path / "x"), "--chunks", "4:99"]) == 2
    assert "0 <= A <= B <= 6" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "not a study directory" in capsys.readouterr().err
    with pytest.raises(EvtjaxError, match="no such study file"):
        load_study(tmp_path / "absent.toml")


def test_shipped_studies_validate():
    """Every study in studies/ parses and validates (a typo there would only show at run time)."""
    studies = sorted((Path(__file__).resolve().parents[1] / "studies").glob("*.toml"))
    assert studies, "no studies shipped"
    for path in studies:
        for study in load_studies(path):
            assert study.n_chunks >= 1
        header = path.read_text().splitlines()[0]
        assert header.startswith("#"), f"{path}: needs a header comment"


def test_merge_refuses_different_studies(study_file, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert (
        main(["run", str(study_file), "--out", str(a), "--chunks", "0:1", "--quiet", "--no-report"])
        == 0
    )
    other = tmp_path / "other.toml"
    other.write_text(TINY.replace("seed = 7", "seed = 9"))
    assert (
        main(["run", str(other), "--out", str(b), "--chunks", "1:2", "--quiet", "--no-report"]) == 0
    )
    assert main(["merge", str(a), str(b), "--out", str(tmp_path / "m")]) == 2
    assert "differs" in capsys.readouterr().err
    shutil.rmtree(tmp_path / "m", ignore_errors=True)


SUITE = """\
# A suite of two parts sharing objects and seed.
name = "suite"
objects = ["rectangle"]
trials = 4
chunk_size = 4
seed = 2

[[parts]]
name = "b_votes"
experiment = "single_push"
[parts.physics]
engine = "mvt"

[[parts]]
name = "a_estimates"
experiment = "com_estimation"
[parts.physics]
engine = "mvt"
[parts.normals]
source = "exact"
[parts.algorithm]
pushes = 2
grid = 64
"""


def test_suite_runs_every_part_and_reports_in_file_order(tmp_path):
    path = tmp_path / "suite.toml"
    path.write_text(SUITE)
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    assert len(read_results(out / "b_votes")["trial"]) == 4
    assert read_results(out / "a_estimates")["evt_contained"].all()
    report = (out / "report.md").read_text()
    assert report.index("b_votes") < report.index("a_estimates")
    assert "](a_estimates/error_vs_pushes.png)" in report


def test_suite_part_errors_name_the_part(tmp_path, capsys):
    path = tmp_path / "suite.toml"
    path.write_text(SUITE.replace("pushes = 2", "pushes = 0"))
    assert main(["run", str(path), "--out", str(tmp_path / "x")]) == 2
    assert ": parts[1].algorithm.pushes: expected an integer in [1, 64]" in capsys.readouterr().err


SMOKE = {
    "single_push": '[physics]\nengine = "mujoco"\n',
    "com_estimation": '[physics]\nengine = "mujoco"\n[algorithm]\npushes = 2\ngrid = 64\n[normals]\nsource = "exact"\n',
    "translation": "[planner]\nmax_stroke_mm = 200.0\n[target]\ndirection_deg = 90.0\ndistance_mm = 60.0\n",
    "friction_condition": "[planner]\nmax_stroke_mm = 200.0\n[physics]\ndistance_mm = 40.0\n",
}


@pytest.mark.parametrize("experiment", sorted(SMOKE))
def test_every_experiment_runs_with_physics_and_reports(experiment, tmp_path):
    """Smoke test: every experiment, two trials of a hexagon with the simulator, a report."""
    from evtjax.experiments import EXPERIMENTS

    assert set(SMOKE) == set(EXPERIMENTS)
    path = tmp_path / "smoke.toml"
    path.write_text(
        f'# smoke\nname = "smoke"\nexperiment = "{experiment}"\nobjects = ["hexagon"]\n'
        f"trials = 2\nchunk_size = 2\nseed = 0\n" + SMOKE[experiment]
    )
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    results = read_results(out)
    assert len(results["trial"]) == 2 and results["broken"].dtype == bool
    broken = int(results["broken"].sum())
    assert (
        f"Broken rollouts** (NaN/inf or penetration over 2 mm; counted, excluded from the rates below): {broken}/2"
        in (out / "report.md").read_text()
    )
