"""Why a ZMTEP push that the theory promised would translate did not (issue 14): every cause of
experiments.zmtep.failure_causes is assigned on hand-built failures in its order, the jaw's
finger tracks measure slide and lost contact on closed-form motions, a tiny study on the
quasi-static engine fills the columns, `evtjax push --jaw-contact-mm` reruns one of its pushes
exactly (that engine is deterministic), and the report shows the table and the commands."""

import json

import numpy as np
import pytest

from evtjax.cli import main
from evtjax.experiments.zmtep import ZMTEP_CAUSES, failure_causes
from evtjax.report import zmtep_why_lines
from evtjax.sim.config import OutcomeThresholds
from evtjax.sim.outcome import jaw_finger_tracks
from evtjax.study.store import read_results

THRESHOLD_DEG = 2.0
# The columns of a push that translated as the quasi-static rerun did: nothing departed.
CLEAN = dict(
    broken=False,
    touched=True,
    touch_asynchrony_mm=0.2,
    qs_touch_asynchrony_mm=0.5,
    contact_lost=False,
    qs_contact_lost=False,
    slid_mm=0.6,
    qs_slid_mm=0.0,
    qs_rotation_deg=0.0,
)
# One failure per cause: the change from CLEAN that makes it that cause and no earlier one.
CASES = {
    "broken": dict(broken=True, touched=False, qs_rotation_deg=5.0),
    "finger_missed": dict(touched=False, touch_asynchrony_mm=np.nan, slid_mm=3.0),
    "asynchrony_beyond": dict(touch_asynchrony_mm=-1.6, qs_touch_asynchrony_mm=-1.5),
    "jaw_bounce": dict(touch_asynchrony_mm=0.9, qs_touch_asynchrony_mm=-0.5, slid_mm=3.0),
    "contact_lost": dict(contact_lost=True, slid_mm=3.0),
    "finger_slip": dict(slid_mm=-2.5, qs_slid_mm=0.4),
    "physics_unnamed": dict(),
    "unexplained": dict(qs_rotation_deg=2.5, slid_mm=3.0, contact_lost=True),
}


def _columns(rows: list[dict]) -> dict:
    return {k: np.array([{**CLEAN, **row}[k] for row in rows]) for k in CLEAN}


def test_every_cause_is_assigned_in_order():
    assert tuple(CASES) == ZMTEP_CAUSES
    rows = [*CASES.values(), CASES["finger_slip"]]
    failed = np.array([True] * len(CASES) + [False])  # the last translated: no cause
    cause = failure_causes(_columns(rows), failed, THRESHOLD_DEG)
    assert cause.tolist() == [*ZMTEP_CAUSES, ""]
    # The quasi-static rerun's own slide is no departure; a rotating rerun is never physics.
    slid_both = _columns([dict(slid_mm=2.0, qs_slid_mm=1.5)])
    assert failure_causes(slid_both, np.array([True]), THRESHOLD_DEG)[0] == "physics_unnamed"


def test_finger_tracks_measure_slide_and_lost_contact():
    """A 100 mm square at rest, one finger sliding 30 mm along its bottom edge, the other
    pressing the left edge and then leaving it for 20 mm: closed-form answers."""
    outline = np.array([[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]])
    k, r = 61, 0.005
    travel = np.linspace(0.0, 0.03, k)[None]  # (1, K) m along +x
    poses = np.zeros((1, k, 3))
    start = np.array([[-0.01, -0.05 - r]])  # finger 0's centre touching the bottom edge
    direction = np.array([[1.0, 0.0]])
    # Finger 1 on the left edge at t = 0; the jaw moving +x keeps it pressed only if the object
    # moved with it, so the object stays put for a while, then jumps to follow.
    offsets = np.array([[[0.0, 0.0], [-0.04 - r, 0.06]]])
    poses[0, :, 0] = np.where(travel[0] < 0.005, travel[0], np.maximum(0.0, travel[0] - 0.025))
    th = OutcomeThresholds()
    out = jaw_finger_tracks(outline, poses, travel, start, direction, offsets, radius=r, th=th)
    sliding = 0.03 - np.max(poses[0, :, 0])  # the finger's travel relative to the object
    assert out["slid"][0, 0] == pytest.approx(sliding, abs=1e-9)
    assert not out["contact_lost"][0, 0]
    assert out["contact_lost"][0, 1]


STUDY = """# tiny friction_condition on the quasi-static engine
name = "fc_causes"
experiment = "friction_condition"
objects = ["rectangle"]
trials = 6
chunk_size = 6
seed = 3
[physics]
engine = "quasistatic"
distance_mm = 40.0
[planner]
max_stroke_mm = 200.0
"""


def test_quasistatic_study_fills_the_columns_and_push_reruns_a_push(tmp_path, capsys):
    from evtjax.report import jaw_push_command as _jaw_push_command

    path = tmp_path / "fc.toml"
    path.write_text(STUDY)
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    r = {k: np.asarray(v) for k, v in read_results(out).items()}
    planned = r["planned"].astype(bool)
    assert planned.any()
    assert set(r["cause"]) <= {"", *ZMTEP_CAUSES}
    # On the quasi-static engine the rerun is the run itself.
    np.testing.assert_array_equal(r["qs_rotation_deg"][planned], r["rotation_deg"][planned])
    failed = planned & r["eq5_holds"] & ~r["translated"]
    assert ((r["cause"] != "") == failed).all()
    assert set(r["cause"][failed]) <= {
        "broken",
        "finger_missed",
        "asynchrony_beyond",
        "unexplained",
    }
    i = int(np.flatnonzero(planned)[0])
    command = _jaw_push_command(r, i)
    assert command.startswith("evtjax push --object rectangle") and "--jaw-contact-mm=" in command
    capsys.readouterr()
    assert main([*command.split()[1:], "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert abs(row["dtheta_deg"]) == pytest.approx(r["rotation_deg"][i], abs=2e-3)
    assert row["touched"] == [True, True]
    assert "Why it failed" in (out / "report.md").read_text()


def test_report_shows_the_cause_table_and_the_unexplained_commands():
    cause = np.array(["finger_slip", "", "physics_unnamed", "finger_slip", "unexplained", ""])
    r = {"cause": cause, "object": np.array(["hexagon"] * len(cause))}
    lines = zmtep_why_lines(r, "failed push", lambda i: f"evtjax push --object x # {i}")
    text = "\n".join(lines)
    assert "## Why it failed (each failed push, by cause)" in text
    assert "| finger_slip | 2/4 = 50.00% (95% CI" in text
    assert "| broken | 0/4 = 0.00% (95% CI 0.00–60.24%) |" in text
    assert "Unexplained (physics_unnamed or unexplained): 2/4" in text
    assert "Unexplained failures (2; up to 20 listed):" in text
    assert "- `evtjax push --object x # 2`" in text and "- `evtjax push --object x # 4`" in text
    none = zmtep_why_lines({"cause": np.array(["", ""])}, "failed push", str)
    assert "No such failure." in none
