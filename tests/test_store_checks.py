"""Issue 35: what a chunk file says of itself is checked against the manifest on every read
(run, report, merge, the rebuild of results.parquet), so that a hand-edited manifest cannot pass
a foreign or copied chunk; the manifest's study path works from any directory; temporary files
a kill left are tidied by the next command that takes the directory's lock.

The study is two chunks of two MVT single pushes (no simulation).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from evtjax.cli import main
from evtjax.study.store import MANIFEST, RESULTS, chunk_file

TINY = """\
name = "tiny"
experiment = "single_push"
objects = ["rectangle"]
trials = 4
chunk_size = 2
seed = 3

[physics]
engine = "mvt"
"""


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """`one` and `other` (the same study with another seed), finished."""
    root = tmp_path_factory.mktemp("store_checks")
    (root / "tiny.toml").write_text(TINY)
    (root / "other.toml").write_text(TINY.replace("seed = 3", "seed = 4"))
    for name, study in (("one", "tiny.toml"), ("other", "other.toml")):
        argv = ["run", str(root / study), "--out", str(root / name), "--quiet", "--no-report"]
        assert main(argv) == 0
    return root


def _copy(runs: Path, tmp_path: Path, edit) -> Path:
    out = tmp_path / "run"
    shutil.copytree(runs / "one", out)
    manifest = json.loads((out / MANIFEST).read_text())
    edit(out, manifest)
    (out / MANIFEST).write_text(json.dumps(manifest))
    return out


def _refused(argv, capsys, *names) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for name in names:
        assert name in err, err
    return err


def _commands(runs: Path, out: Path):
    """The three readers of a run's chunks, each of which must refuse the same way."""
    return [
        ["report", str(out)],
        ["run", str(runs / "tiny.toml"), "--out", str(out), "--quiet", "--no-report"],
        ["merge", str(out), "--out", str(out.with_name("merged"))],
    ]


def _chunk1_over_chunk0(runs, out, m):
    shutil.copy(chunk_file(out, 1), chunk_file(out, 0))
    m["chunks"]["0"]["sha256"] = _sha(chunk_file(out, 0))


def _rows_999(runs, out, m):
    m["chunks"]["0"]["rows"] = 999


def _foreign_chunk(runs, out, m):
    shutil.copy(chunk_file(runs / "other", 0), chunk_file(out, 0))
    m["chunks"]["0"]["sha256"] = _sha(chunk_file(out, 0))


def _directory_chunk(runs, out, m):
    chunk_file(out, 0).unlink()
    chunk_file(out, 0).mkdir()


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (_chunk1_over_chunk0, "chunk 1 of this study under the name of chunk 0"),
        (_rows_999, "has 2 rows, its record in manifest.json 999"),
        (_foreign_chunk, "a chunk of another study"),
        (_directory_chunk, "is a directory, where chunk 0 (listed in"),
    ],
    ids=["copied", "rows-999", "foreign", "directory"],
)
def test_a_hand_edited_manifest_passes_no_chunk(runs, tmp_path, capsys, edit, says):
    out = _copy(runs, tmp_path, lambda o, m: edit(runs, o, m))
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for argv in _commands(runs, out):
        _refused(argv, capsys, str(chunk_file(out, 0)), says)
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != ".lock"}
    assert after == {p: b for p, b in before.items() if p.name != ".lock"}
    assert not (tmp_path / "merged" / MANIFEST).exists()


def test_foreign_rows_without_metadata_are_refused(runs, tmp_path, capsys):
    """A chunk written before the metadata existed falls back to its rows: the copied chunk
    without metadata is still caught by its chunk ids; an intact one without it is read."""

    def strip(path: Path) -> None:
        table = pq.read_table(path)
        pq.write_table(table.replace_schema_metadata(None), path)

    def edit(out, m):
        for c in (0, 1):
            strip(chunk_file(out, c))
            m["chunks"][str(c)]["sha256"] = _sha(chunk_file(out, c))

    out = _copy(runs, tmp_path, edit)
    assert main(["report", str(out)]) == 0  # old chunks, intact: readable
    capsys.readouterr()
    shutil.copy(chunk_file(out, 1), chunk_file(out, 0))
    manifest = json.loads((out / MANIFEST).read_text())
    manifest["chunks"]["0"]["sha256"] = _sha(chunk_file(out, 0))
    (out / MANIFEST).write_text(json.dumps(manifest))
    _refused(["report", str(out)], capsys, "holds rows of chunk(s) 1")


def test_chunks_of_another_version_are_refused_and_kept(runs, tmp_path, capsys):
    """A chunk written by an older evtjax, without a column this version writes, is refused
    naming the chunk and the column by every reader, and no chunk is lost."""

    def edit(out, m):
        path = chunk_file(out, 0)
        table = pq.read_table(path)
        pq.write_table(table.drop_columns(["cause_mvt"]), path)
        m["chunks"]["0"]["sha256"] = _sha(path)
        (out / RESULTS).unlink()

    out = _copy(runs, tmp_path, edit)
    for argv in _commands(runs, out):
        assert main(argv) == 2
        # run has printed its study line before it gathers the chunks.
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith(f"evtjax {argv[0]}: error: "), err
        for name in ("chunk 1", "cause_mvt", "versions of evtjax"):
            assert name in err, err
        assert chunk_file(out, 0).is_file() and chunk_file(out, 1).is_file()

    # Resumed with chunk 1 still to do: refused once that chunk is computed, before it is
    # written, so that no later chunk is computed for nothing.
    manifest = json.loads((out / MANIFEST).read_text())
    manifest["chunks_done"] = [0]
    del manifest["chunks"]["1"]
    (out / MANIFEST).write_text(json.dumps(manifest))
    chunk_file(out, 1).unlink()
    run = ["run", str(runs / "tiny.toml"), "--out", str(out), "--quiet", "--no-report"]
    assert main(run) == 2
    assert "chunk 1 does not have the columns of chunk 0" in capsys.readouterr().err
    assert chunk_file(out, 0).is_file() and not chunk_file(out, 1).exists()


def test_another_studys_results_are_rebuilt_not_read(runs, tmp_path):
    def edit(out, m):
        shutil.copy(runs / "other" / RESULTS, out / RESULTS)
        m["results"]["sha256"] = _sha(out / RESULTS)

    out = _copy(runs, tmp_path, edit)
    assert main(["report", str(out)]) == 0
    assert (out / RESULTS).read_bytes() == (runs / "one" / RESULTS).read_bytes()


def test_another_studys_manifest_is_named_so(runs, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(runs / "one", out)
    (tmp_path / "named.toml").write_text(TINY.replace('name = "tiny"', 'name = "named"'))
    argv = ["run", str(tmp_path / "named.toml"), "--out", str(out), "--quiet"]
    _refused(argv, capsys, "holds another study ('tiny'")


def test_study_path_found_from_another_directory(runs, tmp_path, monkeypatch, capsys):
    (tmp_path / "A" / "st").mkdir(parents=True)
    shutil.copy(runs / "tiny.toml", tmp_path / "A" / "st" / "s.toml")
    monkeypatch.chdir(tmp_path / "A")
    assert main(["run", "st/s.toml", "--out", "out", "--quiet", "--no-report"]) == 0
    manifest = json.loads((tmp_path / "A" / "out" / MANIFEST).read_text())
    assert manifest["study_file"] == str(tmp_path / "A" / "st" / "s.toml")
    assert manifest["study_file_from_dir"] == "../st/s.toml"
    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "A/out", "--out", "c.json"]) == 0
    # Moved with its study: found relative to DIR.
    shutil.move(tmp_path / "A", tmp_path / "B")
    assert main(["calibrate", "B/out", "--out", "c2.json"]) == 0
    # A manifest from before: the path as given, relative to where the run started.
    path = tmp_path / "B" / "out" / MANIFEST
    old = json.loads(path.read_text())
    old["study_file"] = "st/s.toml"
    del old["study_file_from_dir"]
    path.write_text(json.dumps(old))
    monkeypatch.chdir(tmp_path / "B")
    assert main(["calibrate", "out", "--out", "c3.json"]) == 0
    capsys.readouterr()
    monkeypatch.chdir(tmp_path)
    _refused(["calibrate", "B/out", "--out", "c4.json"], capsys, "st/s.toml: no such study file")


def test_leftover_temporary_files_are_tidied(runs, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(runs / "one", out)
    pid = os.getpid() + 100_000  # no such process
    left = [
        out / f".results.parquet.tmp-{pid}",
        out / f".manifest.json.tmp-{pid}",
        out / f".report.md.tmp-{pid}",
        out / f".write-test-{pid}",
        out / "chunks" / f".chunk-000000.parquet.tmp-{pid}",
    ]
    for path in left:
        path.write_bytes(b"half")
    keep = out / "notes.tmp-1"  # not ours by its name: left alone
    keep.write_text("mine")
    assert main(["report", str(out)]) == 0
    assert not any(p.exists() for p in left) and keep.exists()
