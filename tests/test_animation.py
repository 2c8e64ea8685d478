"""Animations of pushes: the trajectory push(n_frames=K) keeps on native MuJoCo (its first and
last instants against the start state and the outcome, the finger on its commanded line), the
outcome and compiles unchanged by it, the GIF's frames (read back with PIL), the first contact
against a rectangle's closed-form edge, the commands' --animate (a bad path refused in one line
before any simulation, the same --json beside an animation) and the estimate's and
translation's replays against what the commands reported."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from evtjax import animation, geometry, pipeline
from evtjax.cli import main
from evtjax.objects import get_object
from evtjax.sim.compiled import TRACE_COUNTS
from evtjax.sim.config import PushConfig
from evtjax.sim.push import finger_pushes, make_params, push, push_jaw, snap_to_outline
from evtjax.sim.scene import SceneConfig, build_scene
from evtjax.types import JawPush

DISTANCE = 10e-3  # m: short pushes keep the rollouts quick
FRAMES = 9
POSE_TOL = 1e-6  # m and rad: the trajectory (float64 qpos) against the float32 reduction
LINE_TOL = 0.1e-3  # m, the finger's distance from its commanded line (test_sim_push's bound)
REPLAY_TOL_DEG = 0.05  # the estimate's pushes simulated again (float32 contacts snapped again)


@pytest.fixture(scope="module")
def rectangle():
    spec = get_object("rectangle")
    scene = build_scene(spec, SceneConfig())
    contacts = np.array([snap_to_outline(scene, c)[0] for c in ([0.06, 0.01], [0.0, -0.04])])
    directions = np.array([[-1.0, 0.0], [0.2, 1.0]])
    pushes = finger_pushes(contacts, directions, distance=DISTANCE)
    params = make_params(spec, 2)
    plain = push(scene, params, pushes, engine="mujoco")
    traces = dict(TRACE_COUNTS)
    kept = push(scene, params, pushes, engine="mujoco", n_frames=FRAMES)
    return scene, pushes, plain, kept, traces


def test_trajectory_starts_at_the_start_and_ends_at_the_outcome(rectangle):
    scene, pushes, plain, kept, _ = rectangle
    poses, fingers, times = (np.asarray(x) for x in (kept.poses, kept.fingers, kept.times))
    assert poses.shape == (2, FRAMES, 3) and fingers.shape == (2, FRAMES, 2)
    np.testing.assert_array_equal(poses[:, 0], 0.0)  # the canonical pose
    final = np.column_stack([np.asarray(plain.displacement), np.asarray(plain.dtheta)])
    np.testing.assert_allclose(poses[:, -1], final, atol=POSE_TOL)
    # The finger starts the gap before touching, its centre a radius off the outline.
    b = geometry.Outline(scene.outline)
    p, n, _ = b.at(b.project(np.asarray(pushes.contact))[0])
    d = np.asarray(pushes.direction)
    start = p - scene.config.finger_radius * n - PushConfig().gap * d
    np.testing.assert_allclose(fingers[:, 0], start, atol=1e-12)
    assert times[0, 0] == 0.0 and np.all(np.diff(times, axis=1) > 0)


def test_finger_frames_lie_on_the_commanded_line(rectangle):
    _, pushes, _, kept, _ = rectangle
    rel = np.asarray(kept.fingers) - np.asarray(kept.fingers)[:, :1]
    d = np.asarray(pushes.direction)[:, None, :]
    off_line = np.abs(geometry.cross(rel, d))
    assert off_line.max() < LINE_TOL
    along = np.sum(rel * d, axis=-1)
    assert np.all(np.diff(along, axis=1) > -1e-6)  # it never backs up
    # At rest it stands where it was sent: the gap and the push's distance along its line.
    np.testing.assert_allclose(along[:, -1], PushConfig().gap + DISTANCE, atol=LINE_TOL)


def test_no_frames_leaves_the_outcome_and_the_compiles_alone(rectangle):
    _, _, plain, kept, traces = rectangle
    assert plain.poses is None and plain.fingers is None and plain.times is None
    for name in plain.__dataclass_fields__:
        if getattr(plain, name) is not None:
            np.testing.assert_array_equal(np.asarray(getattr(plain, name)), getattr(kept, name))
    assert dict(TRACE_COUNTS) == traces  # the trajectory is read on the host: no new trace


def test_jaw_fingers_follow_its_line():
    spec = get_object("rectangle")
    scene = build_scene(spec, SceneConfig(pusher="jaw", max_stroke=0.5))
    pushes = JawPush(
        contacts=np.array([[[-0.06, 0.01], [-0.06, -0.01]]]),
        direction=np.array([[1.0, 0.0]]),
        distance=np.array([DISTANCE]),
        asynchrony=np.array([0.0]),
        pose=np.zeros((1, 3)),
    )
    out = push_jaw(scene, make_params(spec, 1), pushes, engine="mujoco", n_frames=FRAMES)
    fingers, travel = np.asarray(out.fingers[0]), np.asarray(out.travel[0], dtype=float)
    assert fingers.shape == (FRAMES, 2, 2)
    start = fingers[0] - travel[0] * np.array([1.0, 0.0])
    expected = start[None] + travel[:, None, None] * np.array([1.0, 0.0])
    np.testing.assert_allclose(fingers, expected, atol=1e-5)  # travel is float32
    np.testing.assert_allclose(fingers[0, 1] - fingers[0, 0], [0.0, -0.02], atol=1e-9)
    assert np.all(np.diff(np.asarray(out.times[0])) > 0)


def _sliding_clip(k: int, label: str, turn: float = 0.05, **after) -> animation.Clip:
    """A finger moving along -x onto a rectangle's right edge (x = 60 mm) at y = 10 mm, the
    object sliding along -x and turning by `turn` rad: no simulation."""
    s = np.linspace(0.0, 1.0, k)
    fingers = np.column_stack([0.08 - 0.03 * s, np.full(k, 0.01)])
    poses = np.column_stack([-0.01 * s, 0.0 * s, turn * s])
    return animation.make_clip(poses, fingers, 0.5 * s, np.array([-1.0, 0.0]), label, **after)


def _stage():
    spec = get_object("rectangle")
    return animation.Stage(spec, np.zeros(2), 5e-3, 0.4, "mujoco")


def test_first_contact_is_where_the_finger_reaches_the_edge():
    tol = 2e-4
    clip = _sliding_clip(41, "push", turn=0.0)
    ((k, point, normal),) = animation.first_contacts(_stage(), clip, tol=tol)
    # Closed form: in O the finger's centre is at x = 80 - 20 s mm, its surface 5 mm nearer,
    # the edge at x = 60 mm: within tol from s = (15 - tol) / 20, instant k = 40 s.
    assert k == math.ceil(40 * (15e-3 - tol) / 20e-3)
    np.testing.assert_allclose(point, [0.06, 0.01], atol=1e-12)
    np.testing.assert_allclose(normal, [-1.0, 0.0], atol=1e-12)


def test_gif_has_one_frame_per_instant_and_one_held_per_region(tmp_path):
    region = np.array([[-0.02, -0.02], [0.02, -0.02], [0.02, 0.02], [-0.02, 0.02]])
    clips = [
        _sliding_clip(7, "push 1 of 2", regions=(region, region * 0.5)),
        _sliding_clip(5, "push 2 of 2", estimates=(None, np.array([0.001, 0.0]))),
    ]
    path = animation.write_animation(tmp_path / "two.gif", _stage(), clips)
    with Image.open(path) as im:
        assert im.n_frames == 7 + 1 + 5 + 1
        assert im.size == tuple(int(v * animation.DPI) for v in animation.FIGSIZE)


BAD_PATHS = [
    ("missing/x.gif", "no such folder"),
    ("x.png", "expected a .gif (or .mp4) file name"),
    (".", "expected a .gif (or .mp4) file name"),
]
# Each in a fresh interpreter: the refusal comes before JAX, MuJoCo or matplotlib is imported.
PROBE = """
import contextlib, io, json, sys
from evtjax.cli import main
err = io.StringIO()
with contextlib.redirect_stderr(err):
    rc = main(json.loads(sys.argv[1]))
heavy = sorted({m.split('.')[0] for m in sys.modules} & {"jax", "mujoco", "matplotlib"})
print(json.dumps({"rc": rc, "stderr": err.getvalue(), "heavy": heavy}))
"""


@pytest.mark.parametrize("command", ["push", "estimate", "translate"])
def test_bad_animation_paths_are_refused_before_any_work(tmp_path, command):
    argv = {
        "push": ["push", "--object", "rectangle", "--contact-mm", "60,10"],
        "estimate": ["estimate", "--object", "rectangle"],
        "translate": ["translate", "--object", "rectangle", "--target-mm", "30,0"],
    }[command]
    for path, message in BAD_PATHS[: 3 if command == "push" else 1]:
        done = subprocess.run(
            [sys.executable, "-c", PROBE, json.dumps([*argv, "--animate", path])],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            timeout=120,
        )
        got = json.loads(done.stdout.strip().splitlines()[-1])
        assert got["rc"] == 2 and message in got["stderr"], got
        assert got["stderr"].count("\n") == 1 and got["heavy"] == [], got


def test_a_push_source_that_simulates_nothing_is_refused(tmp_path, capsys):
    gif = tmp_path / "x.gif"
    assert (
        main(["estimate", "--object", "rectangle", "--engine", "mvt", "--animate", str(gif)]) == 2
    )
    assert animation.NO_SIMULATION.format("mvt") in capsys.readouterr().err
    assert not gif.exists()


def test_quasistatic_trajectory_starts_at_the_start_and_ends_at_the_outcome():
    spec = get_object("rectangle")
    scene = build_scene(spec, SceneConfig())
    contact, _ = snap_to_outline(scene, [0.06, 0.01])
    pushes = finger_pushes(contact[None], [[-1.0, 0.0]], distance=DISTANCE)
    out = push(scene, make_params(spec, 1), pushes, engine="quasistatic", n_frames=FRAMES)
    poses, fingers = np.asarray(out.poses[0], dtype=float), np.asarray(out.fingers[0])
    np.testing.assert_allclose(poses[0], 0.0, atol=1e-9)
    end = [*np.asarray(out.displacement[0]), float(out.dtheta[0])]
    np.testing.assert_allclose(poses[-1], end, atol=POSE_TOL)
    # The quasi-static finger follows its line exactly, from the gap before the touch.
    start = contact + (scene.config.finger_radius + PushConfig().gap) * np.array([1.0, 0.0])
    np.testing.assert_allclose(fingers[0], start, atol=1e-9)
    np.testing.assert_allclose(fingers[:, 1], contact[1], atol=1e-9)
    times = np.asarray(out.times[0])
    assert times[0] == 0.0 and np.all(np.diff(times) > 0)


def test_push_animate_writes_frames_and_keeps_the_json(tmp_path, capsys):
    argv = ["push", "--object", "rectangle", "--contact-mm", "60,10", "--direction-deg", "180"]
    argv += ["--distance-mm", "10", "--engine", "mujoco", "--json"]
    assert main(argv) == 0
    plain = capsys.readouterr().out
    gif = tmp_path / "push.gif"
    assert main([*argv, "--animate", str(gif), "--animate-frames", "12"]) == 0
    out = capsys.readouterr()
    assert out.out == plain and f"wrote {gif}" in out.err
    with Image.open(gif) as im:
        assert im.n_frames == 12


def test_estimate_replay_turns_as_the_estimate_reported():
    trial = pipeline.Trial("rectangle", engine="mujoco")
    result = pipeline.run_estimate(trial, pipeline.EstimateSettings(pushes=2))
    stage, clips = animation.estimate_clips(trial, result, n_frames=12)
    reported = [p["dtheta_deg"] for p in result.summary()["pushes"]]
    replayed = [math.degrees(c.poses[-1, 2] - c.poses[0, 2]) for c in clips]
    np.testing.assert_allclose(replayed, reported, atol=REPLAY_TOL_DEG)
    assert all(c.held and c.regions[1] is not None for c in clips)
    np.testing.assert_array_equal(stage.com, result.com)


def test_translation_replay_ends_where_the_translation_did():
    trial = pipeline.Trial("rectangle", engine="mvt")  # the MVT estimates; MuJoCo executes
    translation = pipeline.TranslateSettings(target=(0.03, 0.0), estimates=1)
    done = pipeline.run_translate(trial, pipeline.EstimateSettings(method=None), translation)
    stage, clips = animation.translation_clips(trial, translation, done, n_frames=12)
    assert len(clips) == done.summary["n_pushes"]
    x, y, theta = done.summary["final_pose_mm_deg"]
    end = clips[-1].poses[-1]
    np.testing.assert_allclose(end[:2] * 1e3, [x, y], atol=1e-3)  # the summary's 1 um
    assert abs(math.degrees(end[2]) - theta) < 1e-3
    np.testing.assert_allclose(stage.target, [0.03, 0.0])
