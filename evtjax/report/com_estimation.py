"""The com_estimation report: Algorithm 1 and the baselines per method, category and friction
(final error and containment, Fig. 13), why the CoM was lost, the error against the number of
pushes (Fig. 12), the final regions (Fig. 14) and the calibrated run's held-out validation."""

from __future__ import annotations

import json

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from evtjax.experiments.com_estimation import CALIBRATED, LOSS_CAUSES
from evtjax.objects import load_library
from evtjax.report.figures import FigureDir, draw_outline
from evtjax.report.markdown import (
    ASSUMPTIONS,
    consistency_cell,
    held_row,
    markdown_table,
    mean_pair,
    method_name,
    rate_cell,
)
from evtjax.stats import mean_std, rate


def guarantees(r: dict) -> list[list[str]]:
    rows = []
    for method in _methods(r):
        if f"{method}_ever_lost" not in r:
            continue  # a point estimate (QP-uniform, PushNet) claims no region
        consistent = ~r[f"{method}_inconsistent"].astype(bool)
        condition = f"every push: {ASSUMPTIONS}; trials whose observations stayed consistent"
        if method == "evt1":
            # C_p is claimed only where it is sound; a loss below its range is not a violation.
            consistent &= r[f"{method}_lost_cause"] != "evt1_alpha"
            condition += "; C_p sound at each push (alpha >= delta − theta_e)"
        rows.append(
            held_row(
                f"{method_name(method)}: true CoM in the region after every push",
                ~r[f"{method}_ever_lost"].astype(bool)[consistent],
                condition,
            )
        )
    return rows


def _rate_or_dash(r: dict, column: str, mask: np.ndarray) -> str:
    """A rate cell for a boolean column, '—' where the method has no such outcome (the QP
    baselines keep no region)."""
    return rate_cell(r[column][mask].astype(bool)) if column in r else "—"


def _methods(results: dict) -> list[str]:
    """Algorithm 1's and the baselines' column prefixes; the calibrated run has its own section
    (Held-out validation), since a chunk whose target was refused leaves its columns blank."""
    found = [k[: -len("_n_pushes")] for k in results if k.endswith("_n_pushes")]
    return [m for m in found if m not in (CALIBRATED, "calibrated")]


def section(results: dict, valid: np.ndarray, figures: FigureDir) -> list[str]:
    """Fig. 12 (error against pushes), Fig. 13 (final error per category and friction), Fig. 14
    (region overlays), and containment of the true CoM."""
    r = {k: np.asarray(v)[valid] for k, v in results.items()}
    methods = _methods(r)
    return [
        *_final_error_lines(r, methods),
        *_final_error_chart(r, methods, figures),
        *_loss_cause_lines(r, methods),
        *_error_against_pushes(r, methods, figures),
        *_final_regions(r, methods, figures),
        *_held_out_com_lines(r),
    ]


def _friction_levels(r: dict) -> np.ndarray:
    """(n,) each trial's friction setting, as the paper splits them (high and low, Fig. 13)."""
    return np.where(r["true_mu_p"] >= 0.5, "high (mu_p >= 0.5)", "low (mu_p < 0.5)")


def _final_error_chart(r: dict, methods: list[str], figures: FigureDir) -> list[str]:
    """Fig. 13: each method's error after the last push (mean ± std over the trials) per
    object category, one panel per friction setting."""
    friction = _friction_levels(r)
    levels = sorted(set(friction))
    categories = sorted(set(r["category"]))
    if not methods or not levels:
        return []
    fig, axes = plt.subplots(
        1, len(levels), figsize=(max(4.8 * len(levels), 6.5), 4.5), squeeze=False, sharey=True
    )
    x = np.arange(len(categories))
    width = 0.8 / len(methods)
    for ax, level in zip(axes[0], levels, strict=True):
        for j, method in enumerate(methods):
            cells = [
                mean_std(r[f"{method}_error_mm"][(r["category"] == c) & (friction == level)])
                for c in categories
            ]
            ax.bar(
                x + (j - (len(methods) - 1) / 2) * width,
                [c[0] for c in cells],
                width,
                yerr=[c[1] for c in cells],
                capsize=3,
                label=method_name(method),
            )
        ax.set_xticks(x, [c.replace("_", " ") for c in categories], fontsize=8)
        ax.set_xlabel("object category")
        ax.set_ylabel("CoM error after the last push (mm), mean ± std")
        ax.set_title(f"friction {level}, N = {int((friction == level).sum())}", fontsize=10)
        ax.legend(fontsize=8)
    fig.tight_layout()
    name = figures.save(fig, "final_error_per_category")
    return [
        "Fig. 13's counterpart: the error after the last push per category and friction "
        "setting (bars: mean, whiskers: one standard deviation over the trials).",
        "",
        f"![final error per category and friction (Fig. 13)]({name})",
        "",
    ]


def _final_error_lines(r: dict, methods: list[str]) -> list[str]:
    """Per method, category and friction level: the final error, containment of the true CoM
    and the pushes spent (Fig. 13)."""
    friction = _friction_levels(r)
    lines = ["## Final estimation error and containment of the true CoM", ""]
    rows = []
    for method in methods:
        for category in sorted(set(r["category"])):
            for level in sorted(set(friction)):
                m = (r["category"] == category) & (friction == level)
                if not m.any():
                    continue
                mean, std, n = mean_std(r[f"{method}_error_mm"][m])
                # Inconsistent trials (an update would have emptied the region) are counted
                # apart: their containment says nothing about the rules.
                bad = f"{method}_inconsistent"
                consistent = m & ~r[bad].astype(bool) if bad in r else m
                rows.append(
                    [
                        f"{method_name(method)} (`{method}`)",
                        category.replace("_", " "),
                        level,
                        n,
                        f"{mean:.2f} ± {std:.2f}",
                        _rate_or_dash(r, f"{method}_contained", consistent),
                        _rate_or_dash(r, f"{method}_ever_lost", consistent),
                        _rate_or_dash(r, bad, m),
                        f"{np.mean(r[f'{method}_n_pushes'][m]):.1f}",
                    ]
                )
    return lines + markdown_table(
        [
            "method",
            "category",
            "friction",
            "N",
            "error mm (mean ± std)",
            "CoM in final region",
            "CoM lost at some push",
            "inconsistent",
            "pushes",
        ],
        rows,
    )


def _mean_interval(values: np.ndarray) -> tuple[float, float, float]:
    """The mean and its two-sided 95% interval (Student t over the trials; the mean alone for
    one trial)."""
    from scipy import stats as scipy_stats

    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return np.nan, np.nan, np.nan
    mean = float(np.mean(values))
    if values.size == 1:
        return mean, mean, mean
    half = scipy_stats.t.ppf(0.975, values.size - 1) * np.std(values, ddof=1)
    half /= np.sqrt(values.size)
    return mean, mean - half, mean + half


def _error_against_pushes(r: dict, methods: list[str], figures: FigureDir) -> list[str]:
    """Fig. 12: the mean error after each number of pushes per method, with the 95% interval of
    the mean, beside the guess of the outline's centroid (the origin of O)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    n = len(r["object"])
    for method in methods:
        steps = sorted(int(k.rsplit("_", 1)[1]) for k in r if k.startswith(f"{method}_error_mm_"))
        series = [r[f"{method}_initial_error_mm"]] + [r[f"{method}_error_mm_{t}"] for t in steps]
        stats = np.array([_mean_interval(s) for s in series])
        x = np.arange(len(series))
        ax.plot(x, stats[:, 0], "o-", label=method_name(method))
        ax.fill_between(x, stats[:, 1], stats[:, 2], alpha=0.15)
    centroid = np.hypot(r["com_x_mm"], r["com_y_mm"])
    ax.axhline(
        float(np.mean(centroid)),
        color="0.4",
        ls="--",
        lw=1,
        label="guess: the outline's centroid",
    )
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("number of pushes (0: before the first)")
    ax.set_ylabel("CoM error (mm), mean and 95% CI")
    ax.set_title(f"N = {n} trials", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    name = figures.save(fig, "error_vs_pushes")
    return [
        "## Error against the number of pushes (Fig. 12)",
        "",
        "Push 0 is each method's estimate before any push (for EVT-CoM the centroid of the "
        "region it starts from, the convex hull). An error can rise over the first pushes: the "
        "region's centroid moves as the region is cut, and a cut that keeps the CoM may still "
        "move the centroid away from it. Bands: the 95% interval of the mean (Student t over "
        "the trials).",
        "",
        f"![error vs pushes]({name})",
        "",
    ]


def _final_regions(r: dict, methods: list[str], figures: FigureDir) -> list[str]:
    """Fig. 14: the final regions of the first method that keeps them, first three trials per
    object, with the true CoMs; nothing when no method keeps a region."""
    library = load_library()
    objects = sorted(set(r["object"]))
    method = next((m for m in methods if f"{m}_region_mm" in r), None)
    if method is None:
        return []
    cols = min(5, len(objects))
    rows_n = int(np.ceil(len(objects) / cols))
    fig, axes = plt.subplots(
        rows_n, cols, figsize=(max(3.2 * cols, 6.5), 3.2 * rows_n + 0.9), squeeze=False
    )
    for ax, name in zip(axes.flat, objects, strict=False):
        spec = library[name]
        draw_outline(ax, spec)
        m = r["object"] == name
        first = np.flatnonzero(m)[:3]
        for i in first:
            ring = np.asarray(json.loads(r[f"{method}_region_mm"][i]))
            if len(ring):
                ax.fill(ring[:, 0], ring[:, 1], color="tab:green", alpha=0.25, lw=0)
            ax.plot(r["com_x_mm"][i], r["com_y_mm"][i], "o", color="tab:green", mec="k", ms=5)
        ax.set_title(f"{name} (N = {int(m.sum())}, first {len(first)} drawn)", fontsize=9)
    for ax in axes.flat[len(objects) :]:
        ax.axis("off")
    fig.tight_layout(rect=(0, 0.6 / (3.2 * rows_n + 0.9), 1, 1))
    fig.legend(handles=_region_legend(method), loc="lower center", ncol=3, fontsize=7)
    name = figures.save(fig, "regions")
    return [
        f"## Final CoM regions ({method}, first three trials per object; dots: true CoM; Fig. 14)",
        "",
        f"![regions]({name})",
        "",
    ]


def _region_legend(method: str) -> list:
    """What the regions figure draws, for its legend."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [
        Patch(color="tab:green", alpha=0.25, label=f"final CoM region ({method_name(method)})"),
        Line2D([], [], marker="o", ls="", color="tab:green", mec="k", label="true CoM"),
        Line2D([], [], marker="+", ls="", color="k", ms=8, label="origin of O (area centroid)"),
        Line2D([], [], ls="--", color="0.6", label="convex hull"),
        Line2D([], [], color="black", label="straight edge"),
        Line2D([], [], color="tab:blue", label="curved edge"),
    ]


def _held_out_com_lines(r: dict) -> list[str]:
    """Calibrated Algorithm 1 against its prediction, per category and target, and its cost
    against the uncalibrated run on the same trials (same execution errors)."""
    if "predicted_containment" not in r:
        return []
    base = "evt" if "evt_n_pushes" in r else "evt1"
    pair = [(f"{CALIBRATED}_{c}", f"{base}_{c}") for c in ("error_mm", "area_mm2", "n_pushes")]
    rows, refused = [], sorted(set(r["calibration_refused"]) - {""})
    for category in sorted(set(r["category"])):
        for target in sorted(set(r["target_containment"])):
            cond = (r["category"] == category) & (r["target_containment"] == target)
            m = cond & (r["calibration_refused"] == "")
            observed = rate(r[f"{CALIBRATED}_contained"][m].astype(bool))
            predicted = float(np.mean(r["predicted_containment"][m])) if m.any() else np.nan
            rows.append(
                [
                    category.replace("_", " "),
                    f"{target:g}",
                    int(m.sum()),
                    int((cond & ~m).sum()),
                    f"{predicted:.4f}" if m.any() else "—",
                    str(observed) if m.any() else "—",
                    consistency_cell(observed, predicted),
                    rate_cell(r[f"{base}_contained"][m].astype(bool)),
                    mean_pair(r, pair[0], m),
                    mean_pair(r, pair[1], m, "{:.0f}"),
                    mean_pair(r, pair[2], m),
                ]
            )
    head = ["category", "target", "N", "refused", "predicted containment (mean)"]
    head += ["observed containment (95% CI)", "consistent", f"{base} (uncalibrated) containment"]
    head += ["error mm cal / uncal", "area mm2 cal / uncal", "pushes cal / uncal"]
    lines = [
        "## Held-out validation",
        "",
        f"Algorithm 1 calibrated (calibration file sha256 `{r['calibration_sha256'][0][:12]}…`, "
        f"schedule `{r['calibrated_schedule'][0] or 'refused'}` in the first trial) against the uncalibrated `{base}` on the same trials. Predicted: "
        "1 − the sum of the per-push upper bounds over the pushes made (a lower bound on the "
        "containment); consistent: the observed rate's two-sided 95% Clopper–Pearson interval "
        "reaches the prediction (not wholly below it).",
        "",
        *markdown_table(head, rows),
    ]
    if refused:
        lines += ["Refused by the calibration file (no calibrated run on those trials):", ""]
        lines += [f"- {reason}" for reason in refused] + [""]
    return lines


def _loss_cause_lines(r: dict, methods: list[str]) -> list[str]:
    """Why the true CoM was first cut away (com_estimation.loss_causes), per method and category,
    with the pushes that touched two walls at once and the undecided (translation) pushes."""
    methods = [m for m in methods if f"{m}_lost_cause" in r]
    if not methods:
        return []
    rows = []
    for method in methods:
        for category in sorted(set(r["category"])):
            m = r["category"] == category
            cause = r[f"{method}_lost_cause"][m]
            pushes = r[f"{method}_n_pushes"][m].sum()
            rows.append(
                [
                    f"{method_name(method)} (`{method}`)",
                    category.replace("_", " "),
                    int(np.sum(cause != "")),
                    *[int(np.sum(cause == c)) for c in LOSS_CAUSES],
                    f"{int(r[f'{method}_multi_contact_pushes'][m].sum())}/{int(pushes)}",
                    f"{int(r[f'{method}_undecided_pushes'][m].sum())}/{int(pushes)}",
                ]
            )
    return [
        "## Why the CoM was lost (first push that cut it away)",
        "",
        "multi contact: the finger touched two walls at once; sense against MVT: the observed "
        "sense differs from the MVT's vote on the true CoM, friction and normal (the simulator, "
        "or theta_PT); normal outside bound: the true normal at the actual contact was outside "
        "[n_r, n_l] (perception); EVT 1 alpha: C_p used below its sound range; unexplained: "
        "none of these (a failure of the rule).",
        "",
        *markdown_table(
            [
                "method",
                "category",
                "trials lost",
                *[c.replace("_", " ") for c in LOSS_CAUSES],
                "multi-contact pushes",
                "undecided pushes",
            ],
            rows,
        ),
    ]
