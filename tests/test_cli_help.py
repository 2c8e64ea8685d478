"""What the commands' --help and plain-text output tell a newcomer: defaults, what a column
means, what to do after an error. No simulation runs here (the work is stood in for)."""

from __future__ import annotations

import types

import pytest

from evtjax.cli import main


def help_text(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


def test_estimate_help_shows_every_default_and_the_default_true_com(capsys):
    text = " ".join(help_text(["estimate"], capsys).split())
    for flag, default in (
        ("--mu-p", "0.4"),
        ("--mu-g", "0.4"),
        ("--d-e-mm", "2"),
        ("--theta-e-deg", "3"),
        ("--pushes", "8"),
        ("--seed", "0"),
        ("--pressure", "pads"),
        ("--speed-mm-s", "50"),
        ("--px-per-mm", "2"),
        ("--method", "evt"),
    ):
        after = text.split(f"{flag} ", 2)[-1]  # the option's own line, after the usage
        assert f"(default {default})" in after.split("  --")[0], flag
    assert "(0.4) (default" not in text  # a bare default is not said twice
    assert "true CoM is that of blocks A" in text
    assert ".svg or .pdf" in text


def test_calibrate_help_names_its_arguments_without_doubled_percent(capsys):
    text = " ".join(help_text(["calibrate"], capsys).split())
    assert "95%%" not in text and "95% Clopper" in text
    assert "RUN_DIR finished `evtjax run` directories" in text
    assert "--out CALIB.json the calibration file to write" in text


def test_train_pushnet_help_is_its_own(capsys):
    train = help_text(["train"], capsys)
    pushnet = help_text(["train", "pushnet"], capsys)
    assert train != pushnet
    assert "--steps" in pushnet and "(default 1500)" in pushnet and "--out DIR" in pushnet
    assert "--steps" not in train and "pushnet" in train
    assert main(["train", "--out", "x"]) == 2  # still refused without the model
    assert "model" in capsys.readouterr().err


def test_objects_says_size_is_the_diagonal(capsys):
    assert main(["objects"]) == 0
    out = capsys.readouterr().out
    assert "size mm" in out and "diagonal" in out


def test_replay_sim_sample_error_says_how_to_skip(tmp_path, monkeypatch, capsys):
    import evtjax.replay.report as replay_report
    import evtjax.replay.sim_to_real as sim_to_real
    from evtjax.errors import input_error

    def no_sample(*args, **kwargs):
        raise input_error("replay", "sim_sample", "at least one file with a non-corner push")

    monkeypatch.setattr(replay_report, "replay_report", lambda *a, **k: {})
    monkeypatch.setattr(sim_to_real, "sim_to_real_report", no_sample)
    recording = tmp_path / "recording.json"
    recording.write_text("{}")
    assert main(["replay", str(recording)]) == 2
    err = capsys.readouterr().err
    assert "sim_sample: expected at least one file with a non-corner push" in err
    assert "`--sim-sample 0`" in err


def test_replay_report_keeps_whole_file_names():
    from evtjax.replay.report import format_report

    name = "motion_surface=plywood_shape=hex_a=0_v=150_i=1.000_s=0.000_t=-0.349.json"
    empty = {"decided": 0, "agree": 0, "corner_contacts": 0, "small_rotation": 0}
    rate = {"n": 0}
    report = {
        "parameters": {
            "mu_p": 0.25,
            "alpha_deg": 14.04,
            "corner_radius_mm": 3.0,
            "d_e_mm": 2.0,
            "theta_e_deg": 3.0,
            "delta_deg": 1.0,
            "theta_pt_deg": 1.0,
        },
        "vote": {"inside_cone": empty, "outside_cone": empty},
        "files": {},
        "disagreements": [
            {
                "file": f"/data/{name}",
                "index": 3,
                "inside_cone": True,
                "push_angle_deg": 1.0,
                "dtheta_deg": 2.0,
                "predicted": 1,
                "observed": -1,
                "moment_arm_mm": 0.2,
                "cause": "unexplained",
            }
        ],
        "disagreement_causes": {"unexplained": 1},
        "update": {v: {"along_normal": rate, "all": rate} for v in ("C_p", "C_n")},
        "update_failures_along_normal": [],
        "recording": {},
    }
    assert f"  {name}    3 in " in format_report(report)


def _summary(contained):
    push = {
        "contact_mm": [60.0, 25.0],
        "direction_deg": 180.0,
        "dtheta_deg": 1.5,
        "area_mm2": None if contained is None else 900.0,
        "error_mm": 3.0,
        "contained": contained,
    }
    return {
        "true_com_mm": [1.2, 0.0],
        "pushes": [push],
        "estimate_mm": [4.0, 2.6],
        "error_mm": 3.8,
        "contained": contained,
    }


@pytest.mark.parametrize(
    ("method", "contained", "said"),
    [
        ("qp-uniform", None, "qp-uniform keeps no CoM region (a point estimate only)"),
        ("evt", True, "true CoM in the region: yes"),
        ("evt", False, "true CoM in the region: no"),
    ],
)
def test_estimate_says_what_contained_means(method, contained, said, monkeypatch, capsys):
    from evtjax import pipeline

    result = types.SimpleNamespace(summary=lambda: _summary(contained))
    monkeypatch.setattr(pipeline, "run_estimate", lambda trial, settings: result)
    argv = ["estimate", "--object", "rectangle", "--method", method, "--engine", "mvt"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert said in out and "None" not in out
