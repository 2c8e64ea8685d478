"""evtjax.replay's held-out metrics: the NMSE and its bootstrap against hand computations, the
split, the push-recording format against the MIT reader, and `replay --metrics` on tens of
real pushes (EVTJAX_MIT_PUSH_DIR; skipped when it is not set)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.replay import analysis, dataset, fit, heldout, learned, metrics, pushset

TRI3 = "real_push_endpoints_abs_tri3_v10.json"
RECT1 = "real_push_endpoints_plywood_rect1_v10.json"
# The small real sets: this many records of each file (tens of non-corner pushes).
SMALL_RECORDS = 40
# float32 RealPushes: the same push read through two routes agrees to this (m, rad).
SAME_PUSH_TOL = 1e-5
TINY_GRID = fit.FitGrid(
    pressures=("pads",),
    mu_p=(0.15, 0.4),
    offsets=np.array([[0.0, 0.0], [2e-3, 0.0]]),
    refine=(0.9, 1.0),
)


def _data_dir() -> Path:
    value = os.environ.get("EVTJAX_MIT_PUSH_DIR")
    if not value or not (Path(value) / TRI3).is_file():
        pytest.skip("EVTJAX_MIT_PUSH_DIR is not set to the MIT push kit")
    return Path(value)


# ---------------------------------------------------------------------------------------------
# The metric against hand computations


# Four pushes, computed by hand:
# dx real 1 2 3 4 (mean 2.5, sum of squares about it 5), predicted 1 2 3 5: error 1 -> 0.2.
# dy real 0 0 1 1 (spread 1), predicted 0 1 1 1: error 1 -> 1.0.
# dtheta real .1 -.1 .1 -.1 (spread 0.04), predicted 0: error 0.04 -> 1.0. Overall 2.2 / 3.
REAL = np.array([[1, 0, 0.1], [2, 0, -0.1], [3, 1, 0.1], [4, 1, -0.1]])
PREDICTED = np.array([[1, 0, 0.0], [2, 1, 0.0], [3, 1, 0.0], [5, 1, 0.0]])


def test_nmse_by_hand():
    np.testing.assert_allclose(metrics.nmse(PREDICTED, REAL), [0.2, 1.0, 1.0], rtol=1e-12)
    s = metrics.score(PREDICTED, REAL, np.random.default_rng(0), resamples=200)
    assert s["overall"]["nmse"] == pytest.approx(2.2 / 3, rel=1e-12)
    assert s["dx"]["nmse"] == pytest.approx(0.2, rel=1e-12)


def test_contact_frame_by_hand():
    """Inward normal +y: along the normal is dy, across it (the normal turned +90 deg, -x) is
    -dx, so the contact frame's NMSE is the object frame's with dx and dy swapped."""
    normal = np.tile([0.0, 1.0], (4, 1))
    real = metrics.in_frame(REAL, normal, "contact")
    np.testing.assert_allclose(real[:, 0], REAL[:, 1])
    np.testing.assert_allclose(real[:, 1], -REAL[:, 0])
    predicted = metrics.in_frame(PREDICTED, normal, "contact")
    np.testing.assert_allclose(metrics.nmse(predicted, real), [1.0, 0.2, 1.0], rtol=1e-12)


def test_bootstrap_interval_is_the_percentiles_of_resampled_nmse():
    """The interval against a plain loop over the same resamples, each NMSE written out."""
    rng = np.random.default_rng(11)
    real = rng.normal(size=(30, 3))
    predicted = real + rng.normal(scale=0.5, size=(30, 3))
    s = metrics.score(predicted, real, np.random.default_rng(5), resamples=300)
    draws = np.random.default_rng(5).integers(0, 30, size=(300, 30))
    overall = []
    for d in draws:
        per = [
            sum((predicted[i, j] - real[i, j]) ** 2 for i in d)
            / sum((real[i, j] - np.mean(real[d, j])) ** 2 for i in d)
            for j in range(3)
        ]
        overall.append(sum(per) / 3)
    np.testing.assert_allclose(s["overall"]["ci95"], np.percentile(overall, [2.5, 97.5]))
    assert s["overall"]["ci95"][0] < s["overall"]["nmse"] < s["overall"]["ci95"][1]


def test_split_is_seeded_and_disjoint():
    train, test = metrics.split(11, 0.5, np.random.default_rng(3))
    again = metrics.split(11, 0.5, np.random.default_rng(3))
    np.testing.assert_array_equal(train, again[0])
    assert len(test) == 6 and sorted([*train, *test]) == list(range(11))
    with pytest.raises(EvtjaxError, match="split"):
        metrics.split(3, 0.5, np.random.default_rng(0))


# ---------------------------------------------------------------------------------------------
# The push-recording format


def _records(data_dir: Path, name: str, n: int) -> list[dict]:
    return json.loads((data_dir / name).read_text())["records"][:n]


def _write(path: Path, payload: dict) -> Path:
    path.write_text(json.dumps(payload))
    return path


def _small_endpoint_file(data_dir: Path, out: Path, name: str) -> Path:
    payload = json.loads((data_dir / name).read_text())
    payload["records"] = payload["records"][:SMALL_RECORDS]
    return _write(out / name, payload)


def _same_pushes(a, b, fields=("contact", "direction", "push_angle", "dtheta", "displacement")):
    for name in fields:
        np.testing.assert_allclose(
            np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), atol=SAME_PUSH_TOL
        )


def test_push_file_reads_as_the_mit_file(tmp_path):
    """The same tri3 pushes as an endpoint file and as push files: by library name with the tip's
    world positions, with the outline instead of the name, and by contact, direction and
    travel in O."""
    data_dir = _data_dir()
    records = _records(data_dir, TRI3, 12)
    mit = dataset.read_file(
        _write(tmp_path / TRI3, {"shape": "tri3", "push_speed_mm_per_s": 10, "records": records})
    )
    keys = ("init_object_pose", "final_object_pose", "init_tip_xy", "final_tip_xy")
    pushes = [{k: r[k] for k in keys} | {"speed_mm_s": 10} for r in records]
    by_name = dataset.read_file(
        _write(
            tmp_path / "a.pushes.json",
            {"format": "evtjax-pushes/1", "object": "mit-tri3", "pushes": pushes},
        )
    )
    assert by_name.kind == "pushes" and by_name.spec.name == "mit-tri3"
    _same_pushes(mit.pushes, by_name.pushes, fields=(*dataset.RealPushes.__dataclass_fields__,))
    spec = mit.spec
    outline_mm = ((spec.outline - spec.dataset_origin) * 1e3).tolist()
    by_outline = dataset.read_file(
        _write(
            tmp_path / "b.pushes.json",
            {
                "format": "evtjax-pushes/1",
                "outline_mm": outline_mm,
                "thickness_mm": 12.7,
                "mass_g": 1132.6,
                "pushes": pushes,
            },
        )
    )
    _same_pushes(mit.pushes, by_outline.pushes)
    p = mit.pushes
    contact_form = [
        {
            "init_object_pose": r["init_object_pose"],
            "final_object_pose": r["final_object_pose"],
            "contact_mm": (np.asarray(p.contact[i], float) * 1e3).tolist(),
            "direction": np.asarray(p.direction[i], float).tolist(),
            "travel_mm": float(p.travel[i]) * 1e3,
            "speed_mm_s": 10,
        }
        for i, r in enumerate(records)
    ]
    by_contact = dataset.read_file(
        _write(
            tmp_path / "c.pushes.json",
            {"format": "evtjax-pushes/1", "object": "mit-tri3", "pushes": contact_form},
        )
    )
    _same_pushes(
        mit.pushes, by_contact.pushes, fields=("contact", "direction", "dtheta", "displacement")
    )
    np.testing.assert_allclose(
        np.asarray(by_contact.pushes.gap), dataset.TIP_RADIUS_M, atol=SAME_PUSH_TOL
    )


def test_push_file_trajectory_unwraps_the_rotation(tmp_path):
    """A push that turns 200 deg: the end poses alone say -160 deg, the trajectory says 200."""
    turn = math.radians(200)
    yaw = np.linspace(0, turn, 50)
    trajectory = [
        [0.01 * i, 0.0, 0.0, float((y + np.pi) % (2 * np.pi) - np.pi)] for i, y in enumerate(yaw)
    ]
    push = {
        "init_object_pose": [0.0, 0.0, 0.0],
        "final_object_pose": [0.0, 0.0, trajectory[-1][3]],
        "init_tip_xy": [0.0, -0.06],
        "final_tip_xy": [0.0, -0.01],
        "speed_mm_s": 20,
    }
    payload = {
        "format": "evtjax-pushes/1",
        "object": "mit-rect1",
        "pushes": [push, push | {"trajectory": trajectory}],
    }
    f = dataset.read_file(_write(tmp_path / "spin.pushes.json", payload))
    np.testing.assert_allclose(np.degrees(np.asarray(f.pushes.dtheta)), [-160.0, 200.0], atol=1e-3)
    np.testing.assert_allclose(np.asarray(f.pushes.speed), 0.02)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda p: p.pop("format"), "format"),
        (lambda p: p.update(outline_mm=[[0, 0], [1, 0], [0, 1]]), "object"),
        (lambda p: p.update(object="mit-rect9"), "object"),
        (lambda p: p["pushes"][0].pop("speed_mm_s"), "pushes[0].speed_mm_s"),
        (lambda p: p["pushes"][0].update(trajectory=[[0, 1, 2]]), "pushes[0].trajectory"),
        (lambda p: p["pushes"][0].pop("init_tip_xy"), "pushes[0].init_tip_xy"),
        (lambda p: p.update(colour="red"), "colour"),
    ],
)
def test_bad_push_files(tmp_path, edit, field):
    payload = {
        "format": "evtjax-pushes/1",
        "object": "mit-rect1",
        "pushes": [
            {
                "init_object_pose": [0.0, 0.0, 0.0],
                "final_object_pose": [0.0, 0.01, 0.1],
                "init_tip_xy": [0.0, -0.06],
                "final_tip_xy": [0.0, -0.01],
                "speed_mm_s": 10,
            }
        ],
    }
    edit(payload)
    path = _write(tmp_path / "bad.pushes.json", payload)
    with pytest.raises(EvtjaxError) as err:
        dataset.read_file(path)
    assert f"{path}: {field}:" in str(err.value)


# ---------------------------------------------------------------------------------------------
# The held-out comparison on tens of real pushes


@pytest.fixture(scope="module")
def small_files(tmp_path_factory) -> list[Path]:
    data_dir = _data_dir()
    out = tmp_path_factory.mktemp("small")
    return [_small_endpoint_file(data_dir, out, name) for name in (TRI3, RECT1)]


@pytest.fixture(scope="module")
def small_result(small_files) -> heldout.HeldOut:
    return heldout.heldout_metrics(small_files, seed=4, grid=TINY_GRID, resamples=200)


def test_fit_sees_only_the_training_pushes(small_files, small_result):
    """The fit of the report is the fit of the training part alone, and it is the searched
    setting with the smallest training NMSE, recomputed here from the simulation."""
    files = [dataset.read_file(p) for p in small_files]
    pushes = pushset.PushSet.non_corner(files)
    train_rows, test_rows = metrics.split(len(pushes), 0.5, np.random.default_rng(4))
    train = pushes.take(train_rows)
    report = small_result.report
    assert report["pushes"] == {"train": len(train_rows), "test": len(test_rows)}
    sim, _ = pushset.simulate(train, "pads", np.array(TINY_GRID.mu_p), 0.4, engine="quasistatic")
    scores = [float(np.mean(metrics.nmse(s, train.real()))) for s in sim]
    assert [r["train_overall_nmse"] for r in report["fit"]["searched"]] == pytest.approx(
        scores, abs=1e-4
    )
    fitted = fit.fit(train, TINY_GRID)
    assert report["fit"]["mu_p"] == pytest.approx(fitted.mu_p, abs=1e-4)
    assert report["fit"]["train_overall_nmse"] <= min(scores) + 1e-9


def test_report_scores_every_model_in_both_frames(small_result):
    report = small_result.report
    expected = {"predict the mean", "quasi-static, defaults", "quasi-static, fitted"}
    if learned.available():
        expected |= {
            "k nearest neighbours, k = 5",
            "Gaussian process",
            "hybrid: fitted quasi-static + GP on its residual",
        }
    for frame in metrics.FRAMES:
        table = report["nmse"][frame]
        assert set(table) == expected
        mean = table["predict the mean"]["overall"]["nmse"]
        assert 0.9 < mean < 1.5  # the training mean scored on the test pushes
        for row in table.values():
            lo, hi = row["overall"]["ci95"]
            assert lo <= row["overall"]["nmse"] <= hi
    # the simulator on real pushes beats the mean by far (the full set: 0.08-0.11)
    assert report["nmse"]["object"]["quasi-static, fitted"]["overall"]["nmse"] < 0.5
    if learned.available():
        for frame, c in report["comparison"].items():
            overall = {k: v["overall"]["nmse"] for k, v in report["nmse"][frame].items()}
            fitted, gp = overall["quasi-static, fitted"], overall[learned.GP]
            assert c["fitted_minus_gp"] == pytest.approx(fitted - gp, abs=1e-4)
            assert c["hybrid_below_both"] == (overall[learned.HYBRID] < min(fitted, gp))
    test = small_result.test
    prediction = small_result.predictions["quasi-static, fitted"]
    by_hand = metrics.nmse(prediction, test.real())
    assert report["nmse"]["object"]["quasi-static, fitted"]["dx"]["nmse"] == pytest.approx(
        by_hand[0]
    )


def test_vote_agreement_counts_per_object(small_result):
    """The per-object tally against the analysis module's vote over the same test pushes."""
    test = small_result.test
    mu_p = small_result.report["fit"]["mu_p"]
    total = 0
    for cones in small_result.report["vote"].values():
        for r in cones.values():
            assert r["agree"] <= r["decided"]
            if r["decided"]:
                assert r["ci95"][0] <= r["rate"] <= r["ci95"][1]
            total += r["decided"]
    decided = [
        bool(analysis.vote_file(test.files[f].pushes, mu_p).decided[i])
        for f, i in zip(test.file, test.index, strict=True)
    ]
    assert total == sum(decided)


def test_replay_metrics_command(small_files, tmp_path, capsys, monkeypatch):
    """`evtjax replay --metrics` on a constructed push file beside an MIT file: the JSON report
    and the figure (the fit's search cut to TINY_GRID: the wiring is under test here)."""
    data_dir = _data_dir()
    monkeypatch.setattr(fit, "FitGrid", lambda: TINY_GRID)
    keys = ("init_object_pose", "final_object_pose", "init_tip_xy", "final_tip_xy")
    pushes = [
        {k: r[k] for k in keys} | {"speed_mm_s": 10}
        for r in _records(data_dir, RECT1, SMALL_RECORDS)
    ]
    own = _write(
        tmp_path / "mine.pushes.json",
        {
            "format": "evtjax-pushes/1",
            "object": "mit-rect1",
            "surface": "plywood",
            "pushes": pushes,
        },
    )
    figure = tmp_path / "residuals.png"
    argv = [
        "replay",
        str(own),
        str(small_files[0]),
        "--metrics",
        "--seed",
        "2",
        "--json",
        "--plot",
        str(figure),
    ]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["seed"] == 2 and report["files"] == [str(own), str(small_files[0])]
    assert figure.stat().st_size > 10_000
    assert main(["replay", str(own), "--metrics", "--split", "1.5"]) == 2
    assert "held-out fraction" in capsys.readouterr().err


def test_without_scikit_learn_the_engines_are_scored_alone(small_files, monkeypatch):
    monkeypatch.setattr(learned, "available", lambda: False)
    result = heldout.heldout_metrics(small_files, seed=4, grid=TINY_GRID, resamples=50)
    assert not result.report["learned_baselines"] and result.report["comparison"] == {}
    assert set(result.report["nmse"]["object"]) == {
        "predict the mean",
        "quasi-static, defaults",
        "quasi-static, fitted",
    }
    assert "pip install 'evtjax[learn]'" in heldout.format_metrics(result.report)
