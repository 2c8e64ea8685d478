"""Studies on a Dask cluster (`evtjax run --workers N` / `--scheduler ADDRESS`): the same bytes as
an in-process run, chunks spread over distinct workers, a failing chunk retried once and then
left pending, a worker killed mid-chunk costing only that chunk, and resume after an interrupt.

The study is test_study's TINY (single_push on the ideal-MVT engine, 6 chunks), on 2-worker local
clusters; the task functions that fail or die are defined here and sent to the workers by value.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import cloudpickle
import pytest
from test_study import TINY

from evtjax.cli import main
from evtjax.study.cluster import compute_chunk, connect, run_study_on_cluster
from evtjax.study.loading import load_studies
from evtjax.study.runner import run_study
from evtjax.study.store import MANIFEST, RESULTS, read_results

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers do not import the tests


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny study and the results.parquet bytes of its in-process run."""
    root = tmp_path_factory.mktemp("cluster")
    path = root / "tiny.toml"
    path.write_text(TINY)
    (study,) = load_studies(path)
    run_study(study, root / "in-process")
    return study, path, (root / "in-process" / RESULTS).read_bytes()


@pytest.fixture(scope="module")
def client():
    with connect(workers=2) as client:
        yield client


def _manifest(out: Path) -> dict:
    return json.loads((out / MANIFEST).read_text())


def test_workers_2_gives_the_in_process_bytes_from_two_workers(tiny, tmp_path):
    study, path, reference = tiny
    out = tmp_path / "w2"
    args = ["run", str(path), "--out", str(out), "--workers", "2", "--quiet", "--no-report"]
    assert main(args) == 0
    assert (out / RESULTS).read_bytes() == reference
    records = _manifest(out)["chunks"].values()
    assert len(records) == study.n_chunks
    # Two distinct worker processes ran chunks, so a silent in-process fallback fails here.
    assert len({r["worker"] for r in records}) == 2 and all(r["host"] for r in records)
    assert {r["worker"] for r in records}.isdisjoint({"in-process"})
    assert all(r["worker_devices"] == 1 for r in records)  # worker_env() reached XLA


def test_bad_flag_values_give_one_line(tiny, tmp_path, capsys):
    _, path, _ = tiny
    for extra in (["--workers", "0"], ["--workers", "2", "--scheduler", "tcp://x:1"]):
        assert main(["run", str(path), "--out", str(tmp_path / "x"), *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and ("--workers" in err[0]), err
    assert not (tmp_path / "x").exists()


def _fail_chunk(attempts: Path, bad: int, study, chunk):
    with open(attempts, "a") as f:
        f.write(f"{chunk}\n")
    if chunk == bad:
        raise RuntimeError(f"injected failure of chunk {chunk}")
    return compute_chunk(study, chunk)


def test_chunk_failing_every_try_is_retried_once_then_left_pending(tiny, client, tmp_path):
    study, path, reference = tiny
    out, attempts = tmp_path / "fail", tmp_path / "attempts.txt"
    heard = []
    manifest = run_study_on_cluster(
        study,
        out,
        client,
        compute=functools.partial(_fail_chunk, attempts, 2),
        on_failure=lambda chunk, error: heard.append((chunk, error)),
    )
    tries = attempts.read_text().split()
    assert tries.count("2") == 2 and all(tries.count(str(c)) == 1 for c in (0, 1, 3, 4, 5))
    assert heard == [(2, "RuntimeError: injected failure of chunk 2")]
    assert manifest["chunks_done"] == [0, 1, 3, 4, 5]
    assert _manifest(out)["chunks_failed"] == {"2": "RuntimeError: injected failure of chunk 2"}
    assert len(read_results(out)["trial"]) == 60 - len(study.chunk_trials(2))
    # The next run computes the pending chunk only, and clears the failure.
    manifest = run_study_on_cluster(study, out, client)
    assert "chunks_failed" not in _manifest(out) and len(manifest["chunks_done"]) == 6
    assert (out / RESULTS).read_bytes() == reference


def test_interrupted_client_resumes_with_scheduler_address(tiny, client, tmp_path):
    study, path, reference = tiny
    out = tmp_path / "part"

    def interrupt(chunk):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study_on_cluster(study, out, client, on_chunk=interrupt)
    first = _manifest(out)["chunks_done"]
    assert len(first) == 1 and len(read_results(out)["trial"]) == 12
    address = client.scheduler.address
    args = ["run", str(path), "--out", str(out), "--scheduler", address, "--quiet", "--no-report"]
    assert main(args) == 0
    manifest = _manifest(out)
    assert manifest["chunks_done"] == list(range(6))
    assert manifest["chunks"][str(first[0])]["worker"]  # the finished chunk kept, not rerun
    assert (out / RESULTS).read_bytes() == reference


def _die_once(marker: Path, victim: int, study, chunk):
    """The victim chunk's first try writes its worker's pid and hangs until it is killed."""
    if chunk == victim and not marker.exists():
        marker.write_text(str(os.getpid()))
        time.sleep(120)
    return compute_chunk(study, chunk)


def test_worker_killed_mid_chunk_costs_that_chunk_only(tiny, client, tmp_path):
    study, path, reference = tiny
    marker = tmp_path / "victim.pid"

    def kill_when_started():
        deadline = time.monotonic() + 60
        while not marker.exists() or not marker.read_text():
            if time.monotonic() > deadline:
                return
            time.sleep(0.05)
        os.kill(int(marker.read_text()), signal.SIGKILL)

    killer = threading.Thread(target=kill_when_started)
    killer.start()
    written = []
    manifest = run_study_on_cluster(
        study,
        tmp_path / "kill",
        client,
        compute=functools.partial(_die_once, marker, 3),
        on_chunk=written.append,
    )
    killer.join()
    assert sorted(written) == list(range(6))  # every chunk written once
    assert manifest["chunks_done"] == list(range(6)) and "chunks_failed" not in manifest
    assert manifest["chunks"]["3"]["pid"] != int(marker.read_text())  # ran again elsewhere
    assert (tmp_path / "kill" / RESULTS).read_bytes() == reference


def test_workers_without_dask_is_one_line(tiny, tmp_path, capsys, monkeypatch):
    _, path, _ = tiny
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    assert main(["run", str(path), "--out", str(tmp_path / "x"), "--workers", "2"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--workers" in line and 'pip install -e ".[cluster]"' in line
    assert not (tmp_path / "x").exists()


def test_run_says_so_when_every_chunk_failed(tiny, tmp_path, capsys, monkeypatch):
    """`evtjax run` on workers where every chunk failed twice: one line naming the run and the
    first chunk's error (not "no results yet"), status 2, and the manifest keeps the failures."""
    import contextlib

    from evtjax.commands import run as run_command

    study, path, _ = tiny
    out = tmp_path / "all-failed"

    def fail_all(study, out_dir, **_):
        manifest = {"n_chunks": study.n_chunks, "chunks": {}, "chunks_done": []}
        manifest["chunks_failed"] = {"0": "RuntimeError: boom", "1": "x"}
        out_dir.mkdir(parents=True, exist_ok=True)
        return manifest

    monkeypatch.setattr(run_command, "_runner", lambda args: contextlib.nullcontext(fail_all))
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "chunk 0 failed twice" in err[-3]
    assert "every chunk run failed twice (2)" in err[-1] and "RuntimeError: boom" in err[-1]
    assert "no results yet" not in "\n".join(err)
