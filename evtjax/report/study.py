"""One study's report.md: the guarantees measured (overall and per object), the run, the
broken rollouts and held contacts, then the experiment's own section with its figures."""

from __future__ import annotations

import os
import platform
from datetime import datetime
from pathlib import Path

import numpy as np

from evtjax.errors import EvtjaxError
from evtjax.objects import load_library
from evtjax.report.figures import FigureDir
from evtjax.report.markdown import markdown_table, rate_cell, write_text
from evtjax.report.sections import GUARANTEES, REPORT_SECTIONS
from evtjax.report.settings import figure_formats
from evtjax.study.store import MANIFEST, read_results, verify_store


def write_study_report(out_dir: Path) -> Path:
    """out_dir/report.md and its figures; the caller holds the directory's lock."""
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
    lines += contacts_held_lines(results, ~broken)
    lines += per_object_lines(manifest["experiment"], results, ~broken)
    section = REPORT_SECTIONS.get(manifest["experiment"])
    if section is not None:
        lines += section(results, ~broken, FigureDir(out_dir, figure_formats(out_dir)))
    return write_text(out_dir / "report.md", "\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# The headline: each guarantee the study measured, under the condition it is claimed for


def guarantee_rows(experiment: str, results: dict, valid: np.ndarray) -> list[list[str]]:
    """The headline table's rows for a study of `experiment` (broken rollouts left out)."""
    rows_of = GUARANTEES.get(experiment)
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


def contacts_held_lines(results: dict, valid: np.ndarray, held: float = 0.99) -> list[str]:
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


def per_object_lines(experiment: str, results: dict, valid: np.ndarray) -> list[str]:
    """Each guarantee's k/n with its 95% interval per object (broken rollouts left out), so
    that a reader sees which object breaks which guarantee."""
    if experiment not in GUARANTEES or not valid.any():
        return []
    r = {k: np.asarray(v)[valid] for k, v in results.items()}
    objects = list(dict.fromkeys(r["object"]))
    library = load_library()
    held: dict[str, dict[str, list[str]]] = {}  # guarantee -> object -> its headline row
    for name in objects:
        only = r["object"] == name
        for row in GUARANTEES[experiment]({k: v[only] for k, v in r.items()}):
            held.setdefault(row[0], {})[name] = row
    rows = []
    for guarantee, by_object in held.items():
        for name in objects:
            row = by_object.get(name, [guarantee, "—", "", "not tested"])
            category = library[name].category.replace("_", " ") if name in library else "—"
            rows.append([guarantee, f"`{name}`", category, row[1], row[3]])
    return [
        "## Guarantees per object",
        "",
        "Each guarantee of the table above, on each object's trials alone (the same "
        "conditions; k/n with the two-sided 95% Clopper–Pearson interval).",
        "",
        *markdown_table(["guarantee", "object", "category", "held (k/n, 95% CI)", "verdict"], rows),
    ]
