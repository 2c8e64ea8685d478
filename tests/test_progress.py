"""Progress inside a chunk: native MuJoCo reports its pushes in sub-batches while someone listens,
with outcomes equal to bit to those of one batch; the runner turns them into bar updates that
move inside a chunk and never claim it finished; a finished run has nothing to do."""

from __future__ import annotations

import numpy as np

from evtjax import progress
from evtjax.objects import get_object
from evtjax.sim.push import finger_pushes, make_params, push, snap_to_outline
from evtjax.sim.scene import SceneConfig, build_scene
from evtjax.study import runner


def test_native_sub_batches_report_and_change_nothing():
    spec = get_object("rectangle")
    scene = build_scene(spec, SceneConfig())
    rng = np.random.default_rng(3)
    n = 12
    raw = np.column_stack([rng.uniform(-0.05, 0.05, n), np.full(n, -0.04)])  # the bottom edge
    contact = np.array([snap_to_outline(scene, p)[0] for p in raw])
    params = make_params(spec, n, com=rng.uniform(-0.01, 0.01, (n, 2)), mu_p=0.3)
    pushes = finger_pushes(contact, [0.2, 1.0], distance=0.01)
    whole = push(scene, params, pushes, engine="mujoco")
    heard: list[int] = []
    with progress.counting_pushes(lambda n, seconds: heard.append(n)):
        parts = push(scene, params, pushes, engine="mujoco")
    assert sum(heard) == n and len(heard) > 1  # several sub-batches, every push once
    assert not progress.listening()
    for field in ("dtheta", "displacement", "slid", "max_penetration"):
        np.testing.assert_array_equal(np.asarray(getattr(parts, field)), getattr(whole, field))


class _FakeStudy:
    n_chunks = 3

    def chunk_trials(self, chunk):
        return np.arange(40)

    def chunk_object(self, chunk):
        return "rectangle"


def test_chunk_progress_moves_inside_a_chunk_and_stops_short(monkeypatch):
    monkeypatch.setattr(runner, "PROGRESS_SECONDS", 0.0)
    calls = []
    inside = runner._ChunkProgress(
        lambda *a: calls.append(a), _FakeStudy(), 1, 40, 120, expected=80
    )
    for _ in range(12):
        inside(10, 0.1)  # 120 pushes of an expected 80
    done = [c[0] for c in calls]
    assert done == sorted(done) and done[0] == 45 and done[-1] == 40 + int(0.99 * 40)
    assert all(c[1] == 120 for c in calls)
    assert calls[-1][2] == "chunk 2/3 rectangle: 120 pushes"
    unknown = []
    runner._ChunkProgress(lambda *a: unknown.append(a), _FakeStudy(), 0, 0, 120, None)(5, 0.1)
    assert unknown == [(0, 120, "chunk 1/3 rectangle: 5 pushes")]  # the label moves


def test_study_throughput_counts_the_engines_pushes(tmp_path):
    """bench study's measurement on a small quasi-static single_push study: one push per trial,
    every timed chunk's pushes heard with the engine's seconds, which lie inside the study's."""
    from evtjax.study.loading import load_studies
    from evtjax.study.throughput import study_throughput

    path = tmp_path / "qs.toml"
    path.write_text(
        'name = "qs"\nexperiment = "single_push"\nobjects = ["rectangle"]\ntrials = 64\n'
        'chunk_size = 32\nseed = 4\n[physics]\nengine = "quasistatic"\n'
    )
    (study,) = load_studies(path)
    out = study_throughput(study, chunks=2)
    row = out["objects"]["rectangle"]
    assert row["trials"] == 64 and row["pushes"] == 64
    assert 0 < row["engine_s"] <= row["study_s"]
    assert 0 < row["ratio_study_vs_engine"] <= 1
    assert out["all"]["pushes"] == 64
