"""evtjax.replay: readers, frames, the vote tally and the update on real MIT pushes.

The dataset is read in place through EVTJAX_MIT_PUSH_DIR (.ci/run sets it); tests that need it
skip when it is absent. Synthetic files (written to tmp_path) test the readers' guards.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import shapely

from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.objects import get_object
from evtjax.replay import analysis, dataset, sim_to_real

RECORDING = "motion_surface=plywood_shape=hex_a=0_v=150_i=1.000_s=0.000_t=-0.349.json"
TRI3 = "real_push_endpoints_abs_tri3_v10.json"

# Frame test (issue 7): the tip starts within this of the outline plus the tip radius.
GAP_TOL_M = 1e-3
# tri3: the fraction of pushes within GAP_TOL_M measured here is 0.80 (the others start up to
# 2.8 mm further out: "init" is the first instant all streams have data, not the touch).
TRI3_MIN_FRACTION = 0.75
MEDIAN_GAP_TOL_M = 0.2e-3
# Our conversion against the kit's own tip_start_in_object_frame (rounded to 1 um in the file,
# float32 here).
KIT_TIP_TOL_M = 1e-5
# README sanity numbers of the sample recording, with tolerances from their printed precision.
SAMPLE_TIP_M = (0.03023, 0.05707)
SAMPLE_TIP_TOL_M = 0.05e-3
SAMPLE_DIRECTION_DEG, SAMPLE_ROTATION_DEG = -110.0, -33.8
ANGLE_TOL_DEG = 0.1
SAMPLE_TRANSLATION_M, TRANSLATION_TOL_M = 0.042, 0.5e-3
SAMPLE_SPEED_M_S, SPEED_TOL_M_S = 0.149, 2e-3
# Non-corner push angles lie on the file names' 20 deg grid to within this (measured 0.8 deg).
GRID_TOL_DEG = 1.5


def _data_dir() -> Path:
    value = os.environ.get("EVTJAX_MIT_PUSH_DIR")
    if not value:
        pytest.skip("EVTJAX_MIT_PUSH_DIR is not set (point it at ../shared/data/mit_push)")
    path = Path(value)
    if not (path / RECORDING).is_file():
        pytest.skip(f"EVTJAX_MIT_PUSH_DIR={path} does not hold the MIT push kit ({RECORDING})")
    return path


@pytest.fixture(scope="module")
def data_dir() -> Path:
    return _data_dir()


@pytest.fixture(scope="module")
def sample(data_dir) -> dataset.ReplayFile:
    return dataset.read_file(data_dir / RECORDING)


@pytest.fixture(scope="module")
def tri3(data_dir) -> dataset.ReplayFile:
    return dataset.read_file(data_dir / TRI3)


def _angle_deg(v) -> float:
    v = np.asarray(v, dtype=float)
    return math.degrees(math.atan2(v[1], v[0]))


# ---------------------------------------------------------------------------------------------
# The sample recording: README sanity numbers and frames


def test_sample_recording_matches_readme(sample):
    p = sample.pushes
    assert sample.n == 1 and sample.spec.name == "mit-hex"
    np.testing.assert_allclose(np.asarray(p.tip_start)[0], SAMPLE_TIP_M, atol=SAMPLE_TIP_TOL_M)
    assert abs(_angle_deg(p.direction[0]) - SAMPLE_DIRECTION_DEG) < ANGLE_TOL_DEG
    assert abs(math.degrees(float(p.dtheta[0])) - SAMPLE_ROTATION_DEG) < ANGLE_TOL_DEG
    assert abs(float(np.linalg.norm(p.displacement[0])) - SAMPLE_TRANSLATION_M) < TRANSLATION_TOL_M
    assert abs(float(p.speed[0]) - SAMPLE_SPEED_M_S) < SPEED_TOL_M_S
    assert sample.recording.repairs == {
        "out_of_order": 0,
        "duplicate_timestamps": 0,
        "yaw_glitches": 0,
    }


def test_sample_contact_is_the_corner_the_file_name_names(sample):
    """i=1, s=0, t=-0.349: the corner at vertex 1, pushed -20 deg off side 1's inward normal."""
    p = sample.pushes
    vertex = sample.spec.outline[
        np.argmin(np.linalg.norm(sample.spec.outline - [0.03025, 0.0524], axis=1))
    ]
    assert bool(p.corner[0])
    assert np.linalg.norm(np.asarray(p.contact[0]) - vertex) < dataset.CORNER_RADIUS_M
    side = sample.spec.outline[2] - sample.spec.outline[1]
    inward = np.array([-side[1], side[0]]) / np.linalg.norm(side)
    d = np.asarray(p.direction[0], dtype=float)
    angle = math.degrees(math.atan2(inward[0] * d[1] - inward[1] * d[0], np.dot(inward, d)))
    assert abs(angle - math.degrees(-0.349)) < 10 * ANGLE_TOL_DEG  # t is printed to 1 mrad


def test_sample_tip_starts_at_outline_plus_radius(sample):
    gap = float(sample.pushes.gap[0])
    tip = np.asarray(sample.pushes.tip_start[0], dtype=float)
    reference = shapely.Polygon(sample.spec.outline).exterior.distance(shapely.Point(tip))
    assert abs(gap - reference) < KIT_TIP_TOL_M
    assert abs(gap - dataset.TIP_RADIUS_M) < GAP_TOL_M


def test_sample_sense_over_time(sample):
    """EVT 2 on the real recording: the clockwise sense the whole push ends with is there from the
    first 2 mm after the touch and never reverses."""
    r = analysis.rotation_over_time(sample)
    assert r["final_sense"] == r["initial_sense"] == -1
    assert r["sense_stayed_same"] and r["samples_against_final"] == 0
    assert r["touch_travel_mm"] <= r["decided_from_travel_mm"]
    assert (
        r["decided_from_travel_mm"] <= r["touch_travel_mm"] + analysis.INITIAL_SENSE_TRAVEL_M * 1e3
    )
    assert [row["travel_mm"] for row in r["timeline"]] == list(range(len(r["timeline"])))
    print(
        f"sample: touch at {r['touch_travel_mm']} mm, decided from {r['decided_from_travel_mm']} mm"
    )


# ---------------------------------------------------------------------------------------------
# tri3 endpoints: the dataset origin is not the centroid


def _tri3_records(data_dir):
    records = json.loads((data_dir / TRI3).read_text())["records"]
    field = lambda k: np.array([r[k] for r in records], dtype=float)  # noqa: E731
    return records, field


def test_tri3_tip_starts_at_outline_plus_radius(tri3):
    gap = np.asarray(tri3.pushes.gap, dtype=float)
    within = np.abs(gap - dataset.TIP_RADIUS_M) < GAP_TOL_M
    median = float(np.median(gap))
    print(
        f"tri3: {within.mean():.3f} of {len(gap)} pushes within 1 mm; median gap {median * 1e3:.2f} mm"
    )
    assert within.mean() >= TRI3_MIN_FRACTION
    assert abs(median - dataset.TIP_RADIUS_M) < MEDIAN_GAP_TOL_M
    polygon = shapely.Polygon(tri3.spec.outline)
    tips = np.asarray(tri3.pushes.tip_start, dtype=float)
    reference = np.array([polygon.exterior.distance(shapely.Point(t)) for t in tips])
    np.testing.assert_allclose(np.abs(gap), reference, atol=KIT_TIP_TOL_M)


def test_tri3_needs_its_dataset_origin(tri3, data_dir):
    """With the centroid taken as the dataset origin the tips land 8 mm off: the offset matters."""
    records, field = _tri3_records(data_dir)
    wrong = dataclasses.replace(tri3.spec, dataset_origin=None)
    n = len(records)
    pushes = dataset.pushes_in_object_frame(
        wrong,
        field("init_object_pose"),
        field("final_object_pose"),
        field("init_tip_xy"),
        field("final_tip_xy"),
        np.zeros(n),
        np.zeros(n),
    )
    gap = np.asarray(pushes.gap, dtype=float)
    assert np.mean(np.abs(gap - dataset.TIP_RADIUS_M) < GAP_TOL_M) < 1 - TRI3_MIN_FRACTION
    assert np.linalg.norm(tri3.spec.dataset_origin - [0.0139, -0.0032]) < 0.2e-3  # README centroid


def test_tri3_agrees_with_kit_and_grid(tri3, data_dir):
    records, field = _tri3_records(data_dir)
    ours = np.asarray(tri3.pushes.tip_start, dtype=float) - tri3.spec.dataset_origin
    np.testing.assert_allclose(ours, field("tip_start_in_object_frame"), atol=KIT_TIP_TOL_M)
    corner = np.asarray(tri3.pushes.corner)
    angle = np.degrees(np.asarray(tri3.pushes.push_angle, dtype=float))
    off_grid = np.abs(angle - 20 * np.round(angle / 20))
    assert off_grid[~corner].max() < GRID_TOL_DEG
    # s = 0 and s = 1 (two corners per push side and angle): 3 sides x 2 x 9 = 54 corner pushes
    assert int(corner.sum()) == 54
    np.testing.assert_allclose(
        np.degrees(np.asarray(tri3.pushes.dtheta)), np.degrees(field("yaw_change_rad")), atol=0.01
    )


# ---------------------------------------------------------------------------------------------
# Frames and tallies on synthetic pushes (closed forms)


def test_frames_round_trip():
    spec = get_object("mit-tri3")
    rng = np.random.default_rng(7)
    pose = np.column_stack([rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20), rng.uniform(-4, 4, 20)])
    p_o = rng.uniform(-0.05, 0.05, (20, 2))
    in_dataset = p_o - spec.dataset_origin
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    world = pose[:, :2] + np.column_stack(
        [c * in_dataset[:, 0] - s * in_dataset[:, 1], s * in_dataset[:, 0] + c * in_dataset[:, 1]]
    )
    np.testing.assert_allclose(dataset.world_to_object(spec, pose, world), p_o, atol=1e-12)
    origin = dataset.object_origin_in_world(spec, pose)
    np.testing.assert_allclose(dataset.world_to_object(spec, pose, origin), 0.0, atol=1e-12)


def _synthetic_pushes(spec, contacts_o, directions_o, dtheta):
    """World records of pushes whose tip starts r outside `contacts_o` (on the bottom side of
    mit-rect1), at a rotated pose, so every conversion is exercised."""
    n = len(contacts_o)
    pose = np.tile([0.3, -0.1, 2.0], (n, 1))
    c, s = math.cos(2.0), math.sin(2.0)
    rot = np.array([[c, -s], [s, c]])
    tip_o = contacts_o + dataset.TIP_RADIUS_M * np.array([0.0, -1.0])
    to_world = lambda q: pose[:, :2] + (q - spec.dataset_origin) @ rot.T  # noqa: E731
    tip_start = to_world(tip_o)
    tip_end = to_world(tip_o + 0.05 * directions_o)
    final = pose + np.column_stack([np.zeros((n, 2)), dtheta])
    return dataset.pushes_in_object_frame(
        spec, pose, final, tip_start, tip_end, dtheta, np.full(n, 0.01)
    )


def test_vote_tally_closed_form():
    """Bottom side of rect1, inward normal +y. Along the normal at x = +20 mm the ray turns the
    centroid CCW (m = 20 mm); at 40 deg CCW off the normal with mu_p 0.25 the deciding ray is
    the cone edge at 14 deg: m = (0.02, -0.045) x (-sin 14, cos 14) > 0 as well."""
    spec = get_object("mit-rect1")
    y = float(spec.outline[:, 1].min())
    contacts = np.array([[0.02, y], [0.02, y], [0.02, y], [0.02, y], [-0.02, y], [0.0449, y]])
    up = np.array([0.0, 1.0])
    tilted = np.array([-math.sin(math.radians(40)), math.cos(math.radians(40))])
    directions = np.array([up, up, tilted, tilted, up, up])
    dtheta = np.radians([5.0, -5.0, 5.0, 0.5, -3.0, 4.0])
    pushes = _synthetic_pushes(spec, contacts, directions, dtheta)
    result = analysis.vote_file(pushes, mu_p=0.25)
    np.testing.assert_array_equal(result.predicted, [1, 1, 1, 1, -1, 1])
    np.testing.assert_allclose(result.arm[:2], 0.02, atol=1e-5)
    expected_arm = 0.02 * math.cos(math.atan(0.25)) + y * math.sin(math.atan(0.25))
    np.testing.assert_allclose(result.arm[2], expected_arm, atol=1e-5)
    assert result.counts() == {
        "inside_cone": {"decided": 3, "agree": 2, "corner_contacts": 1, "small_rotation": 0},
        "outside_cone": {"decided": 1, "agree": 1, "corner_contacts": 0, "small_rotation": 1},
    }


def test_update_keeps_closed_form():
    """Along the normal at x = +20 mm: CCW keeps the centroid (left of the band), CW does not;
    with no rotation (|dtheta| <= theta_PT) the push is undecided and cuts nothing, through the
    centroid or 20 mm beside it (evtjax.voting.observation_keeps_point). A push at x = +20 mm
    turned 40 deg counter-clockwise off the normal passes left of the centroid, so turning
    clockwise as R_p says is possible: +C_n, taking the push's own angle, keeps the centroid
    (a band about the normal alone would have cut it)."""
    spec = get_object("mit-rect1")
    y = float(spec.outline[:, 1].min())
    contacts = np.array([[0.02, y], [0.02, y], [0.0, y], [0.02, y], [0.02, y]])
    off = math.radians(40.0)
    directions = np.array([[0.0, 1.0]] * 4 + [[-math.sin(off), math.cos(off)]])
    dtheta = np.radians([5.0, -5.0, 0.2, 0.2, -5.0])
    pushes = _synthetic_pushes(spec, contacts, directions, dtheta)
    u = analysis.update_file(pushes, 2e-3, math.radians(3.0), math.radians(1.0))
    for variant in ("C_p", "C_n"):
        np.testing.assert_array_equal(u[variant], [True, False, True, True, True])
    assert u["along_normal"].tolist() == [True] * 4 + [False]
    assert u["translation"].tolist() == [False, False, True, True, False]


# ---------------------------------------------------------------------------------------------
# Readers: guards and errors


def _write(path: Path, payload) -> Path:
    path.write_text(json.dumps(payload))
    return path


def _recording_rows(n=200, dt=0.004, yaw0=3.0, spin=-2.0):
    """A synthetic rect1 recording: the tip pushes 40 mm at 0.1 m/s, the yaw turns from yaw0 at
    `spin` rad/s once it moves (crossing +-pi for the defaults), reported wrapped."""
    t = 1000.0 + dt * np.arange(n)
    moving = np.clip((t - t[0] - 0.1) / 0.4, 0.0, 1.0)
    tip = np.column_stack([t, 0.3 + 0.04 * moving, np.full(n, -0.1), np.zeros(n)])
    yaw = yaw0 + spin * 0.4 * moving
    wrapped = (yaw + np.pi) % (2 * np.pi) - np.pi
    obj = np.column_stack([t + 0.001, 0.35 + 0.02 * moving, np.full(n, -0.1), wrapped])
    force = np.column_stack([t + 0.002, np.where(moving > 0, -5.0, 0.0), np.zeros(n), np.zeros(n)])
    return tip, obj, force, float(yaw[-1] - yaw[0])


def test_recording_guards(tmp_path):
    tip, obj, force, truth = _recording_rows()
    obj_rows = obj.tolist()
    obj_rows[120][3] += 1.5  # a tracking glitch in yaw
    obj_rows.insert(60, list(obj_rows[60]))  # a duplicate timestamp
    tip_rows = tip.tolist()
    tip_rows[30], tip_rows[31] = tip_rows[31], tip_rows[30]  # out of order
    name = "motion_surface=abs_shape=rect1_a=0_v=100_i=0.000_s=0.500_t=0.000.json"
    path = _write(
        tmp_path / name,
        {"tip_pose": tip_rows, "object_pose": obj_rows, "ft_wrench": force.tolist()},
    )
    f = dataset.read_file(path)
    assert f.recording.repairs == {"out_of_order": 1, "duplicate_timestamps": 1, "yaw_glitches": 1}
    assert abs(float(f.pushes.dtheta[0]) - truth) < 1e-4
    assert np.all(np.diff(f.recording.t) > 0)


def _endpoint_payload(shape="rect1"):
    record = {
        "init_object_pose": [0.3, -0.1, 0.2],
        "final_object_pose": [0.31, -0.08, 0.1],
        "init_tip_xy": [0.3, -0.16],
        "final_tip_xy": [0.3, -0.11],
    }
    return {"shape": shape, "push_speed_mm_per_s": 10, "records": [record, dict(record)]}


@pytest.mark.parametrize(
    ("name", "edit", "field"),
    [
        ("real_push_endpoints_abs_rect9_v10.json", None, "file name: shape"),
        ("pushes.json", None, "file name"),
        (
            "real_push_endpoints_abs_rect1_v10.json",
            lambda p: p["records"][1].pop("init_tip_xy"),
            "records[1].init_tip_xy",
        ),
        (
            "real_push_endpoints_abs_rect1_v10.json",
            lambda p: p["records"][0].update(final_object_pose=[1.0, 2.0]),
            "records[0].final_object_pose",
        ),
        ("real_push_endpoints_abs_rect1_v10.json", lambda p: p.update(shape="hex"), "shape"),
        ("real_push_endpoints_abs_rect1_v10.json", lambda p: p.pop("records"), "records"),
    ],
)
def test_bad_endpoint_files(tmp_path, name, edit, field):
    payload = _endpoint_payload()
    if edit is not None:
        edit(payload)
    path = _write(tmp_path / name, payload)
    with pytest.raises(EvtjaxError) as err:
        dataset.read_file(path)
    assert str(path) in str(err.value) and f": {field}: expected" in str(err.value)


def test_bad_recordings(tmp_path):
    tip, obj, force, _ = _recording_rows()
    name = "motion_surface=abs_shape=rect1_a=0_v=100_i=0.000_s=0.500_t=0.000.json"
    path = _write(tmp_path / name, {"tip_pose": tip.tolist(), "object_pose": obj.tolist()})
    with pytest.raises(EvtjaxError, match=r"ft_wrench: expected .*key missing"):
        dataset.read_file(path)
    _write(
        path,
        {"tip_pose": tip[:, :3].tolist(), "object_pose": obj.tolist(), "ft_wrench": force.tolist()},
    )
    with pytest.raises(EvtjaxError, match=r"tip_pose: expected an array of shape \(R, 4\)"):
        dataset.read_file(path)


# ---------------------------------------------------------------------------------------------
# Command line


def test_cli_json(data_dir, capsys):
    code = main(
        ["replay", str(data_dir / RECORDING), str(data_dir / TRI3), "--sim-sample", "0", "--json"]
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    keys = {"decided", "agree", "corner_contacts", "small_rotation"}
    assert set(report["vote"]) == {"inside_cone", "outside_cone"}
    total = 0
    for f in report["files"].values():
        assert set(f["vote"]) == {"inside_cone", "outside_cone"}
        assert all(set(f["vote"][c]) == keys for c in f["vote"])
        assert (
            sum(sum(f["vote"][c][k] for k in keys - {"agree"}) for c in f["vote"]) == f["n_pushes"]
        )
        total += f["n_pushes"]
    assert total == 1 + 297
    for cone in ("inside_cone", "outside_cone"):
        assert report["vote"][cone] == {
            k: sum(f["vote"][cone][k] for f in report["files"].values()) for k in keys
        }
    n_disagree = sum(c["decided"] - c["agree"] for c in report["vote"].values())
    assert len(report["disagreements"]) == n_disagree
    # Every disagreement carries its cause; corner and small ones are tallied, not listed.
    causes = report["disagreement_causes"]
    assert sum(d["cause"] == name for d in report["disagreements"] for name in causes) == n_disagree
    listed = sum(causes[k] for k in ("moment_arm_under_1mm", "outside_cone", "unexplained"))
    assert listed == n_disagree
    assert set(report["recording"]) == {str(data_dir / RECORDING)}
    assert report["update"]["C_p"]["along_normal"]["n"] > 0


def test_cli_rejects_bad_values(data_dir, capsys):
    assert main(["replay", str(data_dir / TRI3), "--mu-p", "-1", "--sim-sample", "0"]) == 2
    assert "mu_p" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# Sim-to-real on a handful of pushes


def test_sim_sample_skips_corners_and_is_seeded(tri3):
    a = sim_to_real.sim_sample(tri3, 5, np.random.default_rng(3))
    b = sim_to_real.sim_sample(tri3, 5, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert len(set(a.tolist())) == 5 and not np.asarray(tri3.pushes.corner)[a].any()


def test_simulate_real_two_pushes(tri3):
    """Two tri3 pushes, one pressure model, one friction pair: the simulation runs, nothing
    breaks, and the real side of the comparison is the file's."""
    index = sim_to_real.sim_sample(tri3, 2, np.random.default_rng(0))
    sim = sim_to_real.simulate_real(tri3, index, "pads", mu_p=(0.25,), mu_g=(0.3,), engine="mujoco")
    assert sim["dtheta"].shape == (1, 2) and sim["displacement"].shape == (1, 2, 2)
    assert np.all(np.isfinite(sim["dtheta"])) and not sim["broken"].any()
    np.testing.assert_allclose(sim["dtheta_real"], np.asarray(tri3.pushes.dtheta)[index])
    # the object moved: a 50 mm push displaces it by more than a millimetre
    assert np.all(np.linalg.norm(sim["displacement"][0], axis=1) > 1e-3)


def test_every_disagreement_with_the_vote_gets_its_cause():
    """VoteResult.causes on constructed pushes, one per cause in the order checked (a corner
    contact that also turned little is a corner contact)."""
    from evtjax.replay.analysis import VoteResult

    n = 7
    result = VoteResult(
        predicted=np.array([1, 1, 1, 1, 1, 1, 1]),
        observed=np.array([-1, -1, -1, -1, -1, 1, 0]),
        arm=np.array([5e-3, 5e-3, 5e-3, 0.5e-3, 5e-3, 5e-3, 5e-3]),
        inside_cone=np.array([True, True, True, True, False, True, True]),
        corner=np.array([True, False, False, False, False, False, False]),
        small=np.array([True, True, False, False, False, False, True]),
    )
    assert len(result.causes()) == n
    assert list(result.causes()) == [
        "corner_contact",
        "small_rotation",
        "unexplained",
        "moment_arm_under_1mm",
        "outside_cone",
        "",  # agrees
        "",  # no rotation at all
    ]
