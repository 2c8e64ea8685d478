"""The text of a report: Markdown tables, rate cells, the paper's method names, and writing a
report file atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evtjax.experiments.com_estimation import CALIBRATED
from evtjax.stats import Rate, rate
from evtjax.study.store import atomic_write_bytes

# How the paper names the methods (figure legends, the headline); the code's names in brackets
# in the tables.
METHOD_NAMES = {
    "evt": "EVT-CoM +C_n",
    "evt1": "EVT-CoM C_p",
    "qp_uniform": "QP-uniform",
    "qp-uniform": "QP-uniform",
    "qp_evt": "QP-EVT",
    "qp-evt": "QP-EVT",
    "pushnet": "PushNet (trained here)",
    CALIBRATED: "EVT-CoM calibrated",
}

# The assumptions every guarantee of a push is claimed under.
ASSUMPTIONS = (
    "true normal within delta of the estimate, contact within d_e, direction within theta_e"
)


def method_name(method: str) -> str:
    return METHOD_NAMES.get(method, method)


def rate_cell(events: np.ndarray) -> str:
    """'k/n = p% (95% CI lo–hi%)'; never a bare 0%."""
    return str(rate(events)) if len(events) else "—"


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def held_row(
    name: str, held: np.ndarray, condition: str, causes: np.ndarray | None = None
) -> list[str]:
    """One guarantee: how often it held (k/n, 95% CI), its condition, holds or violated.
    causes: each trial's failure cause, aligned with `held`, where the experiment names them:
    the verdict counts the failures per cause."""
    held = np.asarray(held, dtype=bool)
    if not held.size:
        return [name, "—", condition, "not tested (no trial met the condition)"]
    failed = int((~held).sum())
    why = "causes below"
    if causes is not None:
        named, counts = np.unique(np.asarray(causes)[~held], return_counts=True)
        why += ": " + ", ".join(
            f"{c or 'none named'} {k}" for c, k in zip(named, counts, strict=True)
        )
    verdict = "holds" if not failed else f"**violated** ({failed} of {held.size}; {why})"
    return [name, str(rate(held)), condition, verdict]


def bin_floor(values: np.ndarray, width: float) -> np.ndarray:
    """Each value's bin: the multiple of width at or below it."""
    return np.floor(values / width) * width


def consistency_cell(observed: Rate, predicted: float) -> str:
    """A prediction is violated when the observed rate's two-sided 95% interval lies wholly
    below it; otherwise consistent."""
    if observed.n == 0 or not np.isfinite(predicted):
        return "—"
    return "yes" if observed.high >= predicted else "**no** (violated)"


def mean_pair(r: dict, columns: tuple[str, str], m, fmt: str = "{:.2f}") -> str:
    """'a / b': the means over `m` of two columns."""
    if not m.any():
        return "—"
    return " / ".join(fmt.format(np.mean(r[c][m])) for c in columns)


def write_text(path: Path, text: str) -> Path:
    atomic_write_bytes(path, text.encode())
    return path
