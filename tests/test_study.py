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
from evtjax.study.loading import load_studies
from evtjax.study.runner import run_study
from evtjax.study.store import MANIFEST, RESULTS, read_results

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


def load_study(path: Path):
    """The one study of a file that is not a suite (as `evtjax run` reads it)."""
    (study,) = load_studies(path)
    return study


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


def test_progress_goes_through_the_callback(study_file, tmp_path, capsys):
    """run_study prints nothing; progress_fn hears 0 first, then each chunk up to the total."""
    study = load_study(study_file)
    heard = []
    run_study(study, tmp_path / "out", progress_fn=lambda *a: heard.append(a), stop_after=2)
    total = sum(len(study.chunk_trials(c)) for c in range(study.n_chunks))
    assert heard[0] == (0, total, "")
    assert [d for d, _, _ in heard[1:]] == [
        len(study.chunk_trials(0)),
        sum(len(study.chunk_trials(c)) for c in (0, 1)),
    ]
    assert heard[1][2] == f"chunk 1/{study.n_chunks} {study.chunk_object(0)}"
    assert capsys.readouterr() == ("", "")


def test_interrupted_and_resumed_equals_uninterrupted(study_file, tmp_path):
    study = load_study(study_file)
    whole = tmp_path / "whole"
    run_study(study, whole)

    part = tmp_path / "part"

    def interrupt(chunk):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, part, on_chunk=interrupt)
    manifest = json.loads((part / MANIFEST).read_text())
    assert manifest["chunks_done"] == [0]  # the finished chunk is kept
    assert len(read_results(part)["trial"]) == 12
    run_study(study, part)
    assert results_bytes(part) == results_bytes(whole)


def test_chunks_run_apart_and_merged_equal_one_run(study_file, tmp_path):
    study = load_study(study_file)
    whole = tmp_path / "whole"
    run_study(study, whole)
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
        try:
            parsed = load_studies(path)
        except EvtjaxError as err:
            # A held-out study reads the calibration that `evtjax calibrate` writes first (its
            # header gives the commands): before that, every field up to the file is checked.
            assert "no such calibration file" in str(err), err
            parsed = []
        for study in parsed:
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
    # 45 mm: the rollout length of issue 15's first push (test_translate_defaults.py), so the
    # outcome reduction compiles once.
    "friction_condition": "[planner]\nmax_stroke_mm = 200.0\n[physics]\ndistance_mm = 45.0\n",
}


# com_estimation: 4 trials, the batch of the suite's estimates above (MuJoCo pads 2 and 4
# trials alike), so both variants' scoring compiles are shared.
SMOKE_TRIALS = {"com_estimation": 4}


@pytest.mark.parametrize("experiment", sorted(SMOKE))
def test_every_experiment_runs_with_physics_and_reports(experiment, tmp_path):
    """Smoke test: every experiment, two trials of the rectangle (SMOKE_TRIALS where more) with
    the simulator, a report (the rectangle: most other study tests push it, so its scenes and
    rollouts compile once)."""
    from evtjax.experiments.registry import EXPERIMENTS

    assert set(SMOKE) == set(EXPERIMENTS)
    n = SMOKE_TRIALS.get(experiment, 2)
    path = tmp_path / "smoke.toml"
    path.write_text(
        f'# smoke\nname = "smoke"\nexperiment = "{experiment}"\nobjects = ["rectangle"]\n'
        f"trials = {n}\nchunk_size = {n}\nseed = 0\n" + SMOKE[experiment]
    )
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    results = read_results(out)
    assert len(results["trial"]) == n and results["broken"].dtype == bool
    broken = int(results["broken"].sum())
    assert (
        f"Broken rollouts** (NaN/inf or penetration over 2 mm; counted, excluded from the rates below): {broken}/{n}"
        in (out / "report.md").read_text()
    )


# ---------------------------------------------------------------------------------------------
# Fault injection: a run killed at every write point, files damaged between runs. After each,
# the next run repairs the directory and results.parquet equals a clean run's, byte for byte.

FAULT = TINY.replace("trials = 30", "trials = 4").replace("chunk_size = 12", "chunk_size = 2")


class Killed(BaseException):
    """A simulated SIGKILL: a BaseException, so no `except Exception` handler runs, as none
    would after a real kill (the lock goes with the process; here the context manager's exit)."""


@pytest.fixture(scope="module")
def fault_study(tmp_path_factory):
    root = tmp_path_factory.mktemp("fault")
    path = root / "fault.toml"
    path.write_text(FAULT)
    study = load_study(path)
    clean = root / "clean"
    run_study(study, clean)
    return study, clean


def _write_events(study, tmp_path, monkeypatch) -> list[tuple[str, str]]:
    """(function, file name) of every write a clean run makes, in order."""
    import evtjax.study.store as st

    events = []
    for name in ("write_table", "atomic_write_bytes"):
        original = getattr(st, name)

        def spy(path, data, original=original, name=name):
            events.append((name, Path(path).name))
            return original(path, data)

        monkeypatch.setattr(st, name, spy)
    run_study(study, tmp_path / "count")
    monkeypatch.undo()
    return events


def _kill_at(monkeypatch, index: int, mode: str) -> None:
    """Kills the run at its index-th write: before it, during it (a partial temporary file, no
    rename), or after it."""
    import pyarrow.parquet as pq

    import evtjax.study.store as st

    calls = [0]
    for name in ("write_table", "atomic_write_bytes"):
        original = getattr(st, name)

        def faulty(path, data, original=original, name=name):
            calls[0] += 1
            if calls[0] - 1 != index:
                return original(path, data)
            if mode == "before":
                raise Killed
            if mode == "during":
                tmp = st._tmp_name(Path(path))
                if name == "write_table":
                    pq.write_table(data, tmp)
                    tmp.write_bytes(tmp.read_bytes()[: tmp.stat().st_size // 2])
                else:
                    tmp.write_bytes(data[: len(data) // 2])
                raise Killed
            original(path, data)
            raise Killed

        monkeypatch.setattr(st, name, faulty)


def _report_count_is_right(out: Path) -> bool:
    """`report` either refuses (one line) or states the trial count of the chunks it lists."""
    import io
    from contextlib import redirect_stderr

    err = io.StringIO()
    with redirect_stderr(err):
        status = main(["report", str(out)])
    if status != 0:
        return status == 2 and len(err.getvalue().strip().splitlines()) == 1
    manifest = json.loads((out / MANIFEST).read_text())
    rows = sum(manifest["chunks"][str(c)]["rows"] for c in manifest["chunks_done"])
    text = (out / "report.md").read_text()
    return f"- trials: {rows} over" in text and len(read_results(out)["trial"]) == rows


def test_kill_at_every_write_point_then_resume_equals_clean_run(fault_study, tmp_path, monkeypatch):
    study, clean = fault_study
    events = _write_events(study, tmp_path, monkeypatch)
    # 4 chunks, their 4 manifest updates, the first manifest, results.parquet and its record.
    assert len(events) == 11 and ("write_table", RESULTS) in events
    scenarios = 0
    for index, (_, name) in enumerate(events):
        for mode in ("before", "during", "after"):
            out = tmp_path / f"kill-{index}-{mode}"
            _kill_at(monkeypatch, index, mode)
            with pytest.raises(Killed):
                run_study(study, out)
            monkeypatch.undo()
            if (out / MANIFEST).exists():
                assert _report_count_is_right(out), (index, name, mode)
            run_study(study, out)
            assert results_bytes(out) == results_bytes(clean), (index, name, mode)
            assert not list((out / "chunks").glob(".*tmp-*")), "stale temporary files left"
            scenarios += 1
    assert scenarios == 33


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])


def _flip_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


DAMAGE = {
    "truncate-first-chunk": lambda out: _truncate(out / "chunks" / "chunk-000000.parquet"),
    "truncate-last-chunk": lambda out: _truncate(out / "chunks" / "chunk-000003.parquet"),
    "flip-byte-in-chunk": lambda out: _flip_byte(out / "chunks" / "chunk-000001.parquet"),
    "empty-chunk": lambda out: (out / "chunks" / "chunk-000002.parquet").write_bytes(b""),
    "delete-chunk": lambda out: (out / "chunks" / "chunk-000001.parquet").unlink(),
    "delete-two-chunks": lambda out: [
        (out / "chunks" / f"chunk-00000{i}.parquet").unlink() for i in (0, 3)
    ],
    "delete-chunk-dir": lambda out: shutil.rmtree(out / "chunks"),
    "truncate-results": lambda out: _truncate(out / RESULTS),
    "junk-results": lambda out: (out / RESULTS).write_bytes(b"not parquet"),
    "flip-byte-in-results": lambda out: _flip_byte(out / RESULTS),
    "delete-results": lambda out: (out / RESULTS).unlink(),
    "stale-results-record": lambda out: _edit_manifest(out, lambda m: m["results"].update(rows=3)),
    "no-results-record": lambda out: _edit_manifest(out, lambda m: m.pop("results")),
    "chunk-forgotten-by-manifest": lambda out: _edit_manifest(out, _forget_chunk),
    "stale-temporary-files": lambda out: [
        (out / "chunks" / ".chunk-000001.parquet.tmp-1").write_bytes(b"x"),
        (out / f".{RESULTS}.tmp-1").write_bytes(b"x"),
    ],
}


def _edit_manifest(out: Path, change) -> None:
    manifest = json.loads((out / MANIFEST).read_text())
    change(manifest)
    (out / MANIFEST).write_text(json.dumps(manifest))


def _forget_chunk(manifest: dict) -> None:
    """As after a kill between a chunk's file and the manifest: the file is there, unlisted."""
    manifest["chunks_done"].remove(2)
    del manifest["chunks"]["2"]


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_damaged_files_are_repaired_by_the_next_run(fault_study, tmp_path, damage):
    study, clean = fault_study
    out = tmp_path / "run"
    shutil.copytree(clean, out)
    DAMAGE[damage](out)
    assert _report_count_is_right(out)
    run_study(study, out)
    assert results_bytes(out) == results_bytes(clean)
    assert _report_count_is_right(out)
    assert "- trials: 8 over" in (out / "report.md").read_text()


def _other_study(tmp_path) -> Path:
    """A finished run of another study (another seed) with the same chunk layout."""
    path = tmp_path / "other.toml"
    path.write_text(FAULT.replace("seed = 7", "seed = 8"))
    other = tmp_path / "other"
    run_study(load_study(path), other)
    return other


def test_chunk_swapped_in_from_another_study_is_refused(fault_study, tmp_path, capsys):
    study, clean = fault_study
    out = tmp_path / "run"
    shutil.copytree(clean, out)
    shutil.copyfile(
        _other_study(tmp_path) / "chunks" / "chunk-000001.parquet",
        out / "chunks" / "chunk-000001.parquet",
    )
    before = results_bytes(out)
    for argv in (
        ["run", str(study.path), "--out", str(out), "--quiet"],
        ["report", str(out)],
        ["merge", str(out), "--out", str(tmp_path / "merged")],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "chunk-000001.parquet" in err, err
        assert "another study" in err
    assert results_bytes(out) == before  # nothing was mixed in
    assert not (tmp_path / "merged" / MANIFEST).exists()


def test_old_chunks_after_deleting_the_manifest_are_refused(fault_study, tmp_path, capsys):
    """The plausible reaction to "was started from a different version": delete manifest.json
    and run again. The old study's chunks must not be mixed into the new one."""
    study, _ = fault_study
    out = tmp_path / "run"
    shutil.copytree(_other_study(tmp_path), out)
    (out / MANIFEST).unlink()
    assert main(["run", str(study.path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "chunk-000000.parquet" in err and "not listed" in err
    assert not (out / MANIFEST).exists()


def test_same_study_chunks_after_deleting_the_manifest_are_recomputed(fault_study, tmp_path):
    study, clean = fault_study
    out = tmp_path / "run"
    shutil.copytree(clean, out)
    (out / MANIFEST).unlink()
    run_study(study, out)
    assert results_bytes(out) == results_bytes(clean)


def test_unknown_file_with_a_chunk_name_is_refused(fault_study, tmp_path, capsys):
    study, clean = fault_study
    out = tmp_path / "run"
    shutil.copytree(clean, out)
    _edit_manifest(out, _forget_chunk)
    (out / "chunks" / "chunk-000002.parquet").write_bytes(b"someone else's bytes")
    assert main(["run", str(study.path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "chunk-000002.parquet" in err


def test_suite_report_with_an_unstarted_part(tmp_path):
    """A suite whose first part is complete and whose second never finished a chunk reports the
    first and says the second has not started, instead of refusing."""
    path = tmp_path / "suite.toml"
    path.write_text(SUITE)
    out = tmp_path / "run"
    studies = load_studies(path)
    from evtjax.study.store import write_suite_index

    write_suite_index(out, studies)
    run_study(studies[0], out / studies[0].name)
    run_study(studies[1], out / studies[1].name, stop_after=0)
    assert main(["report", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "- trials: 4 over 1 objects; chunks done: 1 of 1" in report
    assert "chunks done: 0 of 1 (**not started**)" in report


# ---------------------------------------------------------------------------------------------
# The lock: two runs into one directory


def test_second_run_into_a_locked_directory_is_refused(fault_study, tmp_path, capsys):
    import fcntl
    import os
    import subprocess
    import sys
    import time

    study, clean = fault_study
    out = tmp_path / "run"
    script = (
        "import sys, time\n"
        "from evtjax.study.loading import load_studies\n"
        "from evtjax.study.runner import run_study\n"
        "run_study(load_studies(sys.argv[1])[0], sys.argv[2],\n"
        "          on_chunk=lambda chunk: time.sleep(1.0))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    first = subprocess.Popen([sys.executable, "-c", script, str(study.path), str(out)], env=env)
    try:
        deadline = time.monotonic() + 120
        while True:  # until the first run holds the lock
            assert first.poll() is None and time.monotonic() < deadline, "first run never locked"
            lock = out / ".lock"
            if lock.exists() and lock.read_text().strip() == str(first.pid):
                break
            time.sleep(0.05)
        with open(lock) as f:  # it is a real lock, held by another process
            with pytest.raises(BlockingIOError):
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        for argv in (
            ["run", str(study.path), "--out", str(out), "--quiet"],
            ["report", str(out)],
            ["merge", str(clean), "--out", str(out)],
        ):
            assert main(argv) == 2
            err = capsys.readouterr().err.strip()
            assert len(err.splitlines()) == 1 and f"in use by process {first.pid}" in err, err
        assert first.wait(timeout=300) == 0
    finally:
        if first.poll() is None:
            first.kill()
    assert results_bytes(out) == results_bytes(clean)
    assert main(["report", str(out)]) == 0  # the lock went with the process


def test_sigkill_mid_run_releases_the_lock_and_the_next_run_repairs(fault_study, tmp_path):
    """A real SIGKILL after the first chunk is recorded: the kernel drops the lock with the
    process, and the next run finishes the study with the clean run's bytes."""
    import os
    import signal
    import subprocess
    import sys
    import time

    study, clean = fault_study
    out = tmp_path / "run"
    script = (
        "import sys, time\n"
        "from evtjax.study.loading import load_studies\n"
        "from evtjax.study.runner import run_study\n"
        "run_study(load_studies(sys.argv[1])[0], sys.argv[2],\n"
        "          on_chunk=lambda chunk: time.sleep(30))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    victim = subprocess.Popen([sys.executable, "-c", script, str(study.path), str(out)], env=env)
    try:
        deadline = time.monotonic() + 120
        while not (
            (out / MANIFEST).exists() and json.loads((out / MANIFEST).read_text())["chunks_done"]
        ):
            assert victim.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=30)
    finally:
        if victim.poll() is None:
            victim.kill()
    assert not (out / RESULTS).exists()  # written only when a run ends
    assert main(["run", str(study.path), "--out", str(out), "--quiet", "--no-report"]) == 0
    assert results_bytes(out) == results_bytes(clean)


def _constructed_trials(n: int) -> dict:
    """n single_push trials that broke nothing: pushed inside the cone on a straight edge, the
    sense the MVT's on both engines, both contacts held, and both rules cutting the CoM."""
    ones = np.ones(n, int)
    return dict(
        contact_offset_mm=np.zeros(n),
        direction_error_deg=np.zeros(n),
        sense=ones.copy(),
        initial_sense=ones.copy(),
        mvt_sense=ones.copy(),
        qs_sense=ones.copy(),
        qs_initial_sense=ones.copy(),
        qs_slid_mm=np.zeros(n),
        ground_contact_frac=np.ones(n),
        finger_contact_frac=np.ones(n),
        push_inside_cone=np.ones(n, bool),
        straight_edge=np.ones(n, bool),
        slid_mm=np.zeros(n),
        broken=np.zeros(n, bool),
        contact_lost=np.zeros(n, bool),
        finger_contacts=ones.copy(),
        evt1_sound=np.ones(n, bool),
        kept_band=np.zeros(n, bool),
        kept_evt1=np.zeros(n, bool),
    )


def test_every_failure_gets_its_cause_and_unexplained_ones_a_command():
    """single_push.failure_causes on constructed trials, one per cause (checked in order: a
    tipped push also touching two walls counts as broken; a sense against the MVT is the
    physics' only where the quasi-static rerun turned the MVT's way), and the report's list of
    unexplained failures: each line a command that `evtjax push` parses."""
    import shlex

    from evtjax.cli import build_parser, join_negative_values
    from evtjax.experiments.single_push import failure_causes
    from evtjax.report import why_it_failed_lines as _why_it_failed_lines

    n = 13
    c = _constructed_trials(n)
    near = np.zeros(n, bool)
    c["broken"][0] = True
    c["finger_contacts"][0] = 2  # tipped and two walls: broken is checked first
    c["contact_lost"][1] = True
    c["finger_contacts"][2] = 2  # two walls in a notch
    near[3] = True  # within the finger radius of a corner
    c["contact_offset_mm"][4] = 2.5  # beyond d_e = 2 mm
    c["evt1_sound"][5] = False  # C_p where alpha < delta - theta_e
    # Turned the MVT's way, then the other, on both engines, pushed outside the cone.
    c["sense"][6] = c["qs_sense"][6] = -1
    c["push_inside_cone"][6] = False
    against = np.arange(7, 12)  # against the MVT from the start
    c["sense"][against] = c["initial_sense"][against] = -1
    c["slid_mm"][7] = 3.0  # slid 3 mm, the quasi-static rerun 0
    c["finger_contact_frac"][8] = 0.5
    c["ground_contact_frac"][9] = 0.5
    # 10: no departure named. 11: the quasi-static rerun turned against the MVT too.
    c["qs_sense"][11] = c["qs_initial_sense"][11] = -1
    c["kept_band"][12] = c["kept_evt1"][12] = True  # nothing cut
    causes = failure_causes(c, 2e-3, np.radians(3.0), near)
    expected = [
        "broken",
        "contact_lost",
        "multi_contact",
        "near_vertex",
        "execution_beyond_bounds",
        "evt1_alpha",
        "sense_changed_in_push",
        "physics_slip",
        "physics_finger_contact",
        "physics_ground_hop",
        "physics_unnamed",
        "unexplained",
        "",
    ]
    assert list(causes["evt1"]) == expected
    # The band rule has no alpha limit: its trial 5 is a cut nobody explains.
    assert list(causes["band"]) == [*expected[:5], "unexplained", *expected[6:]]
    # EVT 2 speaks of trial 6 only, whose sense changed: pushed outside the cone.
    assert list(causes["evt2"]) == [""] * 6 + ["push_outside_cone"] + [""] * 6

    table = dict(c, **{f"cause_{kind}": cause for kind, cause in causes.items()})
    table.update(
        object=np.full(n, "l-shape"),
        actual_contact_x_mm=np.full(n, -10.0),
        actual_contact_y_mm=np.full(n, -60.0),
        actual_direction_deg=np.full(n, 90.0),
        com_x_mm=np.full(n, 1.0),
        com_y_mm=np.full(n, -2.0),
        block_config=np.array(["A"] + [""] * (n - 1)),
        true_mu_p=np.full(n, 0.2),
        true_mu_g=np.full(n, 0.4),
        physics_speed_mm_s=np.full(n, 50.0),
        physics_distance_mm=np.full(n, 50.0),
        physics_pressure=np.full(n, "pads"),
        physics_engine=np.full(n, "mujoco"),
    )
    lines = _why_it_failed_lines(table)
    commands = [ln.strip("- `") for ln in lines if ln.startswith("- `evtjax push")]
    assert len(commands) == 3  # trials 5 (band), 10 and 11 (both)
    for command in commands:
        args = build_parser().parse_args(join_negative_values(shlex.split(command)[1:]))
        assert args.object == "l-shape" and args.engine == "mujoco" and args.mu_p == 0.2


def test_every_evt2_sense_change_gets_its_cause():
    """EVT 2's causes on constructed sense changes: its premises first (the push outside the
    cone, a curved edge), execution errors ignored (EVT 2 speaks of the true push), physics only
    where the quasi-static rerun kept its sense."""
    from evtjax.experiments.single_push import failure_causes

    n = 11
    c = _constructed_trials(n)
    c["sense"][:] = -1  # every push turned the MVT's way first, then the other way
    c["qs_sense"][:] = -1  # and so did the quasi-static rerun, except where set below
    near = np.zeros(n, bool)
    c["broken"][0] = True
    c["contact_lost"][1] = True
    c["finger_contacts"][2] = 2
    near[3] = True
    c["push_inside_cone"][4] = False
    c["straight_edge"][5] = False
    c["qs_sense"][6:9] = 1  # the quasi-static rerun kept its sense
    c["slid_mm"][6] = 3.0
    c["contact_offset_mm"][8] = 2.5  # beyond d_e: no excuse for EVT 2
    c["initial_sense"][9] = 0  # undecided at first: no change to explain
    # The rerun turned the other way from the start: only MuJoCo's first 2 mm differ.
    c["qs_initial_sense"][10] = -1
    causes = failure_causes(c, 2e-3, np.radians(3.0), near)
    assert list(causes["evt2"]) == [
        "broken",
        "contact_lost",
        "multi_contact",
        "near_vertex",
        "push_outside_cone",
        "curved_edge",
        "physics_slip",
        "physics_unnamed",
        "physics_unnamed",
        "",
        "physics_touch_impact",
    ]


def test_every_mvt_miss_gets_its_cause():
    """The MVT's misses (a decided push inside the cone turned against the vote) on constructed
    trials: its premises first (broken, the sense changed in the push), execution errors and a
    curved edge no excuse (the vote is taken on the true push at its start); then physics where
    the quasi-static rerun did not turn against the vote too: physics_speed where the same push
    at 5 mm/s did not either, else physics_unnamed."""
    from evtjax.experiments.single_push import failure_causes

    n = 10
    c = _constructed_trials(n)
    c["sense"][:8] = c["initial_sense"][:8] = -1  # against the vote from the start
    c["slow_rerun"] = np.zeros(n, bool)
    c["slow_sense"] = np.zeros(n, int)
    c["slow_initial_sense"] = np.zeros(n, int)
    c["broken"][0] = True
    c["straight_edge"][1] = False  # against the vote from the start: the curve is no excuse
    c["initial_sense"][2] = 1  # turned the vote's way first
    c["contact_offset_mm"][3] = 2.5  # beyond d_e: no excuse for the MVT
    c["slow_rerun"][4] = True  # at 5 mm/s: a translation
    c["slow_rerun"][5], c["slow_sense"][5] = True, -1  # at 5 mm/s against the vote again
    c["qs_sense"][6], c["slow_rerun"][6], c["slow_sense"][6] = -1, True, 1
    c["qs_sense"][7] = 0  # the quasi-static rerun translated
    c["sense"][8] = 0  # undecided: no vote to miss
    c["push_inside_cone"][9], c["sense"][9] = False, -1  # outside the cone: not claimed
    causes = failure_causes(c, 2e-3, np.radians(3.0), np.zeros(n, bool))
    assert list(causes["mvt"]) == [
        "broken",
        "physics_unnamed",
        "sense_changed_in_push",
        "physics_unnamed",
        "physics_speed",
        "physics_unnamed",
        "unexplained",
        "physics_unnamed",
        "",
        "",
    ]


def test_a_violated_guarantee_counts_its_causes():
    """The report's verdict on a violated guarantee counts the failures per cause, among the
    trials the guarantee counts."""
    from evtjax.report.single_push import guarantees

    n = 6
    c = _constructed_trials(n)
    c["kept_band"][:] = c["kept_evt1"][:] = True
    c["sense"][:3] = -1  # against the vote; trial 2 outside the cone (not counted)
    c["push_inside_cone"][2] = False
    c.update(
        alpha_deg=np.full(n, 20.0),
        delta_minus_alpha_deg=np.full(n, -15.0),
        dtheta_deg=np.full(n, np.nan),
        cause_band=np.full(n, ""),
        cause_evt1=np.full(n, ""),
        cause_mvt=np.array(["physics_speed", "physics_slip", "push_outside_cone", "", "", ""]),
    )
    rows = {row[0]: row for row in guarantees(c)}
    assert rows["MVT: the observed sense is the vote's"][3] == (
        "**violated** (2 of 5; causes below: physics_slip 1, physics_speed 1)"
    )
    assert rows["EVT 1 with +C_n: one update keeps the true CoM"][3] == "holds"
