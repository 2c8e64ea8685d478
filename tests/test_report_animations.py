"""`evtjax report DIR --animate N`: the report's unexplained single_push failures drawn as GIFs,
each the push its listed `evtjax push` command reruns (checked against that command's own
outcome), and linked beside the command."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import evtjax
from evtjax import animation, cli, pipeline
from evtjax.experiments import single_push
from evtjax.report import single_push as report_single_push
from evtjax.report.causes import ANIMATIONS, failure_animation_name, push_command
from evtjax.report.figures import FigureDir
from evtjax.study.store import read_results

STUDY = {
    "name": "tiny",
    "experiment": "single_push",
    "objects": ["rectangle"],
    "trials": 4,
    "chunk_size": 4,
    "physics": {"engine": "mujoco", "distance_mm": 10.0},
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("animate") / "tiny"
    assert evtjax.run_study(STUDY, out).complete
    return out


def _table(causes: list[str]) -> dict:
    n = len(causes)
    return {
        "object": np.array(["rectangle"] * n),
        "trial": np.arange(n),
        "cause_band": np.array(causes),
        "cause_evt1": np.array([""] * n),
        "cause_evt2": np.array([""] * n),
    }


def test_unexplained_failures_are_the_unnamed_and_unexplained_causes():
    r = _table(["", "unexplained", "contact_beyond_d_e", "physics_unnamed", "physics_slip"])
    r["cause_evt2"] = np.array(["", "", "", "", "unexplained"])
    assert single_push.unexplained_failures(r).tolist() == [1, 3, 4]
    assert single_push.unexplained_failures({"object": np.array(["a"])}).size == 0


def test_a_listed_failure_links_its_animation_once_drawn(tmp_path, run_dir, monkeypatch):
    r = {k: np.asarray(v) for k, v in read_results(run_dir).items()}
    r["cause_band"] = np.where(np.arange(len(r["trial"])) == 2, "unexplained", "")
    figures = FigureDir(tmp_path)
    before = "\n".join(report_single_push.why_it_failed_lines(r, figures))
    assert f"`{push_command(r, 2)}`" in before and "--animate N" in before
    (tmp_path / ANIMATIONS).mkdir()
    (tmp_path / failure_animation_name(r, 2)).write_bytes(b"GIF89a")
    after = "\n".join(report_single_push.why_it_failed_lines(r, figures))
    assert f"`{push_command(r, 2)}` ([watch]({failure_animation_name(r, 2)}))" in after
    assert "--animate N" not in after


def test_the_animation_is_the_push_of_the_listed_command(run_dir, monkeypatch, capsys):
    """With trial 1 taken for a failure, its GIF is written once, and the push it draws ends
    where `evtjax push <the listed command>` ends."""
    monkeypatch.setattr(single_push, "unexplained_failures", lambda r: np.array([1]))
    written = animation.failure_animations(run_dir, 3)
    r = read_results(run_dir)
    path = run_dir / failure_animation_name(r, 1)
    assert written == [path]
    with Image.open(path) as gif:
        assert gif.n_frames > 10
    assert animation.failure_animations(run_dir, 3) == []  # kept, not drawn again

    trial, com, contact, direction, distance = animation._rerun(r, 1)
    _, out = pipeline.run_pushes(trial, com, contact, direction, distance=distance)
    capsys.readouterr()
    assert cli.main([*push_command(r, 1).split()[1:], "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert math.degrees(float(out.dtheta[0])) == pytest.approx(listed["dtheta_deg"], abs=1e-3)


def test_the_listed_command_reruns_the_study_push(run_dir, capsys):
    """Every trial's `evtjax push` command ends as the study's own push did: the same mass and
    inertia (a CoM drawn in the hull moves the CoM of the shell with A's blocks, the
    mass_config column), frictions, speed and contact, at the command's precision. (With the
    shell's mass instead, as the commands had it, three of the four pushes end 0.03-0.06 deg
    and up to 0.05 mm of slip away.)"""
    r = read_results(run_dir)
    assert set(r["mass_config"]) == {"A"} and set(r["block_config"]) == {""}
    for i in range(len(r["trial"])):
        capsys.readouterr()
        assert cli.main([*push_command(r, i).split()[1:], "--json"]) == 0
        listed = json.loads(capsys.readouterr().out)
        assert listed["dtheta_deg"] == pytest.approx(r["dtheta_deg"][i], abs=1e-2), i
        assert listed["slid_mm"] == pytest.approx(r["slid_mm"][i], abs=5e-3), i
