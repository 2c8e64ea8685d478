"""Data-driven baselines on the same split, where scikit-learn is installed (`pip install
evtjax[learn]`): k nearest neighbours, a Gaussian process (ARD RBF + noise, one per output, as
Bauza & Rodriguez, ICRA 2017), and the hybrid: the fitted simulator's prediction plus a GP on
its residual. Every model predicts (N, 3) [dx m, dy m, dtheta rad] in O."""

from __future__ import annotations

import importlib.util

import numpy as np

from evtjax.errors import EvtjaxError
from evtjax.replay.pushset import PushSet

KNN_K = 5
GP = "Gaussian process"
HYBRID = "hybrid: fitted quasi-static + GP on its residual"


def available() -> bool:
    """Whether scikit-learn can be imported (the baselines are skipped otherwise)."""
    return importlib.util.find_spec("sklearn") is not None


def features(pushes: PushSet) -> np.ndarray:
    """(N, 5 + F) the push as a learned model sees it: the contact in O (mm), the inward normal,
    the push angle (rad) and a one-hot of its file (object and surface; F files)."""
    one_hot = np.eye(len(pushes.files))[pushes.file]
    return np.column_stack(
        [
            pushes.field("contact") * 1e3,
            pushes.field("normal"),
            pushes.field("push_angle"),
            one_hot,
        ]
    )


def _standardise(train: np.ndarray, test: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean, std = train.mean(axis=0), train.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    return (train - mean) / std, (test - mean) / std


def knn(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, k: int = KNN_K) -> np.ndarray:
    """The mean outcome of the k nearest training pushes in standardised features."""
    from sklearn.neighbors import KNeighborsRegressor

    a, b = _standardise(train_x, test_x)
    return KNeighborsRegressor(n_neighbors=min(k, len(a))).fit(a, train_y).predict(b)


def gp(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, seed: int) -> np.ndarray:
    """One GP per output column: constant x ARD RBF + white noise on standardised features,
    targets normalised, hyperparameters by maximum likelihood (one start, seeded)."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    a, b = _standardise(train_x, test_x)
    out = np.zeros((len(b), train_y.shape[1]))
    for j in range(train_y.shape[1]):
        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(
            np.ones(a.shape[1]), (1e-2, 1e3)
        ) + WhiteKernel(0.1, (1e-6, 1.0))
        model = GaussianProcessRegressor(kernel, normalize_y=True, random_state=seed)
        out[:, j] = model.fit(a, train_y[:, j]).predict(b)
    return out


def baselines(
    train: PushSet,
    test: PushSet,
    seed: int,
    sim_train: np.ndarray | None = None,
    sim_test: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The test pushes' predictions of kNN, the GP and (given the simulator's predictions on both
    halves) the hybrid. EvtjaxError when scikit-learn is missing."""
    if not available():
        raise EvtjaxError("the learned baselines need scikit-learn: pip install 'evtjax[learn]'")
    import warnings

    from sklearn.exceptions import ConvergenceWarning

    train_x, test_x, train_y = features(train), features(test), train.real()
    with warnings.catch_warnings():
        # A length scale at its bound means that feature does not matter: a result, not an error.
        warnings.simplefilter("ignore", ConvergenceWarning)
        out = {
            f"k nearest neighbours, k = {KNN_K}": knn(train_x, train_y, test_x),
            GP: gp(train_x, train_y, test_x, seed),
        }
        if sim_train is not None and sim_test is not None:
            residual = gp(train_x, train_y - sim_train, test_x, seed)
            out[HYBRID] = sim_test + residual
    return out
