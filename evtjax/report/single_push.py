"""The single_push report: each update's containment of the true CoM, per variant, category and
delta − alpha; the observed sense against the MVT; EVT 2; and why each failure happened."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from evtjax.experiments.single_push import (
    FAILURE_CAUSES,
    SLOW_SPEED_MM_S,
    unexplained_failures,
)
from evtjax.objects import load_library
from evtjax.report.causes import (
    ANIMATIONS,
    cause_rows,
    failure_animation_name,
    listed_lines,
    push_command,
)
from evtjax.report.figures import FigureDir
from evtjax.report.markdown import ASSUMPTIONS, bin_floor, held_row, markdown_table, rate_cell
from evtjax.report.settings import study_value
from evtjax.sim.config import MUJOCO_ENGINES
from evtjax.stats import rate


def guarantees(r: dict) -> list[list[str]]:
    alpha, dma = r["alpha_deg"], r["delta_minus_alpha_deg"]
    sound = r["evt1_sound"].astype(bool) if "evt1_sound" in r else alpha > dma + alpha
    decided = r["sense"] != 0
    inside = r["push_inside_cone"].astype(bool)

    def causes(kind: str, among: np.ndarray) -> np.ndarray | None:
        """The failure causes of `kind` among the trials a guarantee counts (older tables may
        have none)."""
        return r[f"cause_{kind}"][among] if f"cause_{kind}" in r else None

    everyone = np.ones(len(inside), bool)
    rows = [
        held_row(
            "EVT 1 with +C_n: one update keeps the true CoM",
            r["kept_band"].astype(bool),
            f"any friction; {ASSUMPTIONS}",
            causes("band", everyone),
        ),
        held_row(
            "EVT 1 with C_p: one update keeps the true CoM",
            r["kept_evt1"].astype(bool)[sound],
            "alpha >= delta − theta_e (plus the angle phi of a push commanded off the estimated "
            "normal); " + ASSUMPTIONS,
            causes("evt1", sound),
        ),
        held_row(
            "MVT: the observed sense is the vote's",
            (r["sense"] == r["mvt_sense"])[decided & inside],
            "push inside the true friction cone, rotation beyond theta_PT",
            causes("mvt", decided & inside),
        ),
    ]
    if np.isfinite(r["dtheta_deg"]).any():
        library = load_library()
        straight = np.array(
            [library[o].edges[e].straight for o, e in zip(r["object"], r["edge"], strict=True)]
        )
        both = decided & (r["initial_sense"] != 0) & inside & straight
        rows.append(
            held_row(
                "EVT 2: the final sense is the initial sense",
                (r["initial_sense"] == r["sense"])[both],
                "straight edge, push inside the friction cone, both senses decided",
                causes("evt2", both),
            )
        )
    return rows


def section(results: dict, valid: np.ndarray, figures: FigureDir) -> list[str]:
    """Containment of the true CoM after one push, per variant, category and delta - alpha."""
    r = {k: np.asarray(v)[valid] for k, v in results.items()}
    cut_band = ~r["kept_band"].astype(bool)
    cut_evt1 = ~r["kept_evt1"].astype(bool)
    return [
        *_cut_per_category_lines(r, cut_band, cut_evt1),
        *_failure_against_delta_minus_alpha(r, cut_band, cut_evt1, figures),
        *_sense_against_mvt_lines(r),
        *evt2_lines(r),
        *why_it_failed_lines(r, figures),
    ]


# The failure kinds single_push assigns causes to, with their column headers.
_FAILURE_KINDS = {
    "band": "band (+C_n) cuts",
    "evt1": "EVT 1 (C_p) cuts",
    "evt2": "EVT 2: sense changed",
    "mvt": "MVT: sense against the vote",
}


def why_it_failed_lines(r: dict, figures: FigureDir | None = None, listed: int = 20) -> list[str]:
    """Why each failure happened (single_push.failure_causes), per kind: the cause's share of
    the failures, and up to `listed` unexplained ones (no assumption broken, and the quasi-static
    rerun failed too or the departure has no name), each with the `evtjax push` command that
    reruns it and, where `evtjax report --animate` drew it into the figures' folder, a link to
    its animation."""
    kinds = [k for k in _FAILURE_KINDS if f"cause_{k}" in r]
    if not kinds:
        return []
    columns = [r[f"cause_{k}"] for k in kinds]
    lines = [
        "## Why it failed (each failure, by cause)",
        "",
        "Assumptions first, in this order; `physics_*`: the same push on the quasi-static engine "
        "did not fail, and the MuJoCo rollout shows the departure (slip, the finger's or the "
        "ground's contact unloaded; `physics_speed`: the same push at "
        f"{SLOW_SPEED_MM_S:g} mm/s on native MuJoCo did not fail, so the slider's dynamics at "
        "the drawn speed, which the quasi-static theorems leave out, decided it); "
        "`physics_unnamed` and `unexplained` count as unexplained.",
        "",
    ]
    if not any((c != "").any() for c in columns):
        return lines + ["Nothing failed.", ""]
    present = [c for c in FAILURE_CAUSES if any((col == c).any() for col in columns)]
    rows = cause_rows(tuple(dict.fromkeys([*present, "unexplained"])), columns)
    lines += markdown_table(["cause", *[_FAILURE_KINDS[k] for k in kinds]], rows)
    unexplained = unexplained_failures(r)
    shown = unexplained[:listed]
    commands = [push_command(r, i) for i in shown]
    notes = [_watch(r, i, figures) for i in shown]
    lines += listed_lines("Unexplained failures", commands, unexplained.size, listed, notes)
    if len(shown) and not any(notes):
        lines += [
            "To watch them: `evtjax report DIR --animate N` draws the first N into "
            f"`{ANIMATIONS}/` and links them here; or add `--animate FILE.gif` to a command.",
            "",
        ]
    return lines


def _watch(r: dict, i: int, figures: FigureDir | None) -> str:
    """' ([watch](animations/....gif))' where trial i's animation exists, else ''."""
    if figures is None:
        return ""
    name = failure_animation_name(r, i)
    return f" ([watch]({name}))" if (figures.path / name).is_file() else ""


def _cut_per_category_lines(r: dict, cut_band: np.ndarray, cut_evt1: np.ndarray) -> list[str]:
    """How often each update cut the true CoM away, per category and (for C_p) alpha range,
    and among the pushes that touched more than once."""
    alpha, dma = r["alpha_deg"], r["delta_minus_alpha_deg"]
    delta = dma + alpha
    provable = r["evt1_provable"].astype(bool)
    # Older results have no evt1_sound column: alpha > delta is the old middle bin's lower end.
    sound = r["evt1_sound"].astype(bool) if "evt1_sound" in r else alpha > delta
    lines = ["## CoM cut away by one update (failure of the guarantee)", ""]
    lines += [
        "An observed translation (|dtheta| <= theta_PT) is undecided and cuts nothing, so it "
        "never counts as a cut. C_p is sound for alpha >= delta − theta_e; EVT 1 as the paper "
        "states it needs alpha > delta + theta_e (both plus |phi| for a push commanded phi off "
        "the estimated normal).",
        "",
    ]
    rows = []
    for category in [*sorted(set(r["category"])), None]:
        m = np.ones(len(alpha), bool) if category is None else r["category"] == category
        rows.append(
            [
                "**all**" if category is None else category.replace("_", " "),
                rate_cell(cut_band[m]),
                rate_cell(cut_evt1[m & provable]),
                rate_cell(cut_evt1[m & sound & ~provable]),
                rate_cell(cut_evt1[m & ~sound]),
            ]
        )
    lines += markdown_table(
        [
            "category",
            "band (+C_n), any alpha",
            "EVT 1 (C_p), alpha > delta + theta_e",
            "EVT 1, delta − theta_e <= alpha <= delta + theta_e",
            "EVT 1, alpha < delta − theta_e",
        ],
        rows,
    )
    if "finger_contacts" in r:
        multi = r["finger_contacts"] > 1
        lines += [
            f"Pushes with more than one finger contact at once (the MVT assumes one): "
            f"{rate_cell(multi)}; CoM cut among them: band {rate_cell(cut_band[multi])}, "
            f"EVT 1 {rate_cell(cut_evt1[multi])}.",
        ]
    return lines + [""]


def _failure_against_delta_minus_alpha(
    r: dict, cut_band: np.ndarray, cut_evt1: np.ndarray, figures: FigureDir
) -> list[str]:
    """The failure rates in 2 deg bins of delta - alpha: a table and its figure."""
    width = 2.0
    binned = bin_floor(r["delta_minus_alpha_deg"], width)
    rows, xs, band_rates, evt1_rates = [], [], [], []
    for b in np.unique(binned):
        m = binned == b
        rows.append(
            [
                f"[{b:+.0f}, {b + width:+.0f})",
                int(m.sum()),
                rate_cell(cut_band[m]),
                rate_cell(cut_evt1[m]),
            ]
        )
        xs.append(b + width / 2)
        band_rates.append(rate(cut_band[m]))
        evt1_rates.append(rate(cut_evt1[m]))
    lines = ["## Failure rate against delta − alpha (degrees)", ""]
    lines += markdown_table(["delta − alpha (deg)", "trials", "band (+C_n)", "EVT 1 (C_p)"], rows)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    variants = ((band_rates, "EVT-CoM +C_n (band)", -0.15), (evt1_rates, "EVT-CoM C_p", 0.15))
    for rates, label, shift in variants:
        x = np.asarray(xs) + shift
        y = np.array([q.value for q in rates])
        err = np.array([[q.value - q.low for q in rates], [q.high - q.value for q in rates]])
        ax.errorbar(x, 100 * y, yerr=100 * err, fmt="o-", capsize=3, label=label)
    ax.axvline(0, color="0.6", ls="--", lw=1, label="delta = alpha")
    theta_e = np.unique(np.asarray(r.get("assumed_theta_e_deg", []), float))
    if not theta_e.size:  # a constant: not a column, but a value of the study
        theta_e = np.array([study_value(figures.path, "assumed.theta_e_deg")], float)
    for i, t in enumerate(theta_e[np.isfinite(theta_e)][:3]):
        ax.axvline(
            t,
            color="tab:red",
            ls=":",
            lw=1.4,
            label="delta − alpha = theta_e: C_p sound to the left" if i == 0 else None,
        )
    ax.set_xlabel("delta − alpha (deg): normal error bound minus friction half-angle")
    ax.set_ylabel("CoM cut away (% of pushes, 95% CI)")
    ax.set_title(f"One update per push, N = {len(binned)} pushes in {width:g}° bins", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    name = figures.save(fig, "failure_vs_delta_minus_alpha")
    return lines + [f"![failure rate against delta - alpha]({name})", ""]


def _sense_against_mvt_lines(r: dict) -> list[str]:
    """How often the observed sense agrees with the MVT's vote on the true quantities, pushes
    inside and outside the friction cone, and how often the same pushes' senses on the
    quasi-static engine do (single_push reruns a MuJoCo study's pushes there)."""
    decided = r["sense"] != 0
    inside = r["push_inside_cone"].astype(bool)
    rerun = "qs_sense" in r and r["physics_engine"][0] in MUJOCO_ENGINES
    rows = []
    for label, where in (("inside", inside), ("outside", ~inside)):
        m = decided & where
        row = [
            f"{label} the friction cone",
            int(m.sum()),
            rate_cell(r["sense"][m] == r["mvt_sense"][m]),
        ]
        if rerun:
            qs = m & (r["qs_sense"] != 0)
            row.append(rate_cell(r["qs_sense"][qs] == r["mvt_sense"][qs]))
        rows.append(row)
    header = ["push direction", "decided pushes", "agree with the MVT"]
    if rerun:
        header.append("quasi-static rerun agrees with the MVT")
    lines = ["## Observed sense against the MVT's prediction (true friction, normal, contact)", ""]
    return lines + markdown_table(header, rows)


def evt2_lines(r: dict) -> list[str]:
    """EVT 2: how often the final sense differs from the initial one, polygonal against curved
    edges, pushes inside and outside the friction cone, per mu_p range."""
    if not np.isfinite(r["dtheta_deg"]).any():
        return []  # the ideal MVT engine has no motion to compare
    library = load_library()
    straight = np.array(
        [library[o].edges[e].straight for o, e in zip(r["object"], r["edge"], strict=True)]
    )
    decided = (r["initial_sense"] != 0) & (r["sense"] != 0)
    flipped = r["initial_sense"] != r["sense"]
    inside = r["push_inside_cone"].astype(bool)
    mu = r["true_mu_p"]
    values = np.unique(mu)
    if len(values) <= 6:  # a grid: one row per value
        groups = [(f"{v:g}", mu == v) for v in values]
    else:  # terciles, half-open
        q = np.quantile(mu, [0, 1 / 3, 2 / 3, 1])
        groups = [
            (f"[{lo:.2f}, {hi:.2f})", (mu >= lo) & ((mu < hi) | (hi == q[-1])))
            for lo, hi in zip(q[:-1], q[1:], strict=True)
        ]
    rows = []
    for edge_name, e_mask in (("straight", straight), ("curved", ~straight)):
        for cone_name, c_mask in (("inside", inside), ("outside", ~inside)):
            for label, mu_mask in groups:
                m = decided & e_mask & c_mask & mu_mask
                if m.any():
                    rows.append([edge_name, cone_name, label, rate_cell(flipped[m])])
    lines = [
        "## EVT 2: final sense of rotation differs from the initial sense",
        "",
        "Initial sense over the first 2 mm of finger travel; final from the rotation at rest "
        "(beyond theta_PT); pushes where either is undecided are left out.",
        "",
    ]
    return lines + markdown_table(
        ["contact edge", "push vs friction cone", "mu_p", "sense changed"], rows
    )
