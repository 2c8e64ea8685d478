"""Pushes on the native and MJX engines: MVT senses, translation through the CoM, finger
tracking, MJX-vs-native agreement, CoM through ipos, no recompiles, determinism, jaw pushes."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evtjax import geometry
from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.objects import get_object
from evtjax.sim.compiled import TRACE_COUNTS
from evtjax.sim.config import OutcomeThresholds
from evtjax.sim.outcome import outline_geometry, reduce_finger
from evtjax.sim.push import finger_pushes, make_params, push, push_jaw, snap_to_outline
from evtjax.sim.scene import SceneConfig, SolverConfig, build_scene
from evtjax.sim.solver_study import solver_study, study_pushes
from evtjax.types import JawPush

# A convex polygon, a curved object and a concave one; both pressure models.
CASES = [(o, p) for o in ("rectangle", "ellipse", "l-shape") for p in ("pads", "corners")]
OFFSETS = (-15e-3, -8e-3, 0.0, 8e-3, 15e-3)  # push line left/right of the CoM, m
SPEEDS = (0.03, 0.15)  # m/s
MU = 0.4
TRANSLATE_TOL_DEG = {"convex": 1.0, "concave": 2.0}  # |dtheta| for a push through the CoM
# The L with pads at 150 mm/s turns 2.3 deg at dt 2 ms (1.6 deg at dt 0.5 ms): the pitching
# moment of a fast push moves the pressure off the line of a shape with a product of inertia.
FAST_CONCAVE_TOL_DEG = 2.5
LAG_TOL = 0.5e-3  # m, finger lag along its line at up to 150 mm/s (issue 3)
OFF_LINE_TOL = 0.1e-3  # m, finger distance from its line
# MJX (float32, its own contact points) against native MuJoCo (float64), same scene and pushes.
MJX_DTHETA_TOL_DEG = 2.0
MJX_DISP_TOL = 2e-3  # m
COM_SHIFT = 10e-3  # m, CoM moved across the push line through the centroid


def mvt_sense(contact, normal, direction, com, mu):
    """Reference: the MVT's majority vote of the two friction-cone edges and the push ray."""
    alpha = math.atan(mu)
    votes = 0
    for ray in (geometry.rotate(normal, alpha), direction, geometry.rotate(normal, -alpha)):
        m = (contact[0] - com[0]) * ray[1] - (contact[1] - com[1]) * ray[0]
        votes += np.sign(m)
    return int(np.sign(votes))


def run_case(name, pressure, engine, extra_com=(), speeds=SPEEDS):
    """The offset pushes at both speeds, plus pushes through the centroid with the CoM moved
    by +-COM_SHIFT across the line (`extra_com`)."""
    spec = get_object(name)
    scene = build_scene(spec, SceneConfig(pressure=pressure))
    contact, direction = study_pushes(scene, OFFSETS)
    n = len(OFFSETS) * len(speeds)
    contact, direction = contact[:n], direction[:n]
    speeds_all = np.repeat(speeds, len(OFFSETS))
    com = np.zeros((len(contact), 2))
    for dx in extra_com:
        contact = np.vstack([contact, contact[len(OFFSETS) // 2]])
        direction = np.vstack([direction, [0.0, 1.0]])
        speeds_all = np.append(speeds_all, SPEEDS[-1])
        com = np.vstack([com, [dx, 0.0]])
    params = make_params(spec, len(contact), com=com, mu_p=MU, mu_g=MU, speed=speeds_all)
    pushes = finger_pushes(contact, direction)
    return scene, params, pushes, push(scene, params, pushes, engine=engine)


@pytest.fixture(scope="module")
def native():
    return {case: run_case(*case, "mujoco", (COM_SHIFT, -COM_SHIFT)) for case in CASES}


@pytest.fixture(scope="module")
def mjx_runs():
    # One compile: the default scene (a convex polygon on pads), the fast pushes only (fewer
    # steps). MJX on CPU is the slow engine and its compile the suite's most expensive (about
    # 24 s a scene), so the corners model is not compared on MJX here.
    before = TRACE_COUNTS["mjx_rollout"]
    case = ("rectangle", "pads")
    runs = {case: run_case(*case, "mjx", (COM_SHIFT, -COM_SHIFT), speeds=SPEEDS[-1:])}
    assert TRACE_COUNTS["mjx_rollout"] - before == 1
    return runs


def _predicted(scene, out, i):
    contact = np.asarray(out.contact[i])
    _, normal = snap_to_outline(scene, contact)
    return mvt_sense(contact, normal, np.asarray(out.direction[i]), np.zeros(2), MU)


@pytest.mark.parametrize("case", CASES)
def test_push_through_com_translates(native, case):
    scene, _, _, out = native[case]
    kind = "convex" if scene.spec.convex else "concave"
    for k, speed in enumerate(SPEEDS):
        i = k * len(OFFSETS) + len(OFFSETS) // 2
        tol = (
            FAST_CONCAVE_TOL_DEG if (kind, speed) == ("concave", 0.15) else TRANSLATE_TOL_DEG[kind]
        )
        assert abs(math.degrees(float(out.dtheta[i]))) < tol, (case, i)


@pytest.mark.parametrize("case", CASES)
def test_offset_pushes_rotate_as_mvt_predicts(native, case):
    scene, _, _, out = native[case]
    for i in range(len(OFFSETS) * len(SPEEDS)):
        if OFFSETS[i % len(OFFSETS)] == 0.0:
            continue
        sense = _predicted(scene, out, i)
        assert sense != 0
        assert np.sign(float(out.dtheta[i])) == sense, (case, i, float(out.dtheta[i]))
        assert int(out.initial_sense[i]) == sense, (case, i)


@pytest.mark.parametrize("case", CASES)
def test_finger_tracks_its_line_and_nothing_breaks(native, case):
    _, _, _, out = native[case]
    assert np.all(np.asarray(out.finger_lag) <= LAG_TOL)
    assert np.all(np.asarray(out.finger_off_line) <= OFF_LINE_TOL)
    assert not np.any(np.asarray(out.broken))
    assert np.all(np.asarray(out.touched)) and not np.any(np.asarray(out.contact_lost))
    assert np.all(np.asarray(out.at_rest))
    assert np.all(np.asarray(out.max_penetration) < 0.5e-3)


@pytest.mark.parametrize("case", CASES)
def test_com_through_ipos_changes_the_outcome(native, case):
    """The same push through the centroid turns the way the moved CoM says (pressure follows
    the CoM): CoM right of the line (+x, pushing +y) → clockwise."""
    _, _, _, out = native[case]
    right, left = float(out.dtheta[-2]), float(out.dtheta[-1])
    assert right < -math.radians(1.0) and left > math.radians(1.0), (case, right, left)


def test_mjx_agrees_with_native(mjx_runs):
    """The same pushes and ground model on both engines: MJX presses the slider on the ground
    with its weight alone (sim.engines.ground_load_factor), so native MuJoCo does here too."""
    for case, (_, params, pushes, out_mjx) in mjx_runs.items():
        solver = SolverConfig(ground_load_factor=1.0)
        scene = build_scene(get_object(case[0]), SceneConfig(pressure=case[1], solver=solver))
        out = push(scene, params, pushes, engine="mujoco")
        theta, theta_mjx = np.asarray(out.dtheta), np.asarray(out_mjx.dtheta)
        print(
            case,
            "dtheta deg native",
            np.degrees(theta).round(2),
            "mjx",
            np.degrees(theta_mjx).round(2),
        )
        moving = np.abs(theta) > math.radians(1.0)
        assert np.all(np.sign(theta[moving]) == np.sign(theta_mjx[moving])), case
        assert np.all(np.degrees(np.abs(theta - theta_mjx)) <= MJX_DTHETA_TOL_DEG), case
        disp = np.linalg.norm(
            np.asarray(out.displacement) - np.asarray(out_mjx.displacement), axis=1
        )
        print(case, "displacement difference mm", (disp * 1e3).round(2))
        assert np.all(disp <= MJX_DISP_TOL), case
        assert not np.any(np.asarray(out_mjx.broken))


def test_no_recompile_and_same_outcome_twice(mjx_runs):
    scene, params, pushes, out = mjx_runs[("rectangle", "pads")]
    before = dict(TRACE_COUNTS)
    again = push(scene, params, pushes, engine="mjx")
    other = push(
        scene,
        params,
        pushes.__class__(
            contact=pushes.contact,
            direction=pushes.direction,
            distance=pushes.distance,
            contact_offset=jnp.full_like(pushes.contact_offset, 1e-3),
            direction_error=jnp.full_like(pushes.direction_error, 0.02),
        ),
        engine="mjx",
    )
    assert dict(TRACE_COUNTS) == before  # new numbers, same batch size: no trace
    np.testing.assert_array_equal(np.asarray(again.dtheta), np.asarray(out.dtheta))
    assert not np.array_equal(np.asarray(other.dtheta), np.asarray(out.dtheta))


def test_native_same_parameters_same_outcome(native):
    scene, params, pushes, out = native[("l-shape", "pads")]
    again = push(scene, params, pushes, engine="mujoco")
    for field in ("dtheta", "displacement", "slid", "max_penetration"):
        np.testing.assert_array_equal(
            np.asarray(getattr(again, field)), np.asarray(getattr(out, field))
        )


def test_execution_errors_are_applied_and_reported():
    spec = get_object("rectangle")
    scene = build_scene(spec)
    params = make_params(spec, 1, speed=0.1)
    pushes = finger_pushes(
        [[0.0, -0.04]],
        [0.0, 1.0],
        distance=0.01,
        contact_offset=3e-3,
        direction_error=math.radians(5),
    )
    out = push(scene, params, pushes, engine="mujoco")
    # Counter-clockwise along the bottom edge is +x; the direction turns counter-clockwise.
    np.testing.assert_allclose(np.asarray(out.contact[0]), [3e-3, -0.04], atol=1e-9)
    np.testing.assert_allclose(
        np.asarray(out.direction[0]),
        [-math.sin(math.radians(5)), math.cos(math.radians(5))],
        atol=1e-9,
    )


def test_broken_rollouts_are_flagged():
    scene = build_scene(get_object("rectangle"))
    T = 20
    q = np.tile(scene.model.qpos0, (2, T, 1)).astype(np.float32)
    q[:, :, scene.slider_qpos + 3] = 1.0
    q[:, :, scene.pusher_qpos] = [0.0, -0.1]
    q[1, 5, 0] = np.nan
    kwargs = dict(
        loads=jnp.zeros((2, T, 2)),
        start=jnp.zeros((2, 2)),
        direction=jnp.tile(jnp.array([0.0, 1.0]), (2, 1)),
        cmd_travel=jnp.zeros((2, T)),
        moving=jnp.zeros((2, T), bool),
        weight=jnp.ones(2),
        geom=outline_geometry(scene),
        a=scene.slider_qpos,
        pusher_qpos=tuple(int(i) for i in scene.pusher_qpos),
        radius=5e-3,
        dt=2e-3,
        th=OutcomeThresholds(),
    )
    out = jax.jit(reduce_finger, static_argnames=tuple(kwargs)[7:])(jnp.asarray(q), **kwargs)
    assert np.asarray(out["broken"]).tolist() == [False, True]
    assert not np.any(np.asarray(out["touched"]))
    assert np.all(np.asarray(out["finger_contact_frac"]) == 0)  # the finger never loaded


def test_jaw_push_translates_and_reports_asynchrony():
    spec = get_object("rectangle")
    scene = build_scene(spec, SceneConfig(pusher="jaw"))
    B = 2
    params = make_params(spec, B, com=[0.0, 0.0], speed=0.05)
    pushes = JawPush(
        contacts=jnp.array([[[-0.03, -0.04], [0.03, -0.04]]] * B),
        direction=jnp.array([[0.0, 1.0]] * B),
        distance=jnp.full(B, 0.03),
        asynchrony=jnp.array([0.0, 3e-3]),
        pose=jnp.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.5]]),
    )
    out = push_jaw(scene, params, pushes, engine="mujoco", n_frames=20)
    assert abs(math.degrees(float(out.dtheta[0]))) < TRANSLATE_TOL_DEG["convex"]
    np.testing.assert_allclose(np.asarray(out.displacement[0]), [0.0, 0.03], atol=0.5e-3)
    # Finger 0 touches first and turns the object clockwise before finger 1 arrives.
    travel = np.asarray(out.touch_travel[1])
    assert travel[1] - travel[0] >= 3e-3 - OutcomeThresholds().touch_tol
    assert float(out.dtheta[1]) < 0
    # The push runs along n_d turned by the initial pose.
    d = np.asarray(out.displacement[1])
    assert abs(math.atan2(d[1], d[0]) - (math.pi / 2 + 0.5)) < math.radians(20)
    assert out.poses.shape == (B, 20, 3) and out.travel.shape == (B, 20)
    np.testing.assert_allclose(np.asarray(out.poses[:, -1]), np.asarray(out.pose_end))
    too_wide = JawPush(
        contacts=jnp.array([[[-0.06, -0.04], [0.06, 0.04]]]),
        direction=jnp.array([[0.0, 1.0]]),
        distance=jnp.full(1, 0.03),
        asynchrony=jnp.zeros(1),
        pose=jnp.zeros((1, 3)),
    )
    with pytest.raises(EvtjaxError, match="jaw opening"):
        push_jaw(scene, make_params(spec, 1), too_wide, engine="mujoco")


def test_bad_parameters_raise():
    spec = get_object("rectangle")
    scene = build_scene(spec)
    pushes = finger_pushes([[0.0, -0.04]], [0.0, 1.0])
    with pytest.raises(EvtjaxError, match="mu_g"):
        push(scene, make_params(spec, 1, mu_g=-0.1), pushes, engine="mujoco")
    with pytest.raises(EvtjaxError, match="engine"):
        push(scene, make_params(spec, 1), pushes, engine="bullet")


def test_chosen_timestep_is_converged():
    """The documented check in small: dt 2 ms / 10 iterations against dt 1 ms / 50 iterations on
    the rectangle's ten study pushes (the full table: `evtjax bench physics --study`)."""
    rows = solver_study(
        objects=("rectangle",), settings=((2e-3, 10),), reference=(1e-3, 50), pressures=("pads",)
    )
    assert rows[0]["dtheta_max_deg"] <= 2.5 and rows[0]["dtheta_median_deg"] <= 1.0
    assert rows[0]["disp_max_mm"] <= 2.5


def test_cli_push_json(capsys):
    import json

    assert (
        main(
            [
                "push",
                "--object",
                "rectangle",
                "--contact-mm",
                "8,-40",
                "--speed-mm-s",
                "150",
                "--distance-mm",
                "20",
                "--json",
            ]
        )
        == 0
    )
    row = json.loads(capsys.readouterr().out)
    for key in (
        "dtheta_deg",
        "dx_mm",
        "dy_mm",
        "initial_sense",
        "slid_mm",
        "contact_lost",
        "broken",
    ):
        assert key in row
    assert row["initial_sense"] == 1 and row["dtheta_deg"] > 0 and not row["broken"]
    # The contact fractions studies record, here too: a clean 20 mm push keeps both loaded.
    assert 0.9 <= row["ground_contact_frac"] <= 1.0 and 0.5 <= row["finger_contact_frac"] <= 1.0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--object", "nope", "--contact-mm", "0,-40"], "unknown object"),
        (["--object", "rectangle", "--contact-mm", "0,-30"], "within 5 mm"),
        (["--object", "rectangle", "--contact-mm", "0,-40", "--mu-p", "-1"], "--mu-p"),
    ],
)
def test_cli_push_bad_input(capsys, argv, message):
    assert main(["push", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def _concave_corner(spec) -> np.ndarray:
    """The outline vertex where the L turns clockwise (its inner corner), m in O."""
    before = spec.outline - np.roll(spec.outline, 1, axis=0)
    after = np.roll(spec.outline, -1, axis=0) - spec.outline
    turn = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    (index,) = np.flatnonzero(turn < 0)
    return spec.outline[index]


def test_finger_contacts_counts_two_walls_in_a_concave_corner():
    """A 5 mm finger on the L's inner horizontal wall 5.05 mm from the inner corner also touches
    the vertical wall (0.05 mm gap, inside touch_tol): two separate contacts. 30 mm from the
    corner, and on the rectangle, one."""
    spec = get_object("l-shape")
    corner = _concave_corner(spec)
    scene = build_scene(spec)
    params = make_params(spec, 3, speed=0.05)
    # The inner horizontal wall runs from the corner towards +x; its inward normal is -y.
    contacts = corner + np.array([[5.05e-3, 0.0], [30e-3, 0.0], [30e-3, 0.0]])
    pushes = finger_pushes(contacts, [0.0, -1.0], distance=0.01)
    out = push(scene, params, pushes, engine="mujoco")
    assert int(out.finger_contacts[0]) >= 2
    assert int(out.finger_contacts[1]) == 1
    rect = get_object("rectangle")
    single = push(
        build_scene(rect),
        make_params(rect, 1, speed=0.05),
        finger_pushes([[0.0, -0.04]], [0.0, 1.0], distance=0.01),
        engine="mujoco",
    )
    assert int(single.finger_contacts[0]) == 1
