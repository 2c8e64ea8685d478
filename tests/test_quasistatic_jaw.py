"""The quasi-static engine's two-finger jaw and its use in studies: a symmetric push translates,
the translation mode holds exactly where an independent linear program finds contact forces in
both friction cones that carry the translation's friction wrench, the rollout reports the jaw
outcome like MuJoCo's, and a study runs on the engine."""

import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linprog

from evtjax.cli import main
from evtjax.objects import get_object
from evtjax.sim import quasistatic
from evtjax.sim.compiled import TRACE_COUNTS
from evtjax.sim.config import OutcomeThresholds, PushConfig, QuasistaticConfig
from evtjax.sim.push import make_params, push_jaw
from evtjax.sim.scene import SceneConfig, build_scene
from evtjax.types import JawPush
from evtjax.zmtep.planner import TranslateConfig

# Random two-contact cases for the force-feasibility check, and the margin (relative to the LP's
# slack) inside which the two answers may legitimately differ (float32 against float64).
N_CASES = 400
LP_MARGIN = 1e-3


def _rectangle_slider(limit_surface="exact"):
    spec = get_object("rectangle")
    scene = build_scene(spec, SceneConfig(pusher="jaw"))
    points = jnp.asarray(scene.pads, jnp.float32)
    com = jnp.asarray(spec.mass_properties(None).com_xy, jnp.float32)
    size = float(np.max(np.linalg.norm(scene.pads - scene.pads.mean(0), axis=1)))
    qs = QuasistaticConfig(limit_surface=limit_surface)
    slider, _ = quasistatic.make_slider(points, com, size, qs)
    return spec, slider, np.asarray(com, dtype=float), size


def _lp_margin(c, n, mu, g):
    """Independent reference: the largest s such that forces F_k = f_n n_k + f_t t_k with
    |f_t| <= mu f_n - s exist at contacts c (2, 2) whose wrenches sum to g (3,) (scaled CoM
    frame). Positive: the translation's wrench lies strictly inside the cones' sum."""
    t = np.stack([[-n[0, 1], n[0, 0]], [-n[1, 1], n[1, 0]]])
    cols = []
    for k in range(2):
        for d in (n[k], t[k]):
            cols.append([d[0], d[1], c[k, 0] * d[1] - c[k, 1] * d[0]])
    a_eq = np.column_stack([np.array(cols).T, np.zeros(3)])  # unknowns fn0 ft0 fn1 ft1 s
    a_ub, b_ub = [], []
    for k in range(2):
        for sign in (1.0, -1.0):  # sign * ft - mu fn + s <= 0
            row = np.zeros(5)
            row[2 * k], row[2 * k + 1], row[4] = -mu, sign, 1.0
            a_ub.append(row)
            b_ub.append(0.0)
    bounds = [(0, None), (None, None), (0, None), (None, None), (None, 1.0)]
    res = linprog(-np.eye(5)[4], A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=g, bounds=bounds)
    return res.x[4] if res.status == 0 else -np.inf


def test_translation_mode_matches_an_independent_force_lp():
    spec, slider, com, size = _rectangle_slider()
    rng = np.random.default_rng(0)
    y0 = spec.outline[:, 1].min()
    x = rng.uniform(-0.055, 0.055, (N_CASES, 2))
    mu = rng.uniform(0.05, 1.0, N_CASES)
    angle = rng.uniform(-0.8, 0.8, N_CASES)
    checked = disagree = 0
    twist = jax.jit(quasistatic.jaw_twist, static_argnums=(7,))
    for i in range(N_CASES):
        c = (np.stack([[x[i, 0], y0], [x[i, 1], y0]]) - com) / size
        n = np.array([[0.0, 1.0], [0.0, 1.0]])
        v_p = np.array([math.sin(angle[i]), math.cos(angle[i])])
        # The exact surface's resistance to a translation along v_p: the unit force along v_p
        # with no moment about the centre of pressure (the CoM), by the loads' balance.
        margin = _lp_margin(c, n, mu[i], np.array([v_p[0], v_p[1], 0.0]))
        if abs(margin) < LP_MARGIN:
            continue
        warm = quasistatic.WarmStart(slide=jnp.full((2, 3), jnp.nan), t=jnp.full(2, jnp.nan))
        xi, _, _ = twist(
            slider,
            jnp.asarray(c, jnp.float32),
            jnp.asarray(n, jnp.float32),
            jnp.asarray(v_p, jnp.float32),
            float(mu[i]),
            jnp.array([True, True]),
            warm,
            QuasistaticConfig().newton_iterations,
        )
        translates = np.allclose(np.asarray(xi), [v_p[0], v_p[1], 0.0], atol=1e-6)
        checked += 1
        disagree += translates != (margin > 0)
    assert checked > N_CASES // 2
    assert disagree == 0


# The pushes as tests/test_translate_defaults.py executes its 12 plans on this scene on the
# quasi-static engine (execute_plans: the planner's approach as the gap, 40 mm, 50 frames), the
# three cases here padded to that batch: in a run of the whole suite one compile serves both.
JAW_BATCH = 12
JAW_DISTANCE = 0.04  # m
JAW_CONFIG = PushConfig(gap=TranslateConfig().approach)


def test_jaw_push_translates_rotates_and_reports_like_mujoco():
    spec = get_object("rectangle")
    scene = build_scene(spec, SceneConfig(pusher="jaw"))
    y0 = spec.outline[:, 1].min()
    # Symmetric about the CoM (translates); both fingers right of it (rotates clockwise... no:
    # pushing up right of the CoM turns the slider counter-clockwise); an asynchronous pair.
    contacts = np.array(
        [
            [[-0.02, y0], [0.02, y0]],
            [[0.01, y0], [0.05, y0]],
            [[-0.02, y0], [0.02, y0]],
        ]
    )
    idx = np.minimum(np.arange(JAW_BATCH), len(contacts) - 1)  # the last case repeated
    pushes = JawPush(
        contacts=jnp.asarray(contacts[idx]),
        direction=jnp.array([[0.0, 1.0]] * JAW_BATCH),
        distance=jnp.full(JAW_BATCH, JAW_DISTANCE),
        asynchrony=jnp.array([0.0, 0.0, 3e-3])[idx],
        pose=jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, 0.2, 0.5]])[idx],
    )
    params = make_params(spec, JAW_BATCH, com=[0.0, 0.0], mu_p=0.5)
    before = TRACE_COUNTS["quasistatic_jaw"]
    out = push_jaw(scene, params, pushes, engine="quasistatic", config=JAW_CONFIG)
    push_jaw(scene, params, pushes, engine="quasistatic", config=JAW_CONFIG)
    assert TRACE_COUNTS["quasistatic_jaw"] - before <= 1  # one trace for one shape
    dtheta = np.degrees(np.asarray(out.dtheta))
    print("dtheta deg (symmetric, right of the CoM, asynchronous)", dtheta[:3])
    assert abs(dtheta[0]) < 1e-3
    np.testing.assert_allclose(np.asarray(out.displacement[0]), [0.0, JAW_DISTANCE], atol=0.3e-3)
    assert dtheta[1] > 5.0
    # Finger 0 touches 3 mm before finger 1 and turns the slider clockwise until it does.
    travel = np.asarray(out.touch_travel[2])
    assert travel[1] - travel[0] >= 3e-3 - OutcomeThresholds().touch_tol - 0.5e-3
    assert dtheta[2] < 0
    assert not np.any(np.asarray(out.broken))
    assert out.poses.shape == (JAW_BATCH, 50, 3) and out.travel.shape == (JAW_BATCH, 50)
    np.testing.assert_allclose(np.asarray(out.poses[:, -1]), np.asarray(out.pose_end), atol=1e-6)


STUDY = """
name = "qs_tiny"
experiment = "{experiment}"
objects = ["rectangle", "l-shape"]
trials = {trials}
chunk_size = {trials}
[physics]
engine = "quasistatic"
limit_surface = "{surface}"
"""
# The single pushes in one chunk of 200 per object: the batch of tests/test_quasistatic.py's
# random rollouts on the same two objects (pads, exact surface), so in a run of the whole suite
# these rollouts are compiled there already (the push length and step are data).
SINGLE_PUSH = dict(trials=200)


def test_studies_run_on_the_quasistatic_engine(tmp_path):
    for experiment, surface, fields in (
        ("single_push", "exact", SINGLE_PUSH),
        ("friction_condition", "ellipsoid", dict(trials=8)),
    ):
        path = tmp_path / f"{experiment}.toml"
        path.write_text(STUDY.format(experiment=experiment, surface=surface, **fields))
        out = tmp_path / experiment
        assert main(["run", str(path), "--out", str(out), "--quiet"]) in (0, None)
        assert (out / "report.md").exists()
