"""QP baselines (Sec. VI-B, VI-D): closed-form synthetic cases, an exact active-set reference on a
small problem, Clarabel on the same matrices, the region rows against shapely, and the CoM
recovered from pushes simulated with the pads pressure model on native MuJoCo."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely

from evtjax import region
from evtjax.estimate import baselines
from evtjax.estimate.algorithm1 import EstimateConfig, run_algorithm1
from evtjax.estimate.contacts import outline_contacts
from evtjax.estimate.push_sources import physics_push_fn
from evtjax.objects import get_object

SYNTHETIC_TOL = 0.2e-3  # m, estimate vs the closed-form CoM (the Tikhonov term biases slightly)
REFERENCE_TOL = 0.05e-3  # m, Clarabel vs the exact active-set solution (float64)
HULL_TOL = 1e-6  # m, region rows vs shapely's hull of the set cells
RECOVER_TOL = 5e-3  # m, issue 4: QP baselines on pads pushes
CONFIG = baselines.QPConfig()


def rotation_about(centre, angle):
    """dtheta and the O-origin displacement of a rotation by `angle` about `centre` (2,)."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return angle, centre - rot @ centre


def solve(support, dtheta, displacement, contact, used=None, g=None, h=None, config=CONFIG):
    k = len(dtheta)
    used = np.ones(k, bool) if used is None else used
    g = np.zeros((0, 2)) if g is None else g
    h = np.zeros(0) if h is None else h
    out = baselines.solve_batch(
        *(
            jnp.asarray(np.asarray(x)[None], jnp.float32)
            for x in (support, dtheta, displacement, contact)
        ),
        jnp.asarray(used[None]),
        jnp.asarray(g[None], jnp.float32),
        jnp.asarray(h[None], jnp.float32),
        config,
    )
    return [np.asarray(x)[0] for x in out]


def test_pure_rotations_recover_the_pressure_centroid():
    # True pressure w* on 8 points; for each push a rotation about a random centre r, and the
    # pusher contact on the line of action of the resulting friction force (zero moment there):
    # M w* = 0, so the QP's optimum is w* and its centroid the CoM.
    rng = np.random.default_rng(3)
    support = rng.uniform(-0.04, 0.04, (8, 2))
    w_true = rng.dirichlet(np.ones(8))
    com = w_true @ support
    dthetas, displacements, contacts = [], [], []
    for _ in range(12):
        centre = rng.uniform(-0.1, 0.1, 2)
        angle = rng.choice([-1, 1]) * rng.uniform(0.05, 0.3)
        dtheta, disp = rotation_about(centre, angle)
        c, s = np.cos(dtheta), np.sin(dtheta)
        u = support @ np.array([[c, s], [-s, c]]) + disp - support
        f = -u / np.linalg.norm(u, axis=1, keepdims=True)
        force = w_true @ f
        moment_o = w_true @ (support[:, 0] * f[:, 1] - support[:, 1] * f[:, 0])
        # p x F = M_O puts p on the line of action; take its foot point from the origin.
        contact = moment_o * np.array([force[1], -force[0]]) / (force @ force)
        dthetas.append(dtheta), displacements.append(disp), contacts.append(contact)
    est, w, n_used, _, _ = solve(
        support, np.array(dthetas), np.array(displacements), np.array(contacts)
    )
    assert n_used == 12
    assert np.linalg.norm(est - com) < SYNTHETIC_TOL


def test_two_pure_translations_put_the_com_on_both_lines():
    # A translation puts every friction force along -d: zero moment at p only if the CoM is on
    # the push line. Two crossing lines through c leave c as the only consistent CoM.
    rng = np.random.default_rng(4)
    support = rng.uniform(-0.04, 0.04, (32, 2))
    com = np.array([0.012, -0.007])
    directions = np.array([[1.0, 0.0], [0.6, 0.8]])
    contacts = com - 0.05 * directions
    est, *_ = solve(support, np.zeros(2), 0.03 * directions, contacts)
    assert np.linalg.norm(est - com) < SYNTHETIC_TOL


def test_pushes_that_barely_move_or_broke_are_left_out():
    support = np.random.default_rng(5).uniform(-0.04, 0.04, (32, 2))
    com = np.array([0.01, 0.0])
    directions = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    contacts = com - 0.05 * directions
    contacts[2] = [0.0, 0.03]  # a misleading push, but it hardly moved
    disp = 0.03 * directions
    disp[2] *= 0.01  # 0.3 mm < min_motion
    est, _, n_used, _, _ = solve(support, np.zeros(3), disp, contacts)
    assert n_used == 2 and np.linalg.norm(est - com) < SYNTHETIC_TOL
    # The same push, moving, but marked broken (used=False) and with NaN outcomes.
    disp[2] = [np.nan, np.nan]
    est, _, n_used, _, _ = solve(
        support, np.array([0, 0, np.nan]), disp, contacts, used=np.array([True, True, False])
    )
    assert n_used == 2 and np.isfinite(est).all() and np.linalg.norm(est - com) < SYNTHETIC_TOL


def exact_qp(q_mat, region_g=None, region_h=None):
    """Exact minimiser of 1/2 w^T Q w over the simplex (and region_g w <= region_h) by
    enumerating active sets: for each support set and set of binding rows solve the KKT system,
    keep the feasible solution with the lowest objective."""
    n = q_mat.shape[0]
    rows_g = np.zeros((0, n)) if region_g is None else region_g
    rows_h = np.zeros(0) if region_h is None else region_h
    best, best_obj = None, np.inf
    for size in range(1, n + 1):
        for free in itertools.combinations(range(n), size):
            for k in range(len(rows_h) + 1):
                for bind in itertools.combinations(range(len(rows_h)), k):
                    eq = np.vstack([np.ones((1, n)), rows_g[list(bind)]])[:, free]
                    rhs = np.concatenate([[1.0], rows_h[list(bind)]])
                    sub = q_mat[np.ix_(free, free)]
                    kkt = np.block([[sub, eq.T], [eq, np.zeros((len(rhs), len(rhs)))]])
                    try:
                        sol = np.linalg.solve(kkt, np.concatenate([np.zeros(size), rhs]))
                    except np.linalg.LinAlgError:
                        continue
                    w = np.zeros(n)
                    w[list(free)] = sol[:size]
                    # A singular KKT system (more binding rows than free weights) can come back
                    # from LAPACK without an error and miss its own equations: check them.
                    solved = np.allclose(
                        kkt @ sol, np.concatenate([np.zeros(size), rhs]), atol=1e-10
                    )
                    feasible = solved and w.min() >= -1e-12 and (rows_g @ w <= rows_h + 1e-12).all()
                    obj = 0.5 * w @ q_mat @ w
                    if feasible and obj < best_obj - 1e-15:
                        best, best_obj = w, obj
    return best


@pytest.mark.parametrize("constrained", [False, True])
def test_solver_matches_exact_active_set_solution(constrained):
    rng = np.random.default_rng(6)
    support = rng.uniform(-0.04, 0.04, (6, 2))
    k = 3
    dtheta = rng.uniform(-0.4, 0.4, k)
    disp = rng.uniform(-0.03, 0.03, (k, 2))
    contact = rng.uniform(-0.05, 0.05, (k, 2))
    g = np.array([[1.0, 0.0], [0.0, 1.0]]) if constrained else np.zeros((0, 2))
    h = np.array([-0.005, 0.0]) if constrained else np.zeros(0)
    args = [jnp.asarray(x, jnp.float32) for x in (support, dtheta, disp, contact)]
    problem, _, scale = baselines.qp_problem(
        *args, jnp.ones(k, bool), jnp.asarray(g, jnp.float32), jnp.asarray(h, jnp.float32), CONFIG
    )
    q_mat = np.asarray(problem[0], float)[:-1, :-1]
    # Hard constraints in the reference: a feasible region makes the slack zero at the optimum.
    w_ref = exact_qp(q_mat, g @ support.T if constrained else None, h if constrained else None)
    est, w, _, slack, _ = solve(support, dtheta, disp, contact, g=g, h=h)
    assert np.linalg.norm(est - w_ref @ support) < REFERENCE_TOL
    assert slack < REFERENCE_TOL
    if constrained:
        assert (g @ est <= h + REFERENCE_TOL).all()


def test_region_rows_hold_the_hull_of_the_cells():
    spec = get_object("hexagon")
    grid = region.make_grid([spec.hull], n=64)[0]
    a_com = region.from_convex_polygon(grid, jnp.asarray(spec.hull[:4], jnp.float32))
    g, h = (np.asarray(x, float) for x in baselines.region_halfplanes(grid, a_com, 32))
    hull = region.to_polygon(grid, a_com).convex_hull
    corners = np.asarray(hull.exterior.coords)
    # Every hull corner satisfies every row, and each row touches the hull (tight support).
    slack = h[:, None] - g @ corners.T
    assert slack.min() > -HULL_TOL
    assert np.abs(slack.min(axis=1)).max() < HULL_TOL
    empty = baselines.region_halfplanes(grid, region.empty(grid), 32)[1]
    assert (np.asarray(empty) >= 1.0).all()


def test_support_points_are_uniform_inside_the_outline():
    spec = get_object("c-ring")
    points = np.asarray(baselines.support_points(jax.random.key(0), spec.outline, 2000))
    polygon = shapely.Polygon(spec.outline)
    assert shapely.contains_xy(polygon, points[:, 0], points[:, 1]).all()
    # Uniform: the mean is the area centroid (the O origin) within 4 standard errors (N = 2000).
    std_err = points.std(axis=0) / np.sqrt(len(points))
    assert (np.abs(points.mean(axis=0)) < 4 * std_err).all()


# ---------------------------------------------------------------------------------------------
# Simulated pushes (pads pressure, native MuJoCo)

CASES = [("rectangle", "B"), ("rectangle", "C"), ("hexagon", "B"), ("hexagon", "C")]
MU_P, MU_G = 0.5, 0.4


@pytest.fixture(scope="module")
def simulated():
    from evtjax.sim.push import make_params
    from evtjax.sim.scene import SceneConfig, build_scene

    out = {}
    for name, config in CASES:
        spec = get_object(name)
        scene = build_scene(spec, SceneConfig(pressure="pads"))
        coms = np.repeat(spec.mass_properties(config).com_xy[None], 2, axis=0)  # B = 2 trials
        params = make_params(spec, 2, config=config, mu_p=MU_P, mu_g=MU_G, speed=0.05)
        push_fn = physics_push_fn(scene, params, 0.05, np.radians(1.0), "mujoco")
        contacts = jax.tree.map(lambda x: jnp.stack([x, x]), outline_contacts(spec))
        out[(name, config)] = spec, contacts, coms, push_fn
    return out


@pytest.mark.parametrize("case", CASES)
def test_qp_uniform_recovers_the_com_on_pads_pushes(simulated, case):
    spec, contacts, coms, push_fn = simulated[case]
    record = baselines.run_qp_uniform(spec, contacts, coms, push_fn, jax.random.key(1))
    assert record.estimate.shape == (2, CONFIG.pushes, 2)
    assert not record.broken.any()
    assert (record.error[:, -1] < RECOVER_TOL).all(), record.error[:, -1]


@pytest.mark.parametrize("case", CASES)
def test_qp_evt_recovers_the_com_within_the_region(simulated, case):
    spec, contacts, coms, push_fn = simulated[case]
    grid = region.make_grid([spec.hull], n=128)[0]
    # Algorithm 1, then QP-EVT on its pushes and regions (as com_estimation wires them).
    config = EstimateConfig(pushes=8)
    key_alg, key_support = jax.random.split(jax.random.key(2))
    history = baselines.RegionHistory()
    record = run_algorithm1(spec, grid, contacts, coms, push_fn, key_alg, config, history)
    qp = baselines.qp_evt(
        record, history.stacked(config.pushes), grid, spec, coms, key_support, baselines.QPConfig()
    )
    assert (qp.error[:, -1] < RECOVER_TOL).all(), qp.error[:, -1]
    final = jax.tree.map(lambda x: x[0], record.regions)
    hull = region.to_polygon(grid, final).convex_hull.buffer(0.2e-3)
    assert hull.contains(shapely.Point(qp.estimate[0, -1])) or qp.slack[0, -1] > 0
