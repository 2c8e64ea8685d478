"""The PushNet-style estimator (evtjax.estimate.pushnet): a training step lowers the loss, a
checkpoint round-trips, the shipped checkpoint still measures what its JSON recorded on its
saved held-out trials, and the procedural training objects are valid and of the library's
sizes. Fixed seeds; no simulation (the check set is stored with the checkpoint)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from evtjax import procedural
from evtjax.errors import EvtjaxError
from evtjax.estimate import pushnet, pushnet_train
from evtjax.objects import CATEGORIES, get_object, load_library

SMALL = pushnet.PushNetConfig(mask_px=16, channels=(4, 4), hidden=16, max_pushes=4)
# The shipped checkpoint's error on its saved check set may move this much from the recorded
# value (float32 on another CPU, another XLA): 1% of it, or 0.05 mm.
CHECK_TOLERANCE = (0.01, 0.05)


def _tiny_set(seed, n=16, k=4, p=16):
    """n trials whose CoM is a fixed linear function of the first push's features (numpy: eager
    jax.random compiles each draw on its own)."""
    rng = np.random.default_rng(seed)
    mask = (rng.random((n, p, p)) > 0.5).astype(np.float32)
    x = (rng.normal(size=(n, k, pushnet.PUSH_FEATURES)) * 0.3).astype(np.float32)
    com = 0.5 * x[:, 0, :2] - 0.3 * x[:, 0, 4:6]
    return (jnp.asarray(a) for a in (mask, x, np.ones((n, k), bool), com))


def test_training_steps_decrease_the_loss():
    mask, x, valid, com = _tiny_set(1)
    params = pushnet.init_params(jax.random.key(2), SMALL)
    optimizer = optax.adam(3e-3)

    @jax.jit  # one compile; optax's update run eagerly compiles each of its operations
    def step(params, state):
        loss, g = jax.value_and_grad(pushnet_train.loss_fn)(params, mask, x, valid, com)
        updates, state = optimizer.update(g, state, params)
        return optax.apply_updates(params, updates), state, loss

    state = optimizer.init(params)
    params, state, first = step(params, state)
    for _ in range(40):
        params, state, last = step(params, state)
    assert float(last) < 0.7 * float(first), (float(first), float(last))


def test_the_jitted_step_runs_on_sampled_augmented_batches():
    mask, x, valid, com = _tiny_set(3, n=8, k=6)
    data = {"masks": mask, "trial_object": jnp.arange(8), "com": com, "x": x, "valid": valid}
    params = pushnet.init_params(jax.random.key(4), SMALL)
    optimizer = optax.adam(1e-3)
    step = pushnet_train.make_step(optimizer, batch=4, k=4)
    params, _, loss = step(params, optimizer.init(params), data, jax.random.key(5))
    assert np.isfinite(float(loss))


def test_augment_rotates_points_and_masks_together():
    """A mask with one lit cell and a CoM on that cell: after any augmentation the brightest
    cell of the moved mask is where the moved CoM is."""
    p = 16
    mask = jnp.zeros((1, p, p)).at[0, 3, 12].set(1.0)  # row 3 (y > 0), column 12 (x > 0)
    centre = lambda i: -1.0 + (i + 0.5) * 2.0 / p  # noqa: E731
    com = jnp.array([[centre(12), -centre(3)]])
    x = jnp.zeros((1, 2, pushnet.PUSH_FEATURES))
    for seed in range(8):
        moved, _, moved_com = pushnet_train.augment(jax.random.key(seed), mask, x, com)
        row, col = np.unravel_index(int(jnp.argmax(moved[0])), (p, p))
        assert abs(centre(col) - float(moved_com[0, 0])) <= 2.5 / p
        assert abs(-centre(row) - float(moved_com[0, 1])) <= 2.5 / p


def test_checkpoint_round_trips(tmp_path):
    params = pushnet.init_params(jax.random.key(6), SMALL)
    pushnet.save_checkpoint(tmp_path, params, SMALL, {"note": "test"})
    loaded, config, meta = pushnet.load_checkpoint(tmp_path)
    assert config == SMALL and meta["note"] == "test"
    assert set(loaded) == set(params)
    for name in params:
        np.testing.assert_array_equal(np.asarray(loaded[name]), np.asarray(params[name]))
    mask, x, valid, _ = _tiny_set(7)
    np.testing.assert_array_equal(
        np.asarray(pushnet.apply(loaded, mask, x, valid)),
        np.asarray(pushnet.apply(params, mask, x, valid)),
    )


def test_a_checkpoint_of_another_shape_is_refused(tmp_path):
    # SMALL's parameters under the default config (the shipped one): loading builds that
    # config's shapes, as loading the shipped checkpoint below does (one compile for both).
    params = pushnet.init_params(jax.random.key(8), SMALL)
    assert pushnet.PushNetConfig() != SMALL
    pushnet.save_checkpoint(tmp_path, params, pushnet.PushNetConfig(), {})
    with pytest.raises(EvtjaxError, match="parameters"):
        pushnet.load_checkpoint(tmp_path)


def test_the_shipped_checkpoint_measures_its_recorded_error():
    params, config, meta = pushnet.load_checkpoint()
    with np.load(pushnet.shipped_checkpoint() / "pushnet_check.npz") as f:
        check = {k: f[k] for k in f.files}
    error_mm = pushnet_train.check_set_error(params, check) * 1e3
    recorded = np.asarray(meta["check_error_mm"])
    rel, absolute = CHECK_TOLERANCE
    assert len(error_mm) == config.max_pushes
    np.testing.assert_allclose(error_mm, recorded, rtol=rel, atol=absolute)
    # And it learned something: after K pushes it beats the centroid guess on these trials.
    assert error_mm[-1] < 0.8 * meta["check_centroid_error_mm"]


def test_mask_input_covers_the_object():
    spec = get_object("rectangle")
    mask, scale = pushnet.mask_input(spec, 32)
    assert scale == pytest.approx(np.max(np.linalg.norm(spec.outline, axis=1)), abs=1e-3)
    fraction = spec.area / (2 * scale) ** 2
    assert float(mask.mean()) == pytest.approx(fraction, rel=0.05)
    # Row 0 is y = +R: the mask is symmetric for a rectangle centred on O.
    np.testing.assert_allclose(mask, mask[::-1], atol=0.05)


@pytest.mark.parametrize("category", CATEGORIES)
def test_procedural_objects_are_valid_and_not_the_library(category):
    library = load_library()
    sizes = [s.size for s in library.values()]
    for seed in range(3):
        spec = procedural.random_object(jax.random.key(seed), category, f"proc-{seed}")
        assert spec.category == category and spec.name not in library
        assert spec.polygon.is_valid and spec.area > 0
        assert 0.5 * min(sizes) <= spec.size <= 1.5 * max(sizes)
        concave = spec.area < 0.95 * spec.polygon.convex_hull.area
        assert concave == category.startswith("concave")
