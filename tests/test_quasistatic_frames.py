"""The single-finger rollout's optional trajectory (`quasistatic.run_finger(..., n_frames=K)`):
K frames from the start pose to the outcome's final pose, the finger's travel at each, the
outcome itself unchanged by keeping them, and one compile per K whatever the push length."""

import numpy as np
import pytest

from evtjax import geometry
from evtjax.objects import get_object
from evtjax.sim import quasistatic
from evtjax.sim.compiled import TRACE_COUNTS
from evtjax.sim.config import PushConfig
from evtjax.sim.scene import SceneConfig, build_scene

SEED = 29
BATCH = 8  # pushes, padded to the engine's smallest batch (32 rows)
N_FRAMES = 12
DISTANCE = (10e-3, 25e-3)  # m of finger travel after contact, uniform
CONFIG = PushConfig()


def _pushes(name, seed):
    """BATCH pushes on the l-shape's outline (concave: corners and sliding), contacts uniform in
    arc length, directions within 60 deg of the inward normal, CoMs near the pads' mean."""
    scene = build_scene(get_object(name), SceneConfig())
    rng = np.random.default_rng([SEED, seed])
    outline = geometry.Outline(scene.outline)
    contact, normal, _ = outline.at(rng.uniform(0, outline.perimeter, BATCH))
    direction = geometry.rotate(normal, rng.uniform(-1.0, 1.0, BATCH))
    start = contact - scene.config.finger_radius * normal - CONFIG.gap * direction
    com = np.asarray(scene.pads).mean(0) + rng.uniform(-5e-3, 5e-3, (BATCH, 2))
    host = dict(com=com, mu_p=rng.uniform(0.1, 1.0, BATCH))
    travel = CONFIG.gap + rng.uniform(*DISTANCE, BATCH)
    return scene, host, start, direction, travel


@pytest.fixture(scope="module")
def runs():
    scene, host, start, direction, travel = _pushes("l-shape", 0)
    plain = quasistatic.run_finger(scene, host, start, direction, travel, CONFIG)
    before = TRACE_COUNTS["quasistatic_finger"]
    framed = quasistatic.run_finger(scene, host, start, direction, travel, CONFIG, N_FRAMES)
    traced = TRACE_COUNTS["quasistatic_finger"] - before
    return dict(travel=travel, plain=plain, framed=framed, traced=traced)


def test_frames_run_from_the_start_pose_to_the_final_pose(runs):
    framed, travel = runs["framed"], runs["travel"]
    poses, frame_travel = np.asarray(framed["poses"]), np.asarray(framed["travel"])
    assert poses.shape == (BATCH, N_FRAMES, 3) and frame_travel.shape == (BATCH, N_FRAMES)
    np.testing.assert_array_equal(poses[:, 0], 0.0)  # the canonical start pose
    np.testing.assert_array_equal(frame_travel[:, 0], 0.0)
    final = np.concatenate(
        [np.asarray(framed["displacement"]), np.asarray(framed["dtheta"])[:, None]], 1
    )
    np.testing.assert_array_equal(poses[:, -1], final)
    np.testing.assert_allclose(frame_travel[:, -1], travel, rtol=1e-6)
    assert np.all(np.diff(frame_travel, axis=1) >= 0)
    # The pushes turn the slider: the frames in between are not all the start or the end.
    assert np.any(np.abs(poses[:, 1:-1, 2] - poses[:, -1:, 2]) > 1e-3)


def test_keeping_frames_leaves_the_outcome_as_it_is(runs):
    plain, framed = runs["plain"], runs["framed"]
    assert set(framed) - set(plain) == {"poses", "travel"}
    for key, value in plain.items():
        np.testing.assert_array_equal(np.asarray(framed[key]), np.asarray(value), err_msg=key)


def test_frames_compile_once_per_count(runs):
    assert runs["traced"] <= 1
    scene, host, start, direction, travel = _pushes("rectangle", 1)  # another object and length
    before = TRACE_COUNTS["quasistatic_finger"]
    out = quasistatic.run_finger(scene, host, start, direction, 1.5 * travel, CONFIG, N_FRAMES)
    assert TRACE_COUNTS["quasistatic_finger"] == before
    assert np.asarray(out["poses"]).shape == (BATCH, N_FRAMES, 3)
