"""The translation report: modified-ZMTEP plans, Table I's errors per category (and per finger
asynchrony), the translation/rotation joint plot (Fig. 17), the calibrated plans' held-out
validation, and why each plan that promised translation failed."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from evtjax.calibrated import PLAN_MAX_ROTATION_DEG
from evtjax.report.causes import chunk_command, zmtep_why_lines
from evtjax.report.figures import FigureDir
from evtjax.report.markdown import (
    consistency_cell,
    held_row,
    markdown_table,
    mean_pair,
    rate_cell,
)
from evtjax.stats import mean_std, rate


def guarantees(r: dict) -> list[list[str]]:
    promised = r["planned"].astype(bool) & r["friction_condition_ok"].astype(bool)
    assumed = np.asarray(r.get("planner_assumed_mu_p", np.full(len(promised), np.nan)), float)
    known = np.isfinite(assumed)
    promised &= ~known | (r["true_mu_p"] >= assumed)
    failed = r["cause"] != "" if "cause" in r else np.zeros(len(promised), bool)
    promised |= failed
    return [
        held_row(
            f"modified ZMTEP: every push of a plan within {PLAN_MAX_ROTATION_DEG:g}° relative "
            "rotation",
            ~failed[promised],
            "Eq. 5 at every push of the plan, true friction at least the assumed one",
        )
    ]


def section(results: dict, valid: np.ndarray, figures: FigureDir) -> list[str]:
    """Table I (errors relative to the pusher and against the target, per category) and the
    translation/rotation joint plot (Fig. 17)."""
    r = {k: np.asarray(v)[valid] for k, v in results.items()}
    planned = r["planned"].astype(bool)
    lines = [
        "## Plans",
        "",
        f"Planned: {rate_cell(planned)}; the rest had no stable configuration or an "
        "unreachable target (reasons in the `unplanned_reason` column).",
        "",
    ]
    rows = []
    for category in sorted(set(r["category"])):
        m = planned & (r["category"] == category)
        rel_t = np.concatenate(
            [r["relative_translation_mm_1"][m], r["relative_translation_mm_2"][m]]
        )
        rel_r = np.concatenate([r["relative_rotation_deg_1"][m], r["relative_rotation_deg_2"][m]])
        cells = [category.replace("_", " ")]
        for values in (rel_t, rel_r, r["translation_error_mm"][m], r["rotation_error_deg"][m]):
            mean, std, n = mean_std(values)
            cells.append(f"{mean:.2f} ± {std:.2f} (N={n})" if n else "— (N=0)")
        cells.append(f"{np.mean(r['n_pushes'][m]):.2f}" if m.any() else "—")
        rows.append(cells)
    lines += ["## Table I: translation and rotation errors (mean ± std)", ""]
    lines += markdown_table(
        [
            "category",
            "relative translation mm",
            "relative rotation deg",
            "translation error to target mm",
            "rotation error deg",
            "pushes per plan",
        ],
        rows,
    )
    lines += _asynchrony_table(r, planned)
    name = translation_joint(r, planned, figures)
    lines += [f"![translation and rotation errors]({name})", ""]
    every = {k: np.asarray(v) for k, v in results.items()}
    why = zmtep_why_lines(
        every,
        f"plan that promised translation (Eq. 5 at every push, the true friction at least the "
        f"assumed one) with a push that turned more than {PLAN_MAX_ROTATION_DEG:g}°",
        lambda i: chunk_command(every, i),
    )
    return lines + _held_out_translation_lines(r) + why


# The paper's goals for a translation (Sec. VII): within 2 mm and 1 deg of the target.
GOAL_MM, GOAL_DEG = 2.0, 1.0


def translation_joint(r: dict, planned: np.ndarray, figures: FigureDir) -> str:
    """Fig. 17: each plan's translation and rotation error against the target, per category,
    with the goal lines; returns the linked file name."""
    fig, ax = plt.subplots(figsize=(6.5, 5))
    for category in sorted(set(r["category"])):
        m = planned & (r["category"] == category)
        ax.scatter(
            r["translation_error_mm"][m],
            r["rotation_error_deg"][m],
            s=14,
            label=f"{category.replace('_', ' ')} (N = {int(m.sum())})",
        )
    ax.axvline(GOAL_MM, color="tab:red", ls="--", lw=1, label=f"goal: {GOAL_MM:g} mm")
    ax.axhline(GOAL_DEG, color="tab:red", ls=":", lw=1, label=f"goal: {GOAL_DEG:g} deg")
    ax.set_xlabel("translation error against the target (mm)")
    ax.set_ylabel("rotation error against the target (deg)")
    ax.set_title(f"{int(planned.sum())} planned plans", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return figures.save(fig, "translation_joint")


def _held_out_translation_lines(r: dict) -> list[str]:
    """Calibrated ZMTEP plans against their predicted success, per category, and their cost
    against the uncalibrated plans on the same trials."""
    if "predicted_success" not in r:
        return []
    rows = []
    for category in sorted(set(r["category"])):
        m = (r["category"] == category) & r["calibrated_planned"].astype(bool)
        observed = rate(r["calibrated_succeeded"][m].astype(bool))
        predicted = float(np.mean(r["predicted_success"][m])) if m.any() else np.nan
        both = m & r["planned"].astype(bool)
        rotation = np.fmax(r["relative_rotation_deg_1"], r["relative_rotation_deg_2"])
        rows.append(
            [
                category.replace("_", " "),
                int(m.sum()),
                f"{predicted:.4f}" if m.any() else "—",
                str(observed) if m.any() else "—",
                consistency_cell(observed, predicted),
                rate_cell(rotation[both] <= PLAN_MAX_ROTATION_DEG),
                mean_pair(r, ("calibrated_translation_error_mm", "translation_error_mm"), both),
                mean_pair(r, ("calibrated_n_pushes", "n_pushes"), both),
            ]
        )
    head = ["category", "N planned", "predicted success (mean)", "observed success (95% CI)"]
    head += ["consistent", "uncalibrated success", "error to target mm cal / uncal"]
    head += ["pushes cal / uncal"]
    return [
        "## Held-out validation",
        "",
        "ZMTEP plans ranked by calibrated success (as `evtjax translate --calibration`) "
        "against the uncalibrated plans on the same trials. Success: every push of the plan "
        "turned at most 2° relative to the pusher; predicted: 1 − the sum of the plan's "
        "per-push failure bounds; consistent: the observed rate's two-sided 95% "
        "Clopper–Pearson interval reaches the prediction.",
        "",
        *markdown_table(head, rows),
    ]


def _asynchrony_table(r: dict, planned: np.ndarray) -> list[str]:
    """Errors per commanded finger asynchrony (the paper's main error source), where a study
    varies it."""
    column = r.get("planner_asynchrony_mm")
    if column is None or len(set(column[planned])) < 2:
        return []
    rows = []
    for value in sorted(set(column[planned])):
        m = planned & (column == value)
        rel_r = np.concatenate([r["relative_rotation_deg_1"][m], r["relative_rotation_deg_2"][m]])
        cells = [f"{value:g}"]
        for values in (rel_r, r["translation_error_mm"][m], r["rotation_error_deg"][m]):
            mean, std, n = mean_std(values)
            cells.append(f"{mean:.2f} ± {std:.2f} (N={n})")
        rows.append(cells)
    head = ["finger asynchrony mm", "relative rotation deg", "error to target mm", "rotation deg"]
    return ["", "### By finger asynchrony (finger 1 touches this much later)", ""] + (
        markdown_table(head, rows)
    )
