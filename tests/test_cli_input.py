"""Bad command-line input, table-driven: every subcommand, every numeric and path flag.

Each case must exit with status 2 and print exactly one line on stderr that names the flag or the
path, and no traceback. They run in-process through `evtjax.cli.main` and must fail before any
simulation or compilation starts (a guard turns a started chunk, push or estimate into a test
failure), which also keeps the table fast. Values refused are those of issue 11 (NaN and inf,
out-of-range frictions, distances, targets, speeds, seeds, bench sizes, files and directories of
the wrong kind, unreadable or read-only, manifests of the wrong content).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from evtjax import cli
from evtjax.cli import main
from evtjax.study.store import MANIFEST, RESULTS

TINY = """\
# A tiny study for the command-line tests.
name = "tiny"
experiment = "single_push"
objects = ["rectangle"]
trials = 4
chunk_size = 2
seed = 3

[physics]
engine = "mvt"
"""

SUITE = """\
# Two parts.
name = "suite"
objects = ["rectangle"]
trials = 2
chunk_size = 2

[[parts]]
name = "first"
experiment = "single_push"
[parts.physics]
engine = "mvt"

[[parts]]
name = "second"
experiment = "single_push"
[parts.physics]
engine = "mvt"
"""


def _make_read_only(path: Path) -> None:
    """A directory no one can create files in. chmod is enough for a user; root ignores
    permission bits, so there the directory is made immutable (ext4/xfs/btrfs)."""
    path.chmod(0o555)
    if os.geteuid() == 0:
        done = subprocess.run(["chattr", "+i", str(path)], capture_output=True)
        if done.returncode != 0:
            pytest.skip("running as root on a file system without chattr +i")


def _undo_read_only(path: Path) -> None:
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(path)], capture_output=True)
    path.chmod(0o755)


def _make_unreadable(path: Path) -> None:
    """A path that cannot be read: mode 000 for a user; for root (who reads anything) a symlink
    loop, which the kernel refuses to open."""
    if os.geteuid() == 0:
        path.unlink(missing_ok=True)
        path.symlink_to(path.name)
    else:
        path.write_text("{}")
        path.chmod(0)


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory) -> Path:
    """A finished tiny study (2 chunks of 2), copied for each case that needs one."""
    root = tmp_path_factory.mktemp("cli_input")
    study = root / "tiny.toml"
    study.write_text(TINY)
    out = root / "done"
    assert main(["run", str(study), "--out", str(out), "--quiet", "--no-report"]) == 0
    return out


@pytest.fixture
def no_work(monkeypatch):
    """Any simulation, estimate or chunk started by a case is a failure: bad input must be
    refused before work starts."""

    def forbidden(*args, **kwargs):
        raise AssertionError("work started before the input was checked")

    import evtjax.pipeline
    import evtjax.sim.push
    import evtjax.study.runner

    monkeypatch.setattr(evtjax.study.runner, "chunk_columns", forbidden)
    # Every push (finger or jaw) simulates through sim.push.simulate, however it was imported.
    monkeypatch.setattr(evtjax.sim.push, "simulate", forbidden)
    monkeypatch.setattr(evtjax.pipeline, "run_estimate", forbidden)
    monkeypatch.setattr(evtjax.pipeline, "run_translate", forbidden)


class Ctx:
    """What a case may build in its temporary directory before it runs."""

    def __init__(self, tmp: Path, study_dir: Path):
        self.tmp, self._study_dir = tmp, study_dir
        self.cleanups: list = []

    def path(self, name: str) -> str:
        return str(self.tmp / name)

    def study(self, text: str = TINY, name: str = "study.toml", raw: bytes | None = None) -> str:
        path = self.tmp / name
        path.write_bytes(raw if raw is not None else text.encode())
        return str(path)

    def file(self, name: str = "a-file", content: bytes = b"not a directory\n") -> str:
        path = self.tmp / name
        path.write_bytes(content)
        return str(path)

    def directory(self, name: str = "a-dir") -> str:
        path = self.tmp / name
        path.mkdir(parents=True, exist_ok=True)
        return str(path)

    def read_only(self, name: str = "ro") -> str:
        path = self.tmp / name
        path.mkdir(exist_ok=True)
        _make_read_only(path)
        self.cleanups.append(lambda: _undo_read_only(path))
        return str(path)

    def unreadable(self, name: str = "unreadable.json") -> str:
        path = self.tmp / name
        _make_unreadable(path)
        self.cleanups.append(lambda: path.chmod(0o644) if not path.is_symlink() else None)
        return str(path)

    def run_dir(self, name: str = "run", manifest=None, edit=None) -> str:
        """A copy of the finished tiny study; `manifest` replaces manifest.json (bytes, or an
        object dumped as JSON), `edit(dir)` changes anything else."""
        out = self.tmp / name
        shutil.copytree(self._study_dir, out)
        if manifest is not None:
            data = manifest if isinstance(manifest, bytes) else json.dumps(manifest).encode()
            (out / MANIFEST).write_bytes(data)
        if edit is not None:
            edit(out)
        return str(out)

    def read_only_run_dir(self) -> str:
        out = self.run_dir("ro-run")
        (Path(out) / RESULTS).unlink()  # a report must rebuild it: the write is refused
        _make_read_only(Path(out))
        self.cleanups.append(lambda: _undo_read_only(Path(out)))
        return out

    def manifest(self, **changes) -> dict:
        data = json.loads((self._study_dir / MANIFEST).read_text())
        for key, value in changes.items():
            if value is None:
                data.pop(key)
            else:
                data[key] = value
        return data


def _chunks_file(out: Path) -> None:
    shutil.rmtree(out / "chunks")
    (out / "chunks").write_text("a file\n")


def _results_dir(out: Path) -> None:
    (out / RESULTS).unlink()
    (out / RESULTS).mkdir()


def _truncate_chunk(out: Path) -> None:
    path = out / "chunks" / "chunk-000001.parquet"
    path.write_bytes(path.read_bytes()[:500])


def _delete_chunk(out: Path) -> None:
    (out / "chunks" / "chunk-000000.parquet").unlink()


EST = ["estimate", "--object", "rectangle", "--engine", "mvt", "--exact-normals"]
TRA = ["translate", "--object", "rectangle", "--blocks", "A", "--exact-normals", "--engine", "mvt"]


def _translate_flag(case: str, flag: str, value: str):
    """A translate case with a valid target and one bad flag value, the message naming the flag."""
    return (case, lambda c: [*TRA, "--target-mm", "40,0", flag, value], flag)


PUSH = ["push", "--object", "rectangle", "--contact-mm", "0,-40"]


# (case id, argv builder, what the one line must name). A builder gets the Ctx.
def _train_argv(c):
    return ["train", "pushnet", "--out", c.path("t")]


CASES = [
    # --- the command itself
    ("no-command", lambda c: [], "COMMAND"),
    ("unknown-command", lambda c: ["frobnicate"], "frobnicate"),
    # --- objects
    ("objects-plot-file", lambda c: ["objects", "--plot", c.file()], "a-file"),
    ("objects-plot-read-only", lambda c: ["objects", "--plot", c.read_only()], "ro"),
    ("objects-plot-under-file", lambda c: ["objects", "--plot", c.file() + "/sub"], "a-file"),
    ("objects-plot-no-value", lambda c: ["objects", "--plot"], "--plot"),
    # --- estimate: numbers
    ("estimate-com-nan", lambda c: [*EST, "--com-mm", "nan,0"], "--com-mm"),
    ("estimate-com-inf", lambda c: [*EST, "--com-mm=inf,0"], "--com-mm"),
    ("estimate-com-three", lambda c: [*EST, "--com-mm", "1,2,3"], "--com-mm"),
    ("estimate-com-text", lambda c: [*EST, "--com-mm", "abc"], "--com-mm"),
    ("estimate-com-far", lambda c: [*EST, "--com-mm", "-5000,0"], "--com-mm"),
    ("estimate-mu-p-nan", lambda c: [*EST, "--mu-p", "nan"], "--mu-p"),
    ("estimate-mu-p-joined-negative", lambda c: [*EST, "--mu-p=-0.1"], "--mu-p"),
    ("estimate-mu-p-10", lambda c: [*EST, "--mu-p", "10"], "--mu-p"),
    ("estimate-mu-p-negative", lambda c: [*EST, "--mu-p", "-1"], "--mu-p"),
    ("estimate-mu-g-inf", lambda c: [*EST, "--mu-g", "inf"], "--mu-g"),
    ("estimate-mu-g-6", lambda c: [*EST, "--mu-g", "6"], "--mu-g"),
    ("estimate-d-e-negative", lambda c: [*EST, "--d-e-mm", "-1"], "--d-e-mm"),
    ("estimate-d-e-huge", lambda c: [*EST, "--d-e-mm", "1e9"], "--d-e-mm"),
    ("estimate-theta-e-inf", lambda c: [*EST, "--theta-e-deg", "inf"], "--theta-e-deg"),
    ("estimate-theta-e-negative", lambda c: [*EST, "--theta-e-deg", "-3"], "--theta-e-deg"),
    ("estimate-pushes-0", lambda c: [*EST, "--pushes", "0"], "--pushes"),
    ("estimate-pushes-1000", lambda c: [*EST, "--pushes", "1000"], "--pushes"),
    ("estimate-pushes-fraction", lambda c: [*EST, "--pushes", "2.5"], "--pushes"),
    ("estimate-seed-huge", lambda c: [*EST, "--seed", "99999999999999999999999"], "--seed"),
    ("estimate-seed-negative", lambda c: [*EST, "--seed", "-1"], "--seed"),
    ("estimate-seed-2^32", lambda c: [*EST, "--seed", str(2**32)], "--seed"),
    ("estimate-speed-huge", lambda c: [*EST, "--speed-mm-s", "1e9"], "--speed-mm-s"),
    ("estimate-speed-zero", lambda c: [*EST, "--speed-mm-s", "0"], "--speed-mm-s"),
    ("estimate-px-zero", lambda c: [*EST, "--px-per-mm", "0"], "--px-per-mm"),
    ("estimate-px-huge", lambda c: [*EST, "--px-per-mm", "1e6"], "--px-per-mm"),
    ("estimate-method", lambda c: [*EST, "--method", "magic"], "--method"),
    ("estimate-object", lambda c: ["estimate", "--object", "nope"], "nope"),
    # --- estimate: paths
    ("estimate-plot-dir", lambda c: [*EST, "--plot", c.directory("p.png")], "p.png"),
    ("estimate-plot-suffix", lambda c: [*EST, "--plot", c.path("p.txt")], "--plot"),
    ("estimate-plot-read-only", lambda c: [*EST, "--plot", c.read_only() + "/p.png"], "ro"),
    ("estimate-plot-under-file", lambda c: [*EST, "--plot", c.file() + "/p.png"], "a-file"),
    # --- estimate and translate: calibration (issue 18)
    (
        "estimate-calibration-missing",
        lambda c: [*EST, "--calibration", c.path("none.json"), "--target-containment", "0.9"],
        "none.json",
    ),
    (
        "estimate-calibration-dir",
        lambda c: [*EST, "--calibration", c.directory("c.json"), "--target-containment", "0.9"],
        "c.json",
    ),
    (
        "estimate-calibration-not-one",
        lambda c: [*EST, "--calibration", c.file("c.json", b"{}"), "--target-containment", "0.9"],
        "c.json: format",
    ),
    (
        "estimate-calibration-without-target",
        lambda c: [*EST, "--calibration", c.file("c.json", b"{}")],
        "--target-containment",
    ),
    (
        "estimate-target-1",
        lambda c: [*EST, "--calibration", c.file("c.json", b"{}"), "--target-containment", "1"],
        "--target-containment",
    ),
    (
        "estimate-target-nan",
        lambda c: [*EST, "--target-containment", "nan"],
        "--target-containment",
    ),
    (
        "estimate-target-without-calibration",
        lambda c: [*EST, "--target-containment", "0.9"],
        "--calibration",
    ),
    (
        "translate-calibration-missing",
        lambda c: [*TRA, "--target-mm", "40,0", "--calibration", c.path("none.json")],
        "none.json",
    ),
    _translate_flag("translate-target-0", "--target-containment", "0"),
    # --- calibrate
    (
        "calibrate-not-a-run",
        lambda c: ["calibrate", c.directory(), "--out", c.path("c.json")],
        "a-dir",
    ),
    ("calibrate-no-dir", lambda c: ["calibrate", "--out", c.path("c.json")], "RUN_DIR"),
    (
        "calibrate-out-read-only",
        lambda c: ["calibrate", c.run_dir(), "--out", c.read_only() + "/c.json"],
        "ro",
    ),
    (
        "calibrate-out-under-file",
        lambda c: ["calibrate", c.run_dir(), "--out", c.file() + "/c.json"],
        "a-file",
    ),
    # --- train
    ("train-no-model", lambda c: ["train", "--out", c.path("t")], "model"),
    ("train-seed-negative", lambda c: [*_train_argv(c), "--seed", "-1"], "--seed"),
    ("train-objects-0", lambda c: [*_train_argv(c), "--objects", "0"], "--objects"),
    ("train-trials-1", lambda c: [*_train_argv(c), "--trials", "1"], "--trials"),
    ("train-pushes-4", lambda c: [*_train_argv(c), "--pushes", "4"], "--pushes"),
    ("train-steps-text", lambda c: [*_train_argv(c), "--steps", "many"], "--steps"),
    ("train-batch-0", lambda c: [*_train_argv(c), "--batch", "0"], "--batch"),
    ("train-out-read-only", lambda c: ["train", "pushnet", "--out", c.read_only() + "/t"], "ro"),
    ("train-out-under-file", lambda c: ["train", "pushnet", "--out", c.file() + "/t"], "a-file"),
    # --- translate: numbers
    ("translate-target-1e6", lambda c: [*TRA, "--target-mm=1e6,0"], "--target-mm"),
    ("translate-target-nan", lambda c: [*TRA, "--target-mm", "nan,0"], "--target-mm"),
    ("translate-target-2001", lambda c: [*TRA, "--target-mm", "-2001,0"], "--target-mm"),
    _translate_flag("translate-asynchrony-nan", "--asynchrony-mm", "nan"),
    _translate_flag("translate-asynchrony-100", "--asynchrony-mm", "100"),
    _translate_flag("translate-stroke-zero", "--max-stroke-mm", "0"),
    _translate_flag("translate-stroke-inf", "--max-stroke-mm", "inf"),
    _translate_flag("translate-tolerance-negative", "--tolerance-mm", "-1"),
    _translate_flag("translate-tolerance-nan", "--tolerance-mm", "nan"),
    _translate_flag("translate-cosine-threshold-2", "--cosine-threshold", "2"),
    _translate_flag("translate-assumed-mu-p-0", "--assumed-mu-p", "0"),
    _translate_flag("translate-assumed-mu-p-10", "--assumed-mu-p", "10"),
    ("translate-pairs-0", lambda c: [*TRA, "--target-mm", "40,0", "--pairs", "0"], "--pairs"),
    ("translate-pairs-1e9", lambda c: [*TRA, "--target-mm", "40,0", "--pairs", "1e9"], "--pairs"),
    (
        "translate-method-keeps-no-region",
        lambda c: [*TRA, "--target-mm", "40,0", "--method", "pushnet"],
        "--method",
    ),
    (
        "translate-estimates-0",
        lambda c: [*TRA, "--target-mm", "40,0", "--estimates", "0"],
        "--estimates",
    ),
    (
        "translate-estimates-2.5",
        lambda c: [*TRA, "--target-mm", "40,0", "--estimates", "2.5"],
        "--estimates",
    ),
    ("translate-mu-p-10", lambda c: [*TRA, "--target-mm", "40,0", "--mu-p", "10"], "--mu-p"),
    _translate_flag("translate-speed-huge", "--speed-mm-s", "1e9"),
    ("translate-seed-huge", lambda c: [*TRA, "--target-mm", "40,0", "--seed", "1e30"], "--seed"),
    ("translate-target-missing", lambda c: TRA, "--target-mm"),
    # --- translate: paths
    (
        "translate-region-dir",
        lambda c: [*TRA, "--target-mm", "40,0", "--region-from", c.directory()],
        "a-dir",
    ),
    (
        "translate-region-missing",
        lambda c: [*TRA, "--target-mm", "40,0", "--region-from", c.path("absent.json")],
        "absent.json",
    ),
    (
        "translate-region-unreadable",
        lambda c: [*TRA, "--target-mm", "40,0", "--region-from", c.unreadable()],
        "unreadable.json",
    ),
    (
        "translate-plot-dir",
        lambda c: [*TRA, "--target-mm", "40,0", "--plot", c.directory("t.png")],
        "t.png",
    ),
    # --- push
    (
        "push-contact-nan",
        lambda c: ["push", "--object", "rectangle", "--contact-mm=nan,0"],
        "--contact-mm",
    ),
    (
        "push-contact-inf",
        lambda c: ["push", "--object", "rectangle", "--contact-mm", "inf,0"],
        "--contact-mm",
    ),
    (
        "push-contact-far",
        lambda c: ["push", "--object", "rectangle", "--contact-mm", "1e9,0"],
        "--contact-mm",
    ),
    (
        "push-contact-one",
        lambda c: ["push", "--object", "rectangle", "--contact-mm", "-60"],
        "--contact-mm",
    ),
    ("push-direction-inf", lambda c: [*PUSH, "--direction-deg", "inf"], "--direction-deg"),
    ("push-direction-nan", lambda c: [*PUSH, "--direction-deg", "nan"], "--direction-deg"),
    ("push-direction-huge", lambda c: [*PUSH, "--direction-deg", "-1e9"], "--direction-deg"),
    ("push-com-nan", lambda c: [*PUSH, "--com-mm", "nan,nan"], "--com-mm"),
    ("push-mu-p-11", lambda c: [*PUSH, "--mu-p", "11"], "--mu-p"),
    ("push-mu-g-negative", lambda c: [*PUSH, "--mu-g=-0.1"], "--mu-g"),
    ("push-speed-huge", lambda c: [*PUSH, "--speed-mm-s", "1e9"], "--speed-mm-s"),
    ("push-distance-huge", lambda c: [*PUSH, "--distance-mm", "1e7"], "--distance-mm"),
    ("push-distance-zero", lambda c: [*PUSH, "--distance-mm", "0"], "--distance-mm"),
    ("push-distance-negative", lambda c: [*PUSH, "--distance-mm", "-5"], "--distance-mm"),
    ("push-animate-no-folder", lambda c: [*PUSH, "--animate", c.path("no/x.gif")], "--animate"),
    ("push-animate-suffix", lambda c: [*PUSH, "--animate", c.path("x.png")], "--animate"),
    ("push-animate-dir", lambda c: [*PUSH, "--animate", c.directory("d.gif")], "--animate"),
    ("push-animate-read-only", lambda c: [*PUSH, "--animate", c.read_only() + "/x.gif"], "ro"),
    ("push-animate-frames-1", lambda c: [*PUSH, "--animate-frames", "1"], "--animate-frames"),
    ("estimate-animate-suffix", lambda c: [*EST, "--animate", c.path("x.mp3")], "--animate"),
    ("estimate-animate-mvt", lambda c: [*EST, "--animate", c.path("x.gif")], "mvt"),
    (
        "translate-animate-no-folder",
        lambda c: [*TRA, "--target-mm", "40,0", "--animate", c.path("no/x.gif")],
        "--animate",
    ),
    ("push-config", lambda c: [*PUSH, "--config", "Z"], "--config"),
    ("push-engine", lambda c: [*PUSH, "--engine", "bullet"], "--engine"),
    ("push-jaw-contact-nan", lambda c: [*PUSH, "--jaw-contact-mm=nan,0"], "--jaw-contact-mm"),
    ("push-asynchrony-100", lambda c: [*PUSH, "--asynchrony-mm", "100"], "--asynchrony-mm"),
    ("push-asynchrony-alone", lambda c: [*PUSH, "--asynchrony-mm", "1"], "--jaw-contact-mm"),
    ("push-jaw-no-direction", lambda c: [*PUSH, "--jaw-contact-mm", "0,40"], "--direction-deg"),
    # --- replay: numbers (checked before the paths) and paths
    ("replay-mu-p-negative", lambda c: ["replay", "x.json", "--mu-p", "-1"], "--mu-p"),
    ("replay-mu-p-nan", lambda c: ["replay", "x.json", "--mu-p", "nan"], "--mu-p"),
    ("replay-d-e-inf", lambda c: ["replay", "x.json", "--d-e-mm", "inf"], "--d-e-mm"),
    (
        "replay-theta-e-negative",
        lambda c: ["replay", "x.json", "--theta-e-deg=-1"],
        "--theta-e-deg",
    ),
    ("replay-delta-negative", lambda c: ["replay", "x.json", "--delta-deg=-1"], "--delta-deg"),
    ("replay-delta-separated", lambda c: ["replay", "x.json", "--delta-deg", "-1"], "--delta-deg"),
    (
        "replay-sim-sample-negative",
        lambda c: ["replay", "x.json", "--sim-sample", "-1"],
        "--sim-sample",
    ),
    ("replay-sim-sample-text", lambda c: ["replay", "x.json", "--sim-sample", "x"], "--sim-sample"),
    ("replay-dir", lambda c: ["replay", c.directory()], "a-dir"),
    ("replay-missing", lambda c: ["replay", c.path("absent.json")], "absent.json"),
    ("replay-unreadable", lambda c: ["replay", c.unreadable()], "unreadable.json"),
    # --- run: the study file
    ("run-study-dir", lambda c: ["run", c.directory(), "--out", c.path("o")], "a-dir"),
    (
        "run-workers-0",
        lambda c: ["run", c.study(), "--out", c.path("o"), "--workers", "0"],
        "--workers",
    ),
    (
        "run-study-missing",
        lambda c: ["run", c.path("absent.toml"), "--out", c.path("o")],
        "absent.toml",
    ),
    (
        "run-study-unreadable",
        lambda c: ["run", c.unreadable("s.toml"), "--out", c.path("o")],
        "s.toml",
    ),
    (
        "run-study-binary",
        lambda c: ["run", c.study(raw=b"\xff\xfe\x00bin"), "--out", c.path("o")],
        "study.toml",
    ),
    (
        "run-part-parent",
        lambda c: ["run", c.study(SUITE.replace('"first"', '"../x"')), "--out", c.path("o")],
        "parts[0].name",
    ),
    (
        "run-part-absolute",
        lambda c: ["run", c.study(SUITE.replace('"first"', '"/tmp/x"')), "--out", c.path("o")],
        "parts[0].name",
    ),
    (
        "run-object-path",  # a study names its objects; the error says how to add one
        lambda c: [
            "run",
            c.study(TINY.replace('["rectangle"]', '["parts/bracket.toml"]')),
            "--out",
            c.path("o"),
        ],
        "objects add",
    ),
    (
        "run-part-dot",
        lambda c: ["run", c.study(SUITE.replace('"first"', '"."')), "--out", c.path("o")],
        "parts[0].name",
    ),
    (
        "run-part-empty",
        lambda c: ["run", c.study(SUITE.replace('"first"', '""')), "--out", c.path("o")],
        "parts[0].name",
    ),
    (
        "run-part-slash",
        lambda c: ["run", c.study(SUITE.replace('"first"', '"a/b"')), "--out", c.path("o")],
        "parts[0].name",
    ),
    (
        "run-part-dotdot",
        lambda c: ["run", c.study(SUITE.replace('"second"', '".."')), "--out", c.path("o")],
        "parts[1].name",
    ),
    (
        "run-part-duplicate",
        lambda c: ["run", c.study(SUITE.replace('"second"', '"First"')), "--out", c.path("o")],
        "parts",
    ),
    # --- run: --out and --chunks
    ("run-out-file", lambda c: ["run", c.study(), "--out", c.file()], "a-file"),
    ("run-out-read-only", lambda c: ["run", c.study(), "--out", c.read_only()], "ro"),
    ("run-out-under-file", lambda c: ["run", c.study(), "--out", c.file() + "/o"], "a-file"),
    (
        "run-out-chunks-file",
        lambda c: ["run", c.study(), "--out", c.run_dir(edit=_chunks_file)],
        "chunks",
    ),
    (
        "run-chunks-range",
        lambda c: ["run", c.study(), "--out", c.path("o"), "--chunks", "1:99"],
        "--chunks",
    ),
    (
        "run-chunks-text",
        lambda c: ["run", c.study(), "--out", c.path("o"), "--chunks", "x"],
        "--chunks",
    ),
    (
        "run-chunks-negative",
        lambda c: ["run", c.study(), "--out", c.path("o"), "--chunks", "-1:2"],
        "--chunks",
    ),
    # --- run, report, merge: manifests of the wrong content
    (
        "run-manifest-binary",
        lambda c: ["run", c.study(), "--out", c.run_dir(manifest=b"\x89PNG\x00\xff")],
        MANIFEST,
    ),
    (
        "run-manifest-list",
        lambda c: ["run", c.study(), "--out", c.run_dir(manifest=[1, 2])],
        MANIFEST,
    ),
    (
        "run-manifest-incomplete",
        lambda c: ["run", c.study(), "--out", c.run_dir(manifest={"study_sha256": "0" * 64})],
        MANIFEST,
    ),
    (
        "run-manifest-dir",
        lambda c: [
            "run",
            c.study(),
            "--out",
            c.run_dir(edit=lambda o: ((o / MANIFEST).unlink(), (o / MANIFEST).mkdir())),
        ],
        MANIFEST,
    ),
    ("report-manifest-binary", lambda c: ["report", c.run_dir(manifest=b"\x00\x01\x02")], MANIFEST),
    ("report-manifest-list", lambda c: ["report", c.run_dir(manifest=[])], MANIFEST),
    (
        "report-manifest-no-chunks-done",
        lambda c: ["report", c.run_dir(manifest=c.manifest(chunks_done=None))],
        "chunks_done",
    ),
    (
        "report-chunks-done-99-x",
        lambda c: ["report", c.run_dir(manifest=c.manifest(chunks_done=[0, 1, 99, "x"]))],
        "chunks_done[2]",
    ),
    (
        "report-chunks-done-unrecorded",
        lambda c: ["report", c.run_dir(manifest=c.manifest(chunks_done=[0]))],
        "chunks.",
    ),
    (
        "report-n-chunks",
        lambda c: ["report", c.run_dir(manifest=c.manifest(n_chunks=9))],
        "n_chunks",
    ),
    (
        "run-chunks-done-99-x",
        lambda c: [
            "run",
            c.study(),
            "--out",
            c.run_dir(manifest=c.manifest(chunks_done=[99, "x"])),
        ],
        "chunks_done[0]",
    ),
    (
        "merge-manifest-list",
        lambda c: ["merge", c.run_dir(manifest=[0]), "--out", c.path("m")],
        MANIFEST,
    ),
    (
        "run-results-dir",
        lambda c: ["run", c.study(), "--out", c.run_dir(edit=_results_dir)],
        RESULTS,
    ),
    ("report-results-dir", lambda c: ["report", c.run_dir(edit=_results_dir)], RESULTS),
    # --- report
    ("report-missing", lambda c: ["report", c.path("absent")], "absent"),
    ("report-file", lambda c: ["report", c.file()], "a-file"),
    ("report-read-only", lambda c: ["report", c.read_only_run_dir()], "ro-run"),
    ("report-chunks-file", lambda c: ["report", c.run_dir(edit=_chunks_file)], "chunks"),
    (
        "report-truncated-chunk",
        lambda c: ["report", c.run_dir(edit=_truncate_chunk)],
        "chunk-000001.parquet",
    ),
    (
        "report-deleted-chunk",
        lambda c: ["report", c.run_dir(edit=_delete_chunk)],
        "chunk-000000.parquet",
    ),
    ("report-no-dir-arg", lambda c: ["report"], "dir"),
    # --- merge
    ("merge-missing", lambda c: ["merge", c.path("absent"), "--out", c.path("m")], "absent"),
    ("merge-file", lambda c: ["merge", c.file(), "--out", c.path("m")], "a-file"),
    ("merge-out-file", lambda c: ["merge", c.run_dir(), "--out", c.file()], "a-file"),
    ("merge-out-read-only", lambda c: ["merge", c.run_dir(), "--out", c.read_only()], "ro"),
    (
        "merge-truncated-chunk",
        lambda c: ["merge", c.run_dir(edit=_truncate_chunk), "--out", c.path("m")],
        "chunk-000001.parquet",
    ),
    (
        "merge-deleted-chunk",
        lambda c: ["merge", c.run_dir(edit=_delete_chunk), "--out", c.path("m")],
        "chunk-000000.parquet",
    ),
    # --- bench
    ("bench-target", lambda c: ["bench", "gpu"], "gpu"),
    ("bench-estimate-trials-0", lambda c: ["bench", "estimate", "--trials", "0"], "--trials"),
    (
        "bench-estimate-trials-huge",
        lambda c: ["bench", "estimate", "--trials", "10000000"],
        "--trials",
    ),
    (
        "bench-estimate-candidates-0",
        lambda c: ["bench", "estimate", "--candidates", "0"],
        "--candidates",
    ),
    ("bench-estimate-repeats-0", lambda c: ["bench", "estimate", "--repeats", "0"], "--repeats"),
    ("bench-region-n-huge", lambda c: ["bench", "region", "--n", "1000000"], "--n"),
    ("bench-region-n-0", lambda c: ["bench", "region", "--n", "0"], "--n"),
    ("bench-region-repeats-0", lambda c: ["bench", "region", "--repeats", "0"], "--repeats"),
    ("bench-region-seed-negative", lambda c: ["bench", "region", "--seed", "-1"], "--seed"),
    (
        "bench-region-min-repeat-nan",
        lambda c: ["bench", "region", "--min-repeat-s", "nan"],
        "--min-repeat-s",
    ),
    (
        "bench-physics-batches-text",
        lambda c: ["bench", "physics", "--mjx-batches", "abc"],
        "--mjx-batches",
    ),
    (
        "bench-physics-batches-empty",
        lambda c: ["bench", "physics", "--mjx-batches", "1,,2"],
        "--mjx-batches",
    ),
    (
        "bench-physics-batches-huge",
        lambda c: ["bench", "physics", "--mjx-batches", "1,100000000"],
        "--mjx-batches",
    ),
    (
        "bench-physics-quasistatic-batches-huge",
        lambda c: ["bench", "physics", "--quasistatic-batches", "1,1000000"],
        "--quasistatic-batches",
    ),
    (
        "bench-engines-pushes-0",
        lambda c: ["bench", "engines", "--pushes-per-object", "0"],
        "--pushes-per-object",
    ),
    (
        "bench-engines-angle-90",
        lambda c: ["bench", "engines", "--max-angle-deg", "90"],
        "--max-angle-deg",
    ),
    (
        "bench-physics-native-0",
        lambda c: ["bench", "physics", "--native-batch", "0"],
        "--native-batch",
    ),
    (
        "bench-physics-speed-huge",
        lambda c: ["bench", "physics", "--speed-mm-s", "1e9"],
        "--speed-mm-s",
    ),
    (
        "bench-physics-distance-inf",
        lambda c: ["bench", "physics", "--distance-mm", "inf"],
        "--distance-mm",
    ),
]


# ---------------------------------------------------------------------------------------------
# Issue 35: the cases an independent tester found (tracebacks, hangs, nonsense accepted)


def _fifo(c, name: str) -> str:
    """A FIFO: opening it for reading blocks until a writer comes, so it must be refused unread."""
    path = c.path(name)
    if isinstance(c, Ctx):  # not the coverage test's stand-in
        os.mkfifo(path)
    return path


def _calibration() -> dict:
    from evtjax import calibrated, calibration

    n = 8
    rows = {
        "category": np.array(["convex_polygonal"] * n),
        "edge": np.array(["straight"] * n),
        "d_e_mm": np.full(n, 2.0),
        "theta_e_deg": np.full(n, 3.0),
        "applied_scale": np.ones(n),
        "normal_error_scale": np.ones(n),
        "delta_minus_alpha_deg": np.zeros(n),
        "failed": np.zeros(n, bool),
    }
    return {
        "format": calibrated.FORMAT,
        "format_version": calibrated.FORMAT_VERSION,
        "bin_edges": calibrated.bin_edges(),
        "rules": {"band": calibration.bin_rule("band", rows)},
    }


def _calib_case(case: str, edit, names: str):
    def build(c):
        calib = _calibration()
        edit(calib["rules"]["band"])
        path = c.file("calib.json", json.dumps(calib).encode())
        return [*EST, "--com-mm", "10,5", "--calibration", path, "--target-containment", "0.5"]

    return (case, build, names)


def _set_all(key, value):
    return lambda bins: [b.__setitem__(key, value) for b in bins]


def _region_case(case: str, payload: bytes, names: str):
    return (
        case,
        lambda c: [*TRA, "--target-mm", "40,0", "--region-from", c.file("r.json", payload)],
        names,
    )


ENDPOINTS = "real_push_endpoints_plywood_rect1_v20.json"


def _replay_case(case: str, payload: bytes, names: str):
    return (case, lambda c: ["replay", c.file(ENDPOINTS, payload), "--sim-sample", "0"], names)


def _endpoints(speed: str) -> bytes:
    record = '{"init_object_pose": [0, 0, 0], "final_object_pose": [0.01, 0, 0], '
    record += '"init_tip_xy": [-0.06, 0], "final_tip_xy": [-0.05, 0]}'
    return f'{{"shape": "rect1", "push_speed_mm_per_s": {speed}, "records": [{record}]}}'.encode()


def _nested(depth: int):
    value: object = 1
    for _ in range(depth):
        value = [value]
    return value


SQUARE = b'{"region_mm": [[-5, -5], [5, -5], [5, 5], [-5, 5]]}'
DEEP = b"[" * 5000 + b"]" * 5000

CASES += [
    # Hangs: a FIFO given as the study, region, calibration or replay file.
    ("run-study-fifo", lambda c: ["run", _fifo(c, "s.toml"), "--out", c.path("o")], "a FIFO"),
    (
        "translate-region-fifo",
        lambda c: [*TRA, "--target-mm", "40,0", "--region-from", _fifo(c, "r.json")],
        "a FIFO",
    ),
    (
        "estimate-calibration-fifo",
        lambda c: [*EST, "--calibration", _fifo(c, "c.json"), "--target-containment", "0.5"],
        "a FIFO",
    ),
    ("replay-fifo", lambda c: ["replay", _fifo(c, ENDPOINTS)], "a FIFO"),
    # Study files: a top-level key given as an inline table, draws no object allows.
    ("run-study-inline-name", lambda c: ["run", c.study('name = {x = 1}\n' + TINY.split("\n", 2)[2]), "--out", c.path("o")], "name: expected a string"),
    ("run-study-inline-objects", lambda c: ["run", c.study(TINY.replace('objects = ["rectangle"]', "objects = {a = 1}")), "--out", c.path("o")], "objects"),
    ("run-study-com-margin", lambda c: ["run", c.study(TINY + "[true]\ncom_margin_mm = 50.0\n"), "--out", c.path("o")], "true.com_margin_mm"),
    ("run-study-corner-margin", lambda c: ["run", c.study(TINY + "[contacts]\ncorner_margin_mm = 100.0\n"), "--out", c.path("o")], "contacts.corner_margin_mm"),
    ("run-study-deep", lambda c: ["run", c.study(TINY + "[true]\nmu_p = " + "[" * 3000 + "]" * 3000 + "\n"), "--out", c.path("o")], "nested deeper"),
    ("run-study-huge-int", lambda c: ["run", c.study(TINY + "[true]\nmu_p = " + "9" * 400 + "\n"), "--out", c.path("o")], "true.mu_p"),
    ("run-study-too-large", lambda c: ["run", c.study(TINY + "#" * (2 << 20) + "\n"), "--out", c.path("o")], "larger than"),
    # Calibration files edited by hand.
    _calib_case("calibration-bin-string", lambda b: b.__setitem__(0, "x"), "rules.band[0]"),
    _calib_case("calibration-bin-no-edge", lambda b: b[0].pop("edge"), "rules.band[0].edge"),
    _calib_case("calibration-upper-string", _set_all("upper", "0.1"), "rules.band[0].upper"),
    _calib_case("calibration-upper-null", _set_all("upper", None), "rules.band[0].upper"),
    _calib_case("calibration-monotone-nan", _set_all("upper_monotone", math.nan), "upper_monotone"),
    _calib_case("calibration-monotone-negative", _set_all("upper_monotone", -1.0), "upper_monotone"),
    _calib_case("calibration-failures-over-n", _set_all("failures", 99), "failures"),
    _calib_case("calibration-bin-out-of-range", _set_all("bin", 999), "bin"),
    _calib_case("calibration-deep", lambda b: b[0].__setitem__("hi", _nested(40)), "nested deeper"),
    ("estimate-calibration-deep", lambda c: [*EST, "--calibration", c.file("c.json", DEEP), "--target-containment", "0.5"], "nested deeper"),
    # --region-from files.
    _region_case("region-strings", b'{"region_mm": [["-5", "-5"], ["5", "-5"], ["5", "5"], ["-5", "5"]]}', "region_mm[0]"),
    _region_case("region-nan", SQUARE.replace(b"[5, 5]", b"[NaN, 5]"), "region_mm[2]"),
    _region_case("region-bool", SQUARE.replace(b"[5, 5]", b"[true, 5]"), "region_mm[2]"),
    _region_case("region-huge", SQUARE.replace(b"[5, 5]", b"[1e999, 5]"), "region_mm[2]"),
    _region_case("region-two-points", b'{"region_mm": [[0, 0], [1, 1]]}', "region_mm"),
    _region_case("region-not-list", b'{"region_mm": {"a": 1}}', "region_mm"),
    _region_case("region-deep", DEEP, "nested deeper"),
    _region_case("region-outside-hull", SQUARE.replace(b"5", b"500"), "convex hull"),
    # Replay files.
    _replay_case("replay-speed-nan", _endpoints("NaN"), "push_speed_mm_per_s"),
    _replay_case("replay-speed-inf", _endpoints("1e999"), "push_speed_mm_per_s"),
    _replay_case("replay-speed-huge", _endpoints("5000"), "push_speed_mm_per_s"),
    _replay_case("replay-pose-strings", _endpoints("20").replace(b"[0, 0, 0]", b'["0", "0", "0"]'), "init_object_pose"),
    _replay_case("replay-deep", DEEP, "nested deeper"),
    # Empty or folder-only output names.
    ("estimate-plot-empty", lambda c: [*EST, "--plot", ""], "--plot"),
    ("estimate-plot-root", lambda c: [*EST, "--plot", "/"], "--plot"),
    ("estimate-plot-dotdot", lambda c: [*EST, "--plot", c.path("x/..")], "--plot"),
    ("translate-plot-empty", lambda c: [*TRA, "--target-mm", "40,0", "--plot", ""], "--plot"),
    ("calibrate-out-empty", lambda c: ["calibrate", c.run_dir(), "--out", ""], "--out"),
    ("calibrate-out-dir", lambda c: ["calibrate", c.run_dir(), "--out", c.directory()], "--out"),
    # The planner's new flag.
    _translate_flag("translate-max-detour-below-1", "--max-detour", "0.5"),
    _translate_flag("translate-max-detour-nan", "--max-detour", "nan"),
]  # fmt: skip


CASES += [
    # --- cache: its two actions take no value; a missing or unknown action is one line
    ("cache-no-action", lambda c: ["cache"], "ACTION"),
    ("cache-unknown-action", lambda c: ["cache", "wipe"], "wipe"),
    ("cache-info-extra", lambda c: ["cache", "info", "--stale"], "--stale"),
    ("cache-clear-value", lambda c: ["cache", "clear", "--stale=yes"], "--stale"),
    # --- bench study
    ("bench-study-chunks-0", lambda c: ["bench", "study", "--chunks", "0"], "--chunks"),
    ("bench-study-no-file", lambda c: ["bench", "study", c.path("none.toml")], "none.toml"),
    (
        "bench-study-object",
        lambda c: ["bench", "study", c.study(TINY), "--object", "hexagon"],
        "hexagon",
    ),
]

# --- objects add: each refused before anything is written
ADD = ["objects", "add", "part"]
SQUARE = ["--polygon", "0,0;40,0;40,40;0,40"]
CASES += [
    ("objects-add-mask-no-scale", lambda c: [*ADD, "--mask", c.path("m.png"), "--mass-g", "5", "--thickness-mm", "5"], "--px-per-mm"),
    ("objects-add-mask-scale-0", lambda c: [*ADD, "--mask", c.path("m.png"), "--px-per-mm", "0", "--mass-g", "5"], "--px-per-mm"),
    ("objects-add-mask-missing", lambda c: [*ADD, "--mask", c.path("none.png"), "--px-per-mm", "4", "--mass-g", "5", "--thickness-mm", "5"], "none.png"),
    ("objects-add-mesh-missing", lambda c: [*ADD, "--mesh", c.path("none.stl"), "--density-g-cm3", "1"], "none.stl"),
    ("objects-add-mass-negative", lambda c: [*ADD, *SQUARE, "--mass-g", "-1", "--thickness-mm", "5"], "--mass-g"),
    ("objects-add-density-nan", lambda c: [*ADD, *SQUARE, "--density-g-cm3", "nan", "--thickness-mm", "5"], "--density-g-cm3"),
    ("objects-add-thickness-0", lambda c: [*ADD, *SQUARE, "--mass-g", "5", "--thickness-mm", "0"], "--thickness-mm"),
    ("objects-add-no-mass", lambda c: [*ADD, *SQUARE, "--thickness-mm", "5"], "--mass-g"),
    ("objects-add-com-text", lambda c: [*ADD, *SQUARE, "--mass-g", "5", "--thickness-mm", "5", "--com-mm", "a,b"], "--com-mm"),
    ("objects-add-scale-inf", lambda c: [*ADD, "--mask", c.path("m.png"), "--px-per-mm", "inf", "--mass-g", "5"], "--px-per-mm"),
    # --- replay --metrics, report --animate
    ("replay-split-zero", lambda c: ["replay", "x.json", "--metrics", "--split", "0"], "--split"),
    ("replay-split-one", lambda c: ["replay", "x.json", "--metrics", "--split", "1"], "--split"),
    ("replay-seed-negative", lambda c: ["replay", "x.json", "--metrics", "--seed=-1"], "--seed"),
    ("report-animate-negative", lambda c: ["report", c.directory(), "--animate=-1"], "--animate"),
    ("report-animate-many", lambda c: ["report", c.directory(), "--animate", "1000"], "--animate"),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "names"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_status_2(argv, names, tmp_path, study_dir, capsys, no_work):
    ctx = Ctx(tmp_path, study_dir)
    try:
        args = argv(ctx)
        status = main(args)
    finally:
        for undo in ctx.cleanups:
            undo()
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert status == 2, err
    assert "Traceback" not in captured.err
    assert len(err.splitlines()) == 1, err
    assert names in err, err


def test_cases_cover_every_subcommand_and_number_flag():
    """The table above has a case for every subcommand (and bench target), and for every flag
    that takes a number or a path."""
    import argparse

    tokens = set()
    for _, build, _ in CASES:
        tokens.update(t.split("=")[0] for t in build(_Dummy()))

    def subparsers(p):
        return [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]

    missing = []
    (commands,) = subparsers(cli.build_parser())
    for name, p in commands.choices.items():
        nested = subparsers(p)
        for label, q in (
            [(f"{name} {t}", q) for t, q in nested[0].choices.items()] if nested else [(name, p)]
        ):
            if not set(label.split()) <= tokens:
                missing.append(label)
            for action in q._actions:
                if action.option_strings and action.type is not None:
                    if action.option_strings[0] not in tokens:
                        missing.append(f"{label} {action.option_strings[0]}")
    assert not missing, f"no bad-input case for: {missing}"


class _Dummy:
    """A Ctx stand-in that builds nothing, for reading the table's argv."""

    def __getattr__(self, name):
        return lambda *a, **k: "x"


def test_negative_first_coordinate_in_the_separated_form():
    """`--contact-mm -60,0` (and every X,Y flag) reads as a value, as `--contact-mm=-60,0` does."""
    parser = cli.build_parser()
    for argv, attribute in (
        (["push", "--object", "rectangle", "--contact-mm", "-60,0"], "contact_mm"),
        (["push", "--object", "r", "--contact-mm", "0,-40", "--com-mm", "-5,-1.5"], "com_mm"),
        (["estimate", "--object", "rectangle", "--com-mm", "-10,5"], "com_mm"),
        (["translate", "--object", "rectangle", "--target-mm", "-40,0"], "target_mm"),
        (["translate", "--object", "rectangle", "--target-mm", "-.5e2,-0"], "target_mm"),
    ):
        args = parser.parse_args(cli.join_negative_values(argv))
        x, _ = getattr(args, attribute)
        assert x < 0, argv
    args = parser.parse_args(cli.join_negative_values([*PUSH, "--direction-deg", "-1e1"]))
    assert args.direction_deg == -10.0
    # Only option values are joined; `--` ends the options.
    assert cli.join_negative_values(["--a", "--", "-1,0"]) == ["--a", "--", "-1,0"]


def test_push_with_negative_contact_runs(capsys):
    assert main(["push", "--object", "rectangle", "--contact-mm", "-60,0", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["contact_mm"][0] == pytest.approx(-60.0, abs=0.5)


def test_messages_use_flag_units_not_radians(capsys):
    assert main(["replay", "x.json", "--delta-deg=-1"]) == 2
    err = capsys.readouterr().err
    assert "--delta-deg" in err and "deg" in err and "-0.0174" not in err and "delta:" not in err


def test_plot_says_the_path_it_wrote(tmp_path, capsys):
    target = tmp_path / "regions"  # no suffix: written as regions.png, and said so
    argv = [*EST, "--pushes", "1", "--plot", str(target)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert f"wrote {target}.png" in err and (tmp_path / "regions.png").stat().st_size > 1000


def test_bom_study_file_is_accepted(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + TINY.encode())
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--no-report"]) == 0
    assert json.loads((out / MANIFEST).read_text())["chunks_done"] == [0, 1]


def test_chunk_size_is_clipped_to_the_trials(tmp_path):
    from evtjax.study.loading import load_studies

    path = tmp_path / "big.toml"
    path.write_text(
        TINY.replace("trials = 4", "trials = 1").replace("chunk_size = 2", "chunk_size = 1000000")
    )
    (study,) = load_studies(path)
    assert study.chunk_size == 1 and study.chunk_size_requested == 1_000_000
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--no-report"]) == 0
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["chunk_size"] == 1 and manifest["chunk_size_requested"] == 1_000_000


def test_replay_reads_a_file_given_twice_once(tmp_path, capsys, monkeypatch):
    import evtjax.replay.report

    seen = []
    monkeypatch.setattr(
        evtjax.replay.report, "read_file", lambda p: seen.append(Path(p)) or _stop()
    )
    path = tmp_path / "real_push_endpoints_abs_rect1_v10.json"
    path.write_text("{}")
    other = tmp_path / "sub"
    other.mkdir()
    assert main(["replay", str(path), str(other / ".." / path.name), "--sim-sample", "0"]) == 2
    assert seen == [path]
    assert "1 duplicate path(s) read once" in capsys.readouterr().err


def _stop():
    from evtjax.errors import EvtjaxError

    raise EvtjaxError("stopped after reading")


@pytest.mark.parametrize(
    "extra",
    ["[true]\ncom_margin_mm = 50.0\n", "[contacts]\ncorner_margin_mm = 100.0\n"],
    ids=["com-margin", "corner-margin"],
)
def test_study_draws_refused_before_dir_is_written(tmp_path, capsys, extra):
    """Issue 35: these failed in the first chunk, after DIR and manifest.json were written."""
    study = tmp_path / "s.toml"
    study.write_text(TINY + extra)
    assert main(["run", str(study), "--out", str(tmp_path / "out")]) == 2
    assert str(study) in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
