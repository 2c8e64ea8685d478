"""The field's metric for push models: normalised mean squared error on held-out pushes.

NMSE of one output = sum (yhat - y)^2 / sum (y - ybar)^2 over the scored pushes (1 for a model
that predicts the mean, 0 for a perfect one); overall = the mean over the outputs dx, dy,
dtheta (Bauza & Rodriguez, ICRA 2017, score push models this way on the MIT data). The outputs
are the motion of O's origin in O at push start (`object` frame) or along and across the
contact's inward normal (`contact` frame), and the rotation. Host-side numpy.
"""

from __future__ import annotations

import numpy as np

from evtjax import geometry
from evtjax.errors import input_error

OUTPUTS = ("dx", "dy", "dtheta")
FRAMES = ("object", "contact")
BOOTSTRAP_RESAMPLES = 1000


def in_frame(outputs: np.ndarray, normal: np.ndarray, frame: str) -> np.ndarray:
    """(N, 3) [dx m, dy m, dtheta rad] in O → the same in `frame`. normal: (N, 2) the contact's
    inward normal in O; the contact frame's x runs along it, y across it (x turned +90 deg)."""
    if frame == "object":
        return outputs
    if frame != "contact":
        raise input_error("metrics", "frame", f"one of {FRAMES}", frame)
    d = outputs[:, :2]
    along = np.sum(d * normal, axis=1)
    across = geometry.cross(normal, d)
    return np.column_stack([along, across, outputs[:, 2]])


def nmse(predicted: np.ndarray, real: np.ndarray) -> np.ndarray:
    """(..., 3) per output over the pushes axis (-2): predicted, real (..., N, 3). NaN where the
    real outcomes do not vary (a bootstrap resample of one push repeated)."""
    err = np.sum((predicted - real) ** 2, axis=-2)
    spread = np.sum((real - real.mean(axis=-2, keepdims=True)) ** 2, axis=-2)
    return np.where(spread > 0, err / np.where(spread > 0, spread, 1.0), np.nan)


def score(
    predicted: np.ndarray,
    real: np.ndarray,
    rng: np.random.Generator,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> dict:
    """NMSE per output and overall with 95% percentile-bootstrap intervals (`resamples`
    resamplings of the N pushes with replacement, drawn from rng). predicted, real: (N, 3)."""
    n = len(real)
    if n < 2 or predicted.shape != real.shape:
        raise input_error("metrics", "pushes", "(N, 3) predictions and outcomes, N >= 2", n)
    point = nmse(predicted, real)
    draws = rng.integers(0, n, size=(resamples, n))
    boot = nmse(predicted[draws], real[draws])
    point_all = np.append(point, point.mean())
    boot_all = np.column_stack([boot, boot.mean(axis=1)])
    low, high = np.nanpercentile(boot_all, [2.5, 97.5], axis=0)
    names = (*OUTPUTS, "overall")
    return {
        name: {"nmse": float(v), "ci95": [float(lo), float(hi)]}
        for name, v, lo, hi in zip(names, point_all, low, high, strict=True)
    }


def split(n: int, test_fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) sorted indices of n items, round(test_fraction * n) of them held out at
    random; both halves keep at least two items."""
    n_test = int(round(test_fraction * n))
    if not (0 < test_fraction < 1) or n_test < 2 or n - n_test < 2:
        raise input_error(
            "replay",
            "split",
            "a test fraction in (0, 1) leaving >= 2 pushes on each side",
            f"{test_fraction} of {n} pushes",
        )
    order = rng.permutation(n)
    return np.sort(order[n_test:]), np.sort(order[:n_test])
