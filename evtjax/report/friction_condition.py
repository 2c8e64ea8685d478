"""The friction_condition report: pure-translation success of single modified-ZMTEP pushes
against alpha / delta (Eq. 5), and why each push that Eq. 5 promised rotated."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from evtjax.report.causes import jaw_push_command, zmtep_why_lines
from evtjax.report.figures import FigureDir
from evtjax.report.markdown import held_row, markdown_table, rate_cell
from evtjax.stats import rate


def guarantees(r: dict) -> list[list[str]]:
    m = r["planned"].astype(bool) & (r["alpha_over_delta"] >= 2)
    return [
        held_row(
            "modified ZMTEP: a planned push translates (rotation within the threshold)",
            r["translated"].astype(bool)[m],
            "Eq. 5: alpha >= 2 delta at both contacts (alpha from the true friction)",
        )
    ]


def section(results: dict, valid: np.ndarray, figures: FigureDir) -> list[str]:
    """Pure-translation success of single ZMTEP pushes against alpha / delta (Eq. 5: alpha >= 2
    delta is sufficient)."""
    every = {k: np.asarray(v) for k, v in results.items()}
    r = {k: v[valid] for k, v in every.items()}
    m = r["planned"].astype(bool)
    ratio, ok = r["alpha_over_delta"][m], r["translated"][m].astype(bool)
    lines = ["## Pure translation against alpha / delta (Eq. 5)", ""]
    lines += markdown_table(
        ["condition", "translated (rotation within the threshold)"],
        [
            ["Eq. 5 holds (alpha >= 2 delta)", rate_cell(ok[ratio >= 2])],
            ["Eq. 5 fails (alpha < 2 delta)", rate_cell(ok[ratio < 2])],
        ],
    )
    edges = np.arange(0.0, max(4.5, float(np.nanmax(ratio, initial=0)) + 0.5), 0.5)
    rows, xs, rates = [], [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (ratio >= lo) & (ratio < hi)
        if sel.any():
            rows.append([f"[{lo:.1f}, {hi:.1f})", int(sel.sum()), rate_cell(ok[sel])])
            xs.append((lo + hi) / 2)
            rates.append(rate(ok[sel]))
    lines += markdown_table(["alpha / delta", "pushes", "translated"], rows)
    if rates:
        fig, ax = plt.subplots(figsize=(6, 4))
        y = np.array([q.value for q in rates])
        err = np.array([[q.value - q.low for q in rates], [q.high - q.value for q in rates]])
        ax.errorbar(xs, 100 * y, yerr=100 * err, fmt="o-", capsize=3)
        ax.axvline(2.0, color="0.5", ls="--", lw=1, label="Eq. 5: alpha = 2 delta")
        ax.plot([], [], "o-", color="C0", label="modified ZMTEP push, 95% CI")
        ax.set_xlabel("alpha / delta (ratio of angles, no unit)")
        ax.set_ylabel("pure translation (% of pushes, 95% CI)")
        ax.set_title(f"N = {int(m.sum())} planned pushes", fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        name = figures.save(fig, "translation_vs_alpha_over_delta")
        lines += [f"![success vs alpha/delta]({name})", ""]
    return lines + zmtep_why_lines(
        every,
        "push where Eq. 5 holds that rotated past the threshold",
        lambda i: jaw_push_command(every, i),
    )
