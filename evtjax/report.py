"""Figures and Markdown reports. Everything drawn is in the object frame O, in millimetres."""

from __future__ import annotations

import json
import os
import platform
import re
import sys
from datetime import datetime
from pathlib import Path

import matplotlib

# Reports are written to files, never shown; a script that has chosen its backend keeps it.
if "matplotlib.pyplot" not in sys.modules:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from evtjax import region as region_ops  # noqa: E402
from evtjax.calibrated import PLAN_MAX_ROTATION_DEG  # noqa: E402
from evtjax.errors import EvtjaxError  # noqa: E402
from evtjax.experiments.com_estimation import CALIBRATED, LOSS_CAUSES  # noqa: E402
from evtjax.experiments.single_push import (  # noqa: E402
    FAILURE_CAUSES,
    SLIP_MM,
    UNEXPLAINED_CAUSES,
)
from evtjax.experiments.zmtep import (  # noqa: E402
    ASYNCHRONY_MM,
    JAW_BOUNCE_MM,
    ZMTEP_CAUSES,
)
from evtjax.objects import ObjectSpec, load_library  # noqa: E402
from evtjax.stats import Rate, mean_std, rate  # noqa: E402
from evtjax.study.store import (  # noqa: E402
    MANIFEST,
    SUITE,
    _atomic_write_bytes,
    check_existing_dir,
    locked,
    read_manifest,
    read_results,
    read_suite_index,
    verify_store,
)
from evtjax.zmtep.planner import TranslateConfig  # noqa: E402

CONFIG_COLOURS = {"A": "tab:green", "B": "tab:orange", "C": "tab:purple"}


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

# Resolution of the PNG figures (svg and pdf are vector; --plot picks the format by suffix).
PNG_DPI = 150


def method_name(method: str) -> str:
    return METHOD_NAMES.get(method, method)


def _savefig(fig, path: Path, dpi: int = PNG_DPI) -> None:
    """fig written to path, in the format its suffix names (.png, .svg, .pdf); a full disk or an
    unwritable folder is refused naming the file."""
    try:
        fig.savefig(path, dpi=dpi)
    except OSError as err:
        plt.close(fig)
        raise EvtjaxError(f"{path}: cannot write the figure ({err.strerror or err})") from None


def draw_outline(ax, spec: ObjectSpec, edge_ids: bool = False) -> None:
    """The outline (straight edges black, curved blue), its hull dashed, the origin of O."""
    outline = spec.outline * 1e3
    closed = np.vstack([outline, outline[:1]])
    hull = np.vstack([spec.hull, spec.hull[:1]]) * 1e3
    ax.plot(hull[:, 0], hull[:, 1], "--", color="0.6", lw=1, label="convex hull")
    straight = spec.segment_straight
    for v in range(len(outline)):
        colour = "black" if straight[v] else "tab:blue"
        ax.plot(closed[v : v + 2, 0], closed[v : v + 2, 1], color=colour, lw=1.6)
    ax.plot(0, 0, "k+", ms=10, label="origin of O (area centroid)")
    if edge_ids:
        for edge in spec.edges:
            members = np.flatnonzero(spec.segment_edge == edge.id)
            mid = members[len(members) // 2]
            a, b = closed[mid], closed[mid + 1]
            point = (a + b) / 2 if len(members) % 2 == 1 or len(members) == 1 else a
            tangent = (b - a) / max(np.linalg.norm(b - a), 1e-9)
            outward = np.array([tangent[1], -tangent[0]])
            x, y = point + 6 * outward
            ax.text(
                x,
                y,
                str(edge.id),
                ha="center",
                va="center",
                fontsize=8,
                color="black" if edge.straight else "tab:blue",
            )
    ax.set_aspect("equal")
    ax.margins(0.08)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")


def plot_object(spec: ObjectSpec, path: Path) -> None:
    """One object: outline, hull, edge ids, lead-block cells, configurations and their CoMs."""
    fig, ax = plt.subplots(figsize=(6, 5.5))
    draw_outline(ax, spec, edge_ids=True)
    half = spec.block_size[:2] * 1e3 / 2
    for i, (x, y) in enumerate(spec.cells * 1e3):
        ax.add_patch(
            plt.Rectangle(
                (x - half[0], y - half[1]), 2 * half[0], 2 * half[1], fill=False, ec="0.75", lw=0.8
            )
        )
        ax.text(x, y - half[1] + 2, str(i), ha="center", fontsize=6, color="0.5")
    for name, cells in sorted(spec.configs.items()):
        colour = CONFIG_COLOURS.get(name, "tab:red")
        xy = spec.cells[list(cells)] * 1e3
        ax.plot(xy[:, 0], xy[:, 1], "s", ms=7, mfc="none", mec=colour, mew=1.6)
        com = spec.mass_properties(name).com_xy * 1e3
        ax.plot(
            *com,
            "o",
            color=colour,
            ms=7,
            label=f"config {name}: CoM ({com[0]:.1f}, {com[1]:.1f}) mm",
        )
    ax.set_title(f"{spec.name} ({spec.category.replace('_', ' ')}), edge ids; curved in blue")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0, -0.12), ncol=2)
    fig.tight_layout()
    _savefig(fig, path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Study reports


def rate_cell(events: np.ndarray) -> str:
    """'k/n = p% (95% CI lo–hi%)'; never a bare 0%."""
    return str(rate(events)) if len(events) else "—"


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def write_report(out_dir: Path, fresh_parts: tuple[Path, ...] = ()) -> Path:
    """DIR/report.md with PNG figures beside it, from DIR/results.parquet and the manifest; for
    a suite (DIR/<part>/ study directories) the parts' reports one after the other.

    Holds the directory's lock, and reads only what the manifest lists after checking it (a
    damaged chunk is refused, naming the file), so the trial count is never wrong. For a suite,
    each part's report is rewritten unless it is in `fresh_parts` (just written by the caller).
    """
    out_dir = check_existing_dir(Path(out_dir), "study directory")
    with locked(out_dir, create=False):
        if not (out_dir / MANIFEST).exists() and (out_dir / SUITE).exists():
            return _write_suite_report(out_dir, fresh_parts)
        return _write_study_report(out_dir)


def _write_study_report(out_dir: Path) -> Path:
    manifest = verify_store(out_dir)
    results = read_results(out_dir)
    n = len(results["trial"])
    recorded = sum(manifest["chunks"][str(c)]["rows"] for c in manifest["chunks_done"])
    if n != recorded:  # verify_store makes this impossible; a wrong count must never be printed
        raise EvtjaxError(f"{out_dir / 'results.parquet'}: has {n} rows, {MANIFEST} {recorded}")
    done, total = len(manifest["chunks_done"]), manifest["n_chunks"]
    broken = np.asarray(results.get("broken", np.zeros(n, bool)), dtype=bool)
    lines = [
        f"# Study `{manifest['study_name']}`: {manifest['experiment']}",
        "",
        *headline_lines(manifest, results, ~broken),
        f"- study file: `{manifest['study_file']}` (sha256 `{manifest['study_sha256'][:16]}…`), seed {manifest['seed']}",
        f"- trials: {n} over {len(manifest['objects'])} objects; chunks done: {done} of {total}"
        + (
            ""
            if done == total
            else " (**incomplete**: the numbers below cover the finished chunks only)"
        ),
        f"- evtjax {manifest['versions'].get('evtjax')}, jax {manifest['versions'].get('jax')}, "
        f"mujoco {manifest['versions'].get('mujoco')}, devices: {', '.join(manifest['devices'])}",
        "- rates are given as k/n with their two-sided 95% Clopper–Pearson interval",
        "",
    ]
    lines += [
        f"**Broken rollouts** (NaN/inf or penetration over 2 mm; counted, excluded from the rates "
        f"below): {rate_cell(broken)}",
        "",
    ]
    lines += _contacts_held_lines(results, ~broken)
    section = REPORT_SECTIONS.get(manifest["experiment"])
    if section is not None:
        lines += section(results, ~broken, out_dir)
    return _write_text(out_dir / "report.md", "\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# The headline: each guarantee the study measured, under the condition it is claimed for


def _held_row(name: str, held: np.ndarray, condition: str) -> list[str]:
    """One guarantee: how often it held (k/n, 95% CI), its condition, holds or violated."""
    held = np.asarray(held, dtype=bool)
    if not held.size:
        return [name, "—", condition, "not tested (no trial met the condition)"]
    failed = int((~held).sum())
    verdict = "holds" if not failed else f"**violated** ({failed} of {held.size}; causes below)"
    return [name, str(rate(held)), condition, verdict]


_ASSUMPTIONS = (
    "true normal within delta of the estimate, contact within d_e, direction within theta_e"
)


def _single_push_guarantees(r: dict) -> list[list[str]]:
    alpha, dma = r["alpha_deg"], r["delta_minus_alpha_deg"]
    sound = r["evt1_sound"].astype(bool) if "evt1_sound" in r else alpha > dma + alpha
    decided = r["sense"] != 0
    inside = r["push_inside_cone"].astype(bool)
    rows = [
        _held_row(
            "EVT 1 with +C_n: one update keeps the true CoM",
            r["kept_band"].astype(bool),
            f"any friction; {_ASSUMPTIONS}",
        ),
        _held_row(
            "EVT 1 with C_p: one update keeps the true CoM",
            r["kept_evt1"].astype(bool)[sound],
            "alpha >= delta − theta_e (plus the angle phi of a push commanded off the estimated "
            "normal); " + _ASSUMPTIONS,
        ),
        _held_row(
            "MVT: the observed sense is the vote's",
            (r["sense"] == r["mvt_sense"])[decided & inside],
            "push inside the true friction cone, rotation beyond theta_PT",
        ),
    ]
    if np.isfinite(r["dtheta_deg"]).any():
        library = load_library()
        straight = np.array(
            [library[o].edges[e].straight for o, e in zip(r["object"], r["edge"], strict=True)]
        )
        both = decided & (r["initial_sense"] != 0) & inside & straight
        rows.append(
            _held_row(
                "EVT 2: the final sense is the initial sense",
                (r["initial_sense"] == r["sense"])[both],
                "straight edge, push inside the friction cone, both senses decided",
            )
        )
    return rows


def _com_estimation_guarantees(r: dict) -> list[list[str]]:
    rows = []
    for method in _methods(r):
        if f"{method}_ever_lost" not in r:
            continue  # a point estimate (QP-uniform, PushNet) claims no region
        consistent = ~r[f"{method}_inconsistent"].astype(bool)
        condition = f"every push: {_ASSUMPTIONS}; trials whose observations stayed consistent"
        if method == "evt1":
            # C_p is claimed only where it is sound; a loss below its range is not a violation.
            consistent &= r[f"{method}_lost_cause"] != "evt1_alpha"
            condition += "; C_p sound at each push (alpha >= delta − theta_e)"
        rows.append(
            _held_row(
                f"{method_name(method)}: true CoM in the region after every push",
                ~r[f"{method}_ever_lost"].astype(bool)[consistent],
                condition,
            )
        )
    return rows


def _friction_condition_guarantees(r: dict) -> list[list[str]]:
    m = r["planned"].astype(bool) & (r["alpha_over_delta"] >= 2)
    return [
        _held_row(
            "modified ZMTEP: a planned push translates (rotation within the threshold)",
            r["translated"].astype(bool)[m],
            "Eq. 5: alpha >= 2 delta at both contacts (alpha from the true friction)",
        )
    ]


def _translation_guarantees(r: dict) -> list[list[str]]:
    promised = r["planned"].astype(bool) & r["friction_condition_ok"].astype(bool)
    assumed = np.asarray(r.get("planner_assumed_mu_p", np.full(len(promised), np.nan)), float)
    known = np.isfinite(assumed)
    promised &= ~known | (r["true_mu_p"] >= assumed)
    failed = r["cause"] != "" if "cause" in r else np.zeros(len(promised), bool)
    promised |= failed
    return [
        _held_row(
            f"modified ZMTEP: every push of a plan within {PLAN_MAX_ROTATION_DEG:g}° relative "
            "rotation",
            ~failed[promised],
            "Eq. 5 at every push of the plan, true friction at least the assumed one",
        )
    ]


_GUARANTEES = {
    "single_push": _single_push_guarantees,
    "com_estimation": _com_estimation_guarantees,
    "friction_condition": _friction_condition_guarantees,
    "translation": _translation_guarantees,
}


def guarantee_rows(experiment: str, results: dict, valid: np.ndarray) -> list[list[str]]:
    """The headline table's rows for a study of `experiment` (broken rollouts left out)."""
    rows_of = _GUARANTEES.get(experiment)
    if rows_of is None or not valid.any():
        return []
    return rows_of({k: np.asarray(v)[valid] for k, v in results.items()})


GUARANTEE_HEADER = ["guarantee", "held (k/n, 95% CI)", "claimed when", "verdict"]


def _timestamp(text: str | None) -> datetime | None:
    try:
        return datetime.fromisoformat(text) if text else None
    except ValueError:
        return None


def run_time_text(manifest: dict) -> str:
    """The study's run time as the manifest records it: the chunks' own compute seconds where
    workers recorded them, and the wall time from its creation to its last update (which spans
    any pause between a run and its resumption)."""
    start, end = _timestamp(manifest.get("created")), _timestamp(manifest.get("updated"))
    parts = []
    if start and end:
        parts.append(
            f"{(end - start).total_seconds():.0f} s wall from the manifest's `created` "
            f"({manifest['created']}) to its last `updated` ({manifest['updated']}; a resumed "
            "run counts the pause)"
        )
    chunks = manifest.get("chunks", {}).values()
    compute = [c["compute_s"] for c in chunks if isinstance(c.get("compute_s"), (int, float))]
    if compute:
        parts.append(f"{sum(compute):.0f} s of chunk compute over {len(compute)} chunks")
    return "; ".join(parts) or "not recorded (the manifest has no timestamps)"


def machine_text(manifest: dict) -> str:
    """Where the study ran (the manifest's devices and the hosts its workers recorded), and the
    machine that wrote this report."""
    hosts = sorted({str(c["host"]) for c in manifest.get("chunks", {}).values() if c.get("host")})
    ran = f"devices {', '.join(manifest.get('devices', [])) or 'not recorded'}"
    if hosts:
        ran += f" on {', '.join(hosts)}"
    here = platform.processor() or platform.machine()
    return (
        f"{ran}; report written on {platform.node() or 'this machine'} ({platform.system()} "
        f"{here}, {os.cpu_count()} CPUs, Python {platform.python_version()})"
    )


def headline_lines(manifest: dict, results: dict, valid: np.ndarray) -> list[str]:
    """What a report opens with: the guarantees measured, the run time and the machine."""
    rows = guarantee_rows(manifest["experiment"], results, valid)
    lines = ["## Guarantees measured", ""]
    if rows:
        lines += markdown_table(GUARANTEE_HEADER, rows)
    else:
        lines += ["No guarantee of this experiment was tested (no valid trial).", ""]
    lines += [
        "The 95% interval is the two-sided Clopper–Pearson interval of the rate at which the "
        "guarantee held; broken rollouts are left out (counted below). A violation's causes are "
        "in the sections below.",
        "",
        f"- run time: {run_time_text(manifest)}",
        f"- machine: {machine_text(manifest)}",
        "",
    ]
    return lines


def _write_text(path: Path, text: str) -> Path:
    _atomic_write_bytes(path, text.encode())
    return path


def _write_suite_report(out_dir: Path, fresh_parts: tuple[Path, ...] = ()) -> Path:
    """The parts in the order of DIR/suite.json; a part not started yet, or without a finished
    chunk, gets a line saying so instead of refusing the whole report."""
    names = read_suite_index(out_dir)
    parts = [out_dir / n for n in names]
    lines = [f"# Suite `{out_dir.name}`: {len(parts)} studies", ""]
    lines += [f"- [{p.name}](#{p.name}) (`{p.name}/report.md`)" for p in parts] + [""]
    fresh = {Path(p).resolve() for p in fresh_parts}
    headline: list[list[str]] = []
    for part in parts:
        if not (part / MANIFEST).exists():
            lines += [f'<a id="{part.name}"></a>', f"## Study `{part.name}`: not started", ""]
            continue
        manifest = read_manifest(part)
        if not manifest["chunks_done"]:
            lines += [
                f'<a id="{part.name}"></a>',
                f"## Study `{part.name}`: {manifest['experiment']}",
                "",
                f"- trials: 0; chunks done: 0 of {manifest['n_chunks']} (**not started**)",
                "",
            ]
            continue
        report = part / "report.md"
        if part.resolve() not in fresh or not report.exists():
            write_report(part)
        headline += _part_headline_rows(part)
        text = report.read_text()
        text = re.sub(
            r"\]\(([^)#:/][^):]*\.png)\)", lambda m, d=part.name: f"]({d}/{m.group(1)})", text
        )
        text = text.replace("\n## ", "\n### ").replace(
            "# Study", f'<a id="{part.name}"></a>\n## Study', 1
        )
        lines += [text, ""]
    if headline:  # the guarantees of every part first, as a study's report opens
        top = ["## Guarantees measured (every part)", ""]
        top += markdown_table(["part", *GUARANTEE_HEADER], headline)
        lines[2:2] = top
    return _write_text(out_dir / "report.md", "\n".join(lines) + "\n")


def _part_headline_rows(part: Path) -> list[list[str]]:
    """A suite part's guarantee rows, each led by the part's name (linked to its section)."""
    manifest = read_manifest(part)
    results = read_results(part)
    broken = np.asarray(results.get("broken", np.zeros(len(results["trial"]), bool)), bool)
    rows = guarantee_rows(manifest["experiment"], results, ~broken)
    return [[f"[{part.name}](#{part.name})", *row] for row in rows]


def _bins(values: np.ndarray, width: float) -> np.ndarray:
    return np.floor(values / width) * width


def _contacts_held_lines(results: dict, valid: np.ndarray, held: float = 0.99) -> list[str]:
    """How well the simulated pushes held their contacts (issue 14): the pushes whose ground and
    finger contacts were both loaded in at least `held` of their in-push steps, and the 1st
    percentile and median of each fraction."""
    if "ground_contact_frac" not in results or not valid.any():
        return []
    ground = np.asarray(results["ground_contact_frac"], float)[valid]
    finger = np.asarray(results["finger_contact_frac"], float)[valid]
    both = (ground >= held) & (finger >= held)

    def spread(x):
        return f"1st percentile {np.percentile(x, 1):.3f}, median {np.median(x):.3f}"

    return [
        f"**Contacts held** (fraction of in-push steps with a loaded ground contact, >= 1% of the "
        f"load the ground carries (native MuJoCo: 50 times the slider's weight, "
        f"SolverConfig.ground_load_factor), and a loaded finger contact, >= 1% of the push's "
        f"mean): both >= "
        f"{held:g} in {rate_cell(both)} of the pushes; ground {spread(ground)}; finger "
        f"{spread(finger)}. What it means for the results: the theorems are proved in the "
        "quasi-static model, where both contacts hold throughout; a push whose contact let go "
        "for a while (the finger chattering while it slides, the slider hopping) is not that "
        "model's push, so a failure there is first compared with the same push on the "
        "quasi-static engine and, where that one did not fail, named a physics_* cause (see "
        '"Why it failed"), not a failure of the theory.',
        "",
    ]


def single_push_section(results: dict, valid: np.ndarray, out_dir: Path) -> list[str]:
    """Containment of the true CoM after one push, per variant, category and delta - alpha."""
    r = {k: np.asarray(v)[valid] for k, v in results.items()}
    cut_band = ~r["kept_band"].astype(bool)
    cut_evt1 = ~r["kept_evt1"].astype(bool)
    return [
        *_cut_per_category_lines(r, cut_band, cut_evt1),
        *_failure_against_delta_minus_alpha(r, cut_band, cut_evt1, out_dir),
        *_sense_against_mvt_lines(r),
        *evt2_lines(r),
        *_why_it_failed_lines(r),
    ]


# The failure kinds single_push assigns causes to, with their column headers.
_FAILURE_KINDS = {
    "band": "band (+C_n) cuts",
    "evt1": "EVT 1 (C_p) cuts",
    "evt2": "EVT 2: sense changed",
}


def _why_it_failed_lines(r: dict, listed: int = 20) -> list[str]:
    """Why each failure happened (single_push.failure_causes), per kind: the cause's share of
    the failures, and up to `listed` unexplained ones (no assumption broken, and the quasi-static
    rerun failed too or the departure has no name), each with the `evtjax push` command that
    reruns it."""
    kinds = [k for k in _FAILURE_KINDS if f"cause_{k}" in r]
    if not kinds:
        return []
    columns = [r[f"cause_{k}"] for k in kinds]
    lines = [
        "## Why it failed (each failure, by cause)",
        "",
        "Assumptions first, in this order; `physics_*`: the same push on the quasi-static engine "
        "did not fail, and the MuJoCo rollout shows the departure (slip, the finger's or the "
        "ground's contact unloaded); `physics_unnamed` and `unexplained` count as unexplained.",
        "",
    ]
    if not any((c != "").any() for c in columns):
        return lines + ["Nothing failed.", ""]
    present = [c for c in FAILURE_CAUSES if any((col == c).any() for col in columns)]
    rows = cause_rows(tuple(dict.fromkeys([*present, "unexplained"])), columns)
    lines += markdown_table(["cause", *[_FAILURE_KINDS[k] for k in kinds]], rows)
    unexplained = np.flatnonzero(
        np.any([np.isin(r[f"cause_{k}"], UNEXPLAINED_CAUSES) for k in kinds], axis=0)
    )
    return lines + _listed_lines(
        "Unexplained failures",
        [_push_command(r, i) for i in unexplained[:listed]],
        unexplained.size,
        listed,
    )


def cause_rows(causes: tuple[str, ...], columns: list[np.ndarray]) -> list[list[str]]:
    """One row per cause: its share of each column's failures (the entries other than ''), as
    k/n with the 95% interval."""
    return [[cause, *(rate_cell(c[c != ""] == cause) for c in columns)] for cause in causes]


def _listed_lines(title: str, commands: list[str], total: int, listed: int) -> list[str]:
    """'title (total; up to `listed` listed):' and one command a line; nothing for none."""
    if not total:
        return [""]
    return (
        ["", f"{title} ({total}; up to {listed} listed):", ""]
        + [f"- `{c}`" for c in commands]
        + [""]
    )


def _push_command(r: dict, i: int) -> str:
    """The `evtjax push` command that reruns trial i of a single_push table."""
    return " ".join(
        [
            f"evtjax push --object {r['object'][i]}",
            f"--contact-mm={r['actual_contact_x_mm'][i]:.3f},{r['actual_contact_y_mm'][i]:.3f}",
            f"--direction-deg={r['actual_direction_deg'][i]:.3f}",
            _true_flags(r, i),
        ]
    )


def _true_flags(r: dict, i: int) -> str:
    """The flags of trial i's true quantities and physics, as `evtjax push` takes them."""
    engine = str(r["physics_engine"][i])
    # The ideal engine simulates nothing: the quasi-static one is its physics.
    engine = "quasistatic" if engine == "mvt" else engine
    parts = [
        f"--com-mm={r['com_x_mm'][i]:.4f},{r['com_y_mm'][i]:.4f}",
        *([f"--config {r['block_config'][i]}"] if r["block_config"][i] else []),
        f"--mu-p {r['true_mu_p'][i]:.6f} --mu-g {r['true_mu_g'][i]:.6f}",
        f"--speed-mm-s {r['physics_speed_mm_s'][i]:g} --distance-mm {r['physics_distance_mm'][i]:g}",
        f"--pressure {r['physics_pressure'][i]}",
        f"--engine {engine}",
    ]
    if engine == "quasistatic" and "physics_limit_surface" in r:
        parts.append(f"--limit-surface {r['physics_limit_surface'][i]}")
    return " ".join(parts)


def _jaw_push_command(r: dict, i: int) -> str:
    """The `evtjax push --jaw-contact-mm` command that reruns trial i of a friction_condition
    table (its planned configuration push, on the study's engine)."""
    return " ".join(
        [
            f"evtjax push --object {r['object'][i]}",
            f"--contact-mm={r['contact_0_x_mm'][i]:.4f},{r['contact_0_y_mm'][i]:.4f}",
            f"--jaw-contact-mm={r['contact_1_x_mm'][i]:.4f},{r['contact_1_y_mm'][i]:.4f}",
            f"--direction-deg={r['direction_deg'][i]:.4f}",
            f"--asynchrony-mm={r['planner_asynchrony_mm'][i]:g}",
            _true_flags(r, i),
        ]
    )


def zmtep_why_lines(r: dict, what: str, commands, listed: int = 20) -> list[str]:
    """Why each ZMTEP failure happened (experiments.zmtep.failure_causes; `what` says what
    failed): each cause's share of the failures (broken rollouts included), the share no
    mechanism explains (physics_unnamed or unexplained), and up to `listed` of those with
    commands(i), the command that reruns failure i."""
    if "cause" not in r:
        return []
    cause = r["cause"]
    lines = [f"## Why it failed (each {what}, by cause)", ""]
    if not (cause != "").any():
        return lines + ["No such failure.", ""]
    lines += markdown_table(["cause", "failures"], cause_rows(ZMTEP_CAUSES, [cause]))
    open_ = np.isin(cause, ("physics_unnamed", "unexplained"))
    lines += [
        f"Unexplained (physics_unnamed or unexplained): {rate_cell(open_[cause != ''])}. "
        f"asynchrony_beyond: the fingers' touches more than {ASYNCHRONY_MM:g} mm of travel "
        "apart (the planner assumes 0); after it, the same plan rerun on the quasi-static "
        "engine translated and MuJoCo departed from it: jaw_bounce, touch asynchrony more than "
        f"{JAW_BOUNCE_MM:g} mm off the quasi-static one; contact_lost, a finger left its edge "
        f"mid-push; finger_slip, the contacts slid more than {SLIP_MM:g} mm further along their "
        "edges; physics_unnamed, none of these. unexplained: the quasi-static rerun rotated too.",
    ]
    index = np.flatnonzero(open_)
    return lines + _listed_lines(
        "Unexplained failures", [commands(i) for i in index[:listed]], index.size, listed
    )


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
    r: dict, cut_band: np.ndarray, cut_evt1: np.ndarray, out_dir: Path
) -> list[str]:
    """The failure rates in 2 deg bins of delta - alpha: a table and its figure."""
    width = 2.0
    bins = _bins(r["delta_minus_alpha_deg"], width)
    rows, xs, band_rates, evt1_rates = [], [], [], []
    for b in np.unique(bins):
        m = bins == b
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
        theta_e = np.array([_study_value(out_dir, "assumed.theta_e_deg")], float)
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
    ax.set_title(f"One update per push, N = {len(bins)} pushes in {width:g}° bins", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _savefig(fig, out_dir / "failure_vs_delta_minus_alpha.png")
    plt.close(fig)
    return lines + ["![failure rate against delta - alpha](failure_vs_delta_minus_alpha.png)", ""]


def _study_value(out_dir: Path, field: str):
    """A field's value in the study a directory ran (from the study file the manifest names),
    else that field's default in the experiment's schema (the file moved or changed)."""
    from evtjax.experiments.registry import EXPERIMENTS
    from evtjax.study.loading import load_studies

    manifest = read_manifest(out_dir)
    try:
        for study in load_studies(manifest["study_file"]):
            if study.name == manifest["study_name"] and field in study.values:
                return study.values[field]
    except (EvtjaxError, OSError, KeyError):
        pass
    return EXPERIMENTS[manifest["experiment"]].fields[field].default


def _sense_against_mvt_lines(r: dict) -> list[str]:
    """How often the observed sense agrees with the MVT's vote on the true quantities, pushes
    inside and outside the friction cone, and how often the same pushes' senses on the
    quasi-static engine do (single_push reruns a MuJoCo study's pushes there)."""
    decided = r["sense"] != 0
    inside = r["push_inside_cone"].astype(bool)
    rerun = "qs_sense" in r and r["physics_engine"][0] in ("mujoco", "mjx")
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


def _rate_or_dash(r: dict, column: str, mask: np.ndarray) -> str:
    """A rate cell for a boolean column, '—' where the method has no such outcome (the QP
    baselines keep no region)."""
    return rate_cell(r[column][mask].astype(bool)) if column in r else "—"


def _methods(results: dict) -> list[str]:
    """Algorithm 1's and the baselines' column prefixes; the calibrated run has its own section
    (Held-out validation), since a chunk whose target was refused leaves its columns blank."""
    found = [k[: -len("_n_pushes")] for k in results if k.endswith("_n_pushes")]
    return [m for m in found if m not in (CALIBRATED, "calibrated")]


def _consistency_cell(observed: Rate, predicted: float) -> str:
    """A prediction is violated when the observed rate's two-sided 95% interval lies wholly
    below it; otherwise consistent."""
    if observed.n == 0 or not np.isfinite(predicted):
        return "—"
    return "yes" if observed.high >= predicted else "**no** (violated)"


def _mean_pair(r: dict, columns: tuple[str, str], m, fmt: str = "{:.2f}") -> str:
    """'a / b': the means over `m` of two columns."""
    if not m.any():
        return "—"
    return " / ".join(fmt.format(np.mean(r[c][m])) for c in columns)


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
                    _consistency_cell(observed, predicted),
                    rate_cell(r[f"{base}_contained"][m].astype(bool)),
                    _mean_pair(r, pair[0], m),
                    _mean_pair(r, pair[1], m, "{:.0f}"),
                    _mean_pair(r, pair[2], m),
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


def com_estimation_section(results: dict, valid: np.ndarray, out_dir: Path) -> list[str]:
    """Fig. 12 (error against pushes), Fig. 13 (final error per category and friction), Fig. 14
    (region overlays), and containment of the true CoM."""
    r = {k: np.asarray(v)[valid] for k, v in results.items()}
    methods = _methods(r)
    return [
        *_final_error_lines(r, methods),
        *_loss_cause_lines(r, methods),
        *_error_against_pushes(r, methods, out_dir),
        *_final_regions(r, methods, out_dir),
        *_held_out_com_lines(r),
    ]


def _final_error_lines(r: dict, methods: list[str]) -> list[str]:
    """Per method, category and friction level: the final error, containment of the true CoM
    and the pushes spent (Fig. 13)."""
    friction = np.where(r["true_mu_p"] >= 0.5, "high (mu_p >= 0.5)", "low (mu_p < 0.5)")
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


def _error_against_pushes(r: dict, methods: list[str], out_dir: Path) -> list[str]:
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
    _savefig(fig, out_dir / "error_vs_pushes.png")
    plt.close(fig)
    return [
        "## Error against the number of pushes (Fig. 12)",
        "",
        "Push 0 is each method's estimate before any push (for EVT-CoM the centroid of the "
        "region it starts from, the convex hull). An error can rise over the first pushes: the "
        "region's centroid moves as the region is cut, and a cut that keeps the CoM may still "
        "move the centroid away from it. Bands: the 95% interval of the mean (Student t over "
        "the trials).",
        "",
        "![error vs pushes](error_vs_pushes.png)",
        "",
    ]


def _final_regions(r: dict, methods: list[str], out_dir: Path) -> list[str]:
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
    _savefig(fig, out_dir / "regions.png")
    plt.close(fig)
    return [
        f"## Final CoM regions ({method}, first three trials per object; dots: true CoM; Fig. 14)",
        "",
        "![regions](regions.png)",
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


def translation_section(results: dict, valid: np.ndarray, out_dir: Path) -> list[str]:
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
    _translation_joint(r, planned, out_dir / "translation_joint.png")
    lines += ["![translation and rotation errors](translation_joint.png)", ""]
    every = {k: np.asarray(v) for k, v in results.items()}
    why = zmtep_why_lines(
        every,
        f"plan that promised translation (Eq. 5 at every push, the true friction at least the "
        f"assumed one) with a push that turned more than {PLAN_MAX_ROTATION_DEG:g}°",
        lambda i: _chunk_command(every, i),
    )
    return lines + _held_out_translation_lines(r) + why


# The paper's goals for a translation (Sec. VII): within 2 mm and 1 deg of the target.
GOAL_MM, GOAL_DEG = 2.0, 1.0


def _translation_joint(r: dict, planned: np.ndarray, path: Path) -> None:
    """Fig. 17: each plan's translation and rotation error against the target, per category,
    with the goal lines."""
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
    _savefig(fig, path)
    plt.close(fig)


def _chunk_command(r: dict, i: int) -> str:
    """The `evtjax run` command that reruns the chunk of trial i (a plan of two pushes has no
    one-push command: its second starts where the first left the object)."""
    c = int(r["chunk"][i])
    where = f"{r['object'][i]}, trial {r['trial'][i]}"
    return f"evtjax run STUDY.toml --chunks {c}:{c + 1} --out DIR  # {where}"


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
                _consistency_cell(observed, predicted),
                rate_cell(rotation[both] <= PLAN_MAX_ROTATION_DEG),
                _mean_pair(r, ("calibrated_translation_error_mm", "translation_error_mm"), both),
                _mean_pair(r, ("calibrated_n_pushes", "n_pushes"), both),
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


def friction_condition_section(results: dict, valid: np.ndarray, out_dir: Path) -> list[str]:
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
        _savefig(fig, out_dir / "translation_vs_alpha_over_delta.png")
        plt.close(fig)
        lines += ["![success vs alpha/delta](translation_vs_alpha_over_delta.png)", ""]
    return lines + zmtep_why_lines(
        every,
        "push where Eq. 5 holds that rotated past the threshold",
        lambda i: _jaw_push_command(every, i),
    )


REPORT_SECTIONS = {
    "single_push": single_push_section,
    "com_estimation": com_estimation_section,
    "translation": translation_section,
    "friction_condition": friction_condition_section,
}


def plot_estimate(result, path: Path) -> None:
    """`draw_estimate` as a figure file (.png, .svg or .pdf by the suffix)."""
    fig, ax = plt.subplots(figsize=(6, 5.5))
    draw_estimate(ax, result)
    fig.tight_layout()
    _savefig(fig, path)
    plt.close(fig)


def draw_estimate(ax, result) -> None:
    """Like the paper's Fig. 9, on `ax` (mm in O): the object, the CoM region after each push
    (darker = later), the pushes (commanded, arrows) and the true and estimated CoM. A method
    that keeps no region (qp-uniform, pushnet: result.record is None) is drawn with its pushes
    and points only. result: a pipeline.SingleEstimate."""
    spec, grid, record = result.spec, result.grid, result.record
    draw_outline(ax, spec)
    shades = plt.cm.Greens(np.linspace(0.25, 0.9, len(result.regions)))
    for shade, a_com in zip(shades, result.regions, strict=True):
        geometry = region_ops.to_polygon(grid, a_com)
        for piece in getattr(geometry, "geoms", [geometry]):
            if not piece.is_empty:
                xy = np.asarray(piece.exterior.coords) * 1e3
                ax.fill(xy[:, 0], xy[:, 1], color=shade, alpha=0.45, lw=0)
    if record is None:  # the QP's or the network's pushes, every one of them made
        record = result.qp
        pushes = np.arange(record.contact.shape[1])
    else:
        pushes = np.flatnonzero(record.pushed[0])
    for t in pushes:
        p = record.contact[0, t] * 1e3
        d = record.direction[0, t] * 12
        ax.annotate(
            "", xy=p + d, xytext=p - d, arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.4)
        )
        ax.text(*(p - 1.6 * d), str(t + 1), color="tab:red", fontsize=8, ha="center", va="center")
    ax.plot(*(result.com * 1e3), "o", color="tab:green", mec="k", ms=8, label="true CoM")
    summary = result.summary()
    ax.plot(
        *summary["estimate_mm"],
        "o",
        color="tab:red",
        mec="k",
        ms=6,
        label=f"estimate (error {summary['error_mm']:.1f} mm)",
    )
    ax.set_title(f"{spec.name}: {result.method}, {summary['n_pushes']} pushes")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0, -0.12), ncol=2)


def plot_translation(spec: ObjectSpec, stable, plan, path: Path, max_directions: int = 12) -> None:
    """`draw_translation` as a figure file (.png, .svg or .pdf by the suffix)."""
    fig, ax = plt.subplots(figsize=(6, 5.5))
    draw_translation(ax, spec, stable, plan, max_directions)
    fig.tight_layout()
    _savefig(fig, path)
    plt.close(fig)


def draw_translation(ax, spec: ObjectSpec, stable, plan, max_directions: int = 12) -> None:
    """Like Fig. 16, on `ax` (mm in O): the object, the CoM region, up to `max_directions`
    stable directions (at the region's centroid) with their configurations' contacts in the
    same colour, and the plan (black arrows, numbered) towards the target (dashed)."""
    draw_outline(ax, spec)
    region = np.vstack([stable.region.vertices, stable.region.vertices[:1]]) * 1e3
    ax.fill(region[:, 0], region[:, 1], color="tab:green", alpha=0.4, lw=0, label="CoM region")
    groups = stable.directions(TranslateConfig().direction_bin)
    show = [
        groups[i] for i in np.unique(np.linspace(0, len(groups) - 1, max_directions).astype(int))
    ]
    colours = plt.cm.hsv(np.linspace(0, 1, len(show), endpoint=False))
    c = stable.region.centroid * 1e3
    for colour, members in zip(colours, show, strict=True):
        k = members[0]
        p = stable.configs["contacts"][k] * 1e3
        d = stable.configs["direction"][k]
        ax.plot(p[:, 0], p[:, 1], "o", color=colour, ms=5, mec="k", mew=0.4)
        ax.annotate("", xy=c + 25 * d, xytext=c, arrowprops=dict(arrowstyle="->", color=colour))
    origin = np.zeros(2)
    for i, push in enumerate(plan.pushes, 1):
        step = push.direction * push.distance * 1e3
        ax.annotate(
            "", xy=origin + step, xytext=origin, arrowprops=dict(arrowstyle="->", color="k", lw=1.6)
        )
        ax.text(*(origin + step / 2), str(i), fontsize=9, ha="right", va="bottom")
        origin = origin + step
    t = plan.target * 1e3
    ax.plot([0, t[0]], [0, t[1]], "k--", lw=1, label="target")
    ax.set_title(
        f"{spec.name}: {len(stable)} configurations, {len(groups)} directions, "
        f"spans R^2: {stable.spans_plane}"
    )
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0, -0.12), ncol=2)


def plot_training_curve(curve: dict, path: Path) -> None:
    """`evtjax train pushnet`'s figure: the training loss (mean error / R over the pushes) and
    the held-out error after the last push (mm) against the Adam step."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(curve["step"], curve["train_loss"], label="train loss (error / R)")
    ax.set_xlabel("step")
    ax.set_ylabel("train loss (error / R)")
    twin = ax.twinx()
    twin.plot(curve["check_step"], curve["check_error_mm"], "o-", color="C1", label="held-out")
    twin.set_ylabel("held-out error after the last push (mm)", color="C1")
    fig.legend(loc="upper right")
    fig.tight_layout()
    _savefig(fig, path)
    plt.close(fig)
