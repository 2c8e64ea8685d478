"""Whether MuJoCo pushes hold their contacts (issue 14): the per-push contact fractions against
an independent reading of the solver's forces (mj_step + mj_contactForce), every support pad
inside the outline (shapely), and the goal of >= 0.99 on a handful of pushes per object."""

import math

import jax
import mujoco
import numpy as np
import pytest
from shapely.geometry import Point, Polygon

import evtjax.sim.push as sim_push
from evtjax.objects import get_object, load_library
from evtjax.sim.engine_study import agreement_pushes, discriminating_pushes
from evtjax.sim.push import finger_pushes, make_params, push
from evtjax.sim.scene import SceneConfig, build_scene, physics_outline, support_pads

LOAD_RTOL, LOAD_ATOL = 1e-6, 1e-9  # N: sensors against mj_contactForce, the same solver step
HELD = 0.99  # issue 14's goal for both fractions
# A quasi-static turn this large over a 20 mm push is no near-translation whose sense a
# hundredth of a degree per millimetre decides.
DECISIVE_DEG = 0.5


@pytest.mark.parametrize("name", sorted(load_library()))
def test_every_pad_lies_inside_the_outline(name):
    """Every pad's ground contact (the point under a sphere pad's centre) is on the physics
    outline (the first version left five rim pads on L, T and crescent up to 1 mm outside)."""
    config = SceneConfig()
    outline = physics_outline(get_object(name), config.max_normal_error)
    polygon = Polygon(outline)
    pads = support_pads(outline, config.pads_n, config.pad_min_cell_fraction, config.pad_radius)
    for p in pads:
        assert polygon.contains(Point(p)), (name, p)


def _reference_loads(scene, models, qpos0, qvel0, controls) -> np.ndarray:
    """(B, T, 2) N, each step's total normal force on the slider from the ground and from the
    finger, read with mj_contactForce after mj_step (no sensors)."""
    ground = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    out = np.zeros((len(models), controls.shape[1], 2))
    force = np.zeros(6)
    for i, m in enumerate(models):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = qpos0[i], qvel0[i]
        for t in range(controls.shape[1]):
            d.ctrl[:] = controls[i, t]
            mujoco.mj_step(m, d)
            for c in range(d.ncon):
                geoms = d.contact.geom[c]
                mujoco.mj_contactForce(m, d, c, force)
                if ground in geoms:
                    out[i, t, 0] += force[0]
                elif np.isin(geoms, scene.finger_geoms).any():
                    out[i, t, 1] += force[0]
    return out


def _pushes(name, n, speed, seed=0):
    spec = get_object(name)
    draw = agreement_pushes(spec, n, jax.random.PRNGKey(seed), math.radians(20.0))
    params = make_params(spec, n, com=draw.com, mu_p=draw.mu_p, speed=speed)
    return spec, params, finger_pushes(draw.contact, draw.direction, distance=0.01)


@pytest.mark.parametrize("pressure", ["pads", "corners"])
def test_native_loads_are_the_solver_contact_forces(monkeypatch, pressure):
    # 50 mm/s over 10 mm, as the L's other short pushes here and in test_sim_push.py: one
    # compiled outcome reduction serves them all.
    spec, params, pushes = _pushes("l-shape", 2, 0.05)
    scene = build_scene(spec, SceneConfig(pressure=pressure))
    seen = {}
    simulate = sim_push.simulate

    def recording(scene, models, qpos0, qvel0, controls, engine, config):
        seen.update(args=(scene, models, qpos0, qvel0, controls))
        qpos, seen["loads"] = simulate(scene, models, qpos0, qvel0, controls, engine, config)
        return qpos, seen["loads"]

    monkeypatch.setattr(sim_push, "simulate", recording)
    out = push(scene, params, pushes, engine="mujoco")
    np.testing.assert_allclose(
        seen["loads"], _reference_loads(*seen["args"]), rtol=LOAD_RTOL, atol=LOAD_ATOL
    )
    assert np.asarray(seen["loads"])[..., 1].max() > 0  # the finger did load the slider
    for frac in (out.ground_contact_frac, out.finger_contact_frac):
        assert np.all((np.asarray(frac) >= 0) & (np.asarray(frac) <= 1))


# A convex polygon, a concave one and the notched U. The ground holds on all three since the
# slider presses with 50 times its weight (SolverConfig.ground_load_factor); the U's first push
# slides along its edge, and a sliding finger contact chatters the way the ground's did.
@pytest.mark.parametrize(
    "name",
    [
        "rectangle",
        "l-shape",
        pytest.param(
            "u-shape",
            marks=pytest.mark.xfail(
                strict=True,
                reason="issue 14, open: a finger contact sliding along the edge (the U's first "
                "push slides 0.4 mm and turns 6 deg in 10 mm) is pushed apart in proportion to "
                "mu_p x slip by MuJoCo's convex contacts, as the ground was: loaded in 91% of "
                "the steps",
            ),
        ),
    ],
)
def test_native_pushes_hold_their_contacts(name):
    spec, params, pushes = _pushes(name, 2, 0.05, seed=1)
    out = push(build_scene(spec), params, pushes, engine="mujoco")
    assert np.all(np.asarray(out.ground_contact_frac) >= HELD)
    assert np.all(np.asarray(out.finger_contact_frac) >= HELD)


def test_discriminating_pushes_are_what_issue_14_asks_for():
    """Inside the cone (within 0.9 alpha of the normal), mu_p in [0.05, 0.3], the push ray and
    the normal ray passing the CoM on opposite sides, each at least 1 mm from it (angles and
    distances recomputed here in numpy from the rays)."""
    spec = get_object("l-shape")
    d = discriminating_pushes(spec, 32, jax.random.PRNGKey(3))
    assert np.all((d.mu_p >= 0.05) & (d.mu_p <= 0.3))
    cos = np.clip(np.sum(d.normal * d.direction, axis=1), -1, 1)
    assert np.all(np.arccos(cos) <= 0.9 * np.arctan(d.mu_p) + 1e-6)
    r = d.com - d.contact

    def signed_distance(u):
        return u[:, 0] * r[:, 1] - u[:, 1] * r[:, 0]

    push_side, normal_side = signed_distance(d.direction), signed_distance(d.normal)
    assert np.all(push_side * normal_side < 0)
    assert np.all(np.minimum(np.abs(push_side), np.abs(normal_side)) >= 1e-3 - 1e-12)
    polygon = Polygon(spec.hull)
    assert all(polygon.contains(Point(c)) for c in d.com)


# The batch of tests/test_quasistatic.py's random rollouts, whose L on the pads is this test's
# scene: in a run of the whole suite its quasi-static rollout is compiled there.
QS_BATCH = 200


def _discriminating_run(spec, scene, d, batch, engine):
    """The pushes d (the first `batch`, the last one repeated beyond them) on an engine."""
    idx = np.minimum(np.arange(batch), len(d.com) - 1)
    params = make_params(spec, batch, com=d.com[idx], mu_p=d.mu_p[idx])
    pushes = finger_pushes(d.contact[idx], d.direction[idx], distance=0.02)
    return push(scene, params, pushes, engine=engine)


# The L and the hexagon: with the finger fixed in height MuJoCo turned the other way on 3 of
# the L's 5 decisive pushes in these 8 and on 2 of the hexagon's 7 (the rectangle: 1 of 4).
@pytest.mark.parametrize("name", ["l-shape", "hexagon"])
def test_discriminating_pushes_turn_as_the_quasistatic_engine_says(name):
    """Inside the cone, with the push ray and the normal ray on opposite sides of the CoM (a
    sticking contact turns the slider one way, a slipping one the other): native MuJoCo turns
    the way the quasi-static engine does wherever that one turns decisively."""
    spec = get_object(name)
    d = discriminating_pushes(spec, 8, jax.random.PRNGKey(100))
    scene = build_scene(spec)
    native = np.degrees(np.asarray(_discriminating_run(spec, scene, d, 8, "mujoco").dtheta))
    # The quasi-static engine runs the 8 pushes padded to QS_BATCH (the last repeated): a trial's
    # outcome does not depend on the others in its batch (test_quasistatic.py checks it), and
    # the wider batch moves these dtheta by float32 round-off only (measured: 5e-6 rad at most).
    qs = np.degrees(np.asarray(_discriminating_run(spec, scene, d, QS_BATCH, "quasistatic").dtheta))
    qs = qs[:8]
    decisive = np.abs(qs) >= DECISIVE_DEG
    assert decisive.sum() >= 4
    np.testing.assert_array_equal(np.sign(native[decisive]), np.sign(qs[decisive]))
