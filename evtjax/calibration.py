"""Measured failure rates from finished study runs: binned failure counts of each rule, with
one-sided 95% Clopper–Pearson upper bounds, written as a calibration file. The choices they drive
(Algorithm 1's variant and band per push, ZMTEP's configuration) are evtjax.calibrated's.

Bins are keyed by what the algorithm knows when it decides: for the region rules (band +C_n,
evt1 C_p; single_push runs, pushes along the estimated normal) the category, the edge kind, the
assumed d_e and theta_e, the execution errors' `applied_scale`, the true normal's
`normal_error_scale` and delta - alpha; for one ZMTEP
push (friction_condition runs) the category, the bin of the contact separation over the CoM
region's width across the push, and alpha / delta; for a ZMTEP plan (translation runs) the
category and its number of pushes. Each bin keeps its own count, failures and bound
(`upper`), and `upper_monotone`, made monotone where the theory says the rate can only grow
(larger delta - alpha, smaller alpha / delta; see monotone_bounds): the one the choices use.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from evtjax.calibrated import (
    CONFIDENCE,
    FORMAT,
    FORMAT_VERSION,
    PLAN_MAX_ROTATION_DEG,
    RULES,
    bin_edges,
    bin_index,
    key_value,
    separation_bin,
)
from evtjax.errors import EvtjaxError
from evtjax.objects import load_library
from evtjax.stats import clopper_pearson
from evtjax.study.loading import load_studies
from evtjax.study.store import (
    is_complete,
    read_manifest,
    read_results,
    study_file_of,
    versions,
)


def upper_bound(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """One-sided upper Clopper–Pearson bound on a rate from k events in n (1 for n = 0): the upper
    end of the two-sided interval at 1 - 2 (1 - confidence)."""
    if n == 0:
        return 1.0
    return clopper_pearson(k, n, 1.0 - 2.0 * (1.0 - confidence)).high


def monotone_bounds(n, k, grows: bool) -> np.ndarray:
    """(B,) upper bounds for consecutive bins with n trials and k failures each, non-decreasing
    in the direction the rate grows. Where the rate can only grow along the bins, a bin's rate
    is at most the pooled rate of it and every later bin, so the pooled counts' bound holds for
    it (1 when none of them has trials); the cumulative max of those keeps the bounds monotone
    and each one still at least its own, so still an upper bound."""
    n, k = np.asarray(n, int), np.asarray(k, int)
    if not grows:
        return monotone_bounds(n[::-1], k[::-1], True)[::-1]
    tail_n, tail_k = np.cumsum(n[::-1])[::-1], np.cumsum(k[::-1])[::-1]
    tail = np.array([upper_bound(int(a), int(b)) for a, b in zip(tail_k, tail_n, strict=True)])
    return np.maximum.accumulate(tail)


def bin_rule(rule: str, rows: dict[str, np.ndarray]) -> list[dict]:
    """The bins of one rule from its rows: `failed` (n,) bool and the rule's key and binned
    columns. Every bin of a key group is listed (empty ones with n 0), in bin order."""
    keys, quantity, edges, grows = RULES[rule]
    failed = np.asarray(rows["failed"], bool)
    index = np.zeros(len(failed), int) if quantity is None else bin_index(rows[quantity], edges)
    n_bins = 1 if quantity is None else len(edges) + 1
    groups, group_of, values = _key_groups(rows, keys, len(failed))
    bins = []
    for g, codes in enumerate(groups):
        member = group_of == g
        group = tuple(key_value(values[j][c]) for j, c in enumerate(codes))
        n = np.bincount(index[member], minlength=n_bins)
        k_fail = np.bincount(index[member], weights=failed[member], minlength=n_bins).astype(int)
        upper = np.array([upper_bound(int(a), int(b)) for a, b in zip(k_fail, n, strict=True)])
        bound = monotone_bounds(n, k_fail, grows)
        for b in range(n_bins):
            lo = -math.inf if b == 0 else edges[b - 1]
            hi = math.inf if b == len(edges) else edges[b] if quantity else math.inf
            entry = dict(zip(keys, group, strict=True)) | {"bin": b, "n": int(n[b])}
            entry |= {"failures": int(k_fail[b]), "upper": float(upper[b])}
            entry |= {"upper_monotone": float(bound[b])}
            if quantity is not None:
                entry |= {"lo": _finite_or_none(lo), "hi": _finite_or_none(hi)}
            bins.append(entry)
    return bins


def _key_groups(rows: dict, keys, n: int):
    """The distinct combinations of the key columns (floats to 6 digits): (G, K) codes, (n,)
    each row's combination, and per key its sorted values (vectorised: a million rows)."""
    codes, values = [], []
    for k in keys:
        col = np.asarray(rows[k])
        col = np.round(col.astype(float), 6) if col.dtype.kind == "f" else col
        col = col.astype(str) if col.dtype.kind in "OUS" else col
        u, inverse = np.unique(col, return_inverse=True)
        codes.append(inverse.reshape(-1))
        values.append(u)
    if not n:
        return np.zeros((0, len(keys)), int), np.zeros(0, int), values
    groups, group_of = np.unique(np.stack(codes, 1), axis=0, return_inverse=True)
    return groups, group_of.reshape(-1), values


def _finite_or_none(x: float):
    return None if not math.isfinite(x) else float(x)


# ---------------------------------------------------------------------------------------------
# From runs


def load_run(run_dir: Path) -> tuple[dict, object, dict]:
    """A finished run: its manifest, its study (from the manifest's study file, unchanged since)
    and its results columns. One-line EvtjaxError otherwise."""
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    if not is_complete(manifest):
        raise EvtjaxError(
            f"{run_dir}: not a finished run ({len(manifest['chunks_done'])}/"
            f"{manifest['n_chunks']} chunks done; finish it with `evtjax run`)"
        )
    if manifest["experiment"] not in ("single_push", "friction_condition", "translation"):
        raise EvtjaxError(
            f"{run_dir}: a {manifest['experiment']} run; calibrate reads single_push, "
            "friction_condition and translation runs"
        )
    studies = load_studies(study_file_of(run_dir, manifest))
    study = next((s for s in studies if s.name == manifest["study_name"]), None)
    if study is None or study.text_hash != manifest["study_sha256"]:
        raise EvtjaxError(
            f"{run_dir}: its study file {manifest['study_file']} has changed since the run "
            f"(sha256 {manifest['study_sha256'][:12]}... in the manifest)"
        )
    return manifest, study, read_results(run_dir)


def _single_push_rows(study, table: dict, library) -> dict[str, dict]:
    """band and evt1 rows of a single_push run: pushes along the estimated normal that are not
    broken (Algorithm 1 pushes along it)."""
    v = study.values
    keep = ~table["broken"] & (np.abs(table["physics_push_angle_deg"]) < 1e-9)
    straight = np.array(
        [
            library[o].edges[int(e)].straight
            for o, e in zip(table["object"], table["edge"], strict=True)
        ]
    )
    n = int(keep.sum())
    common = {
        "category": table["category"][keep].astype(str),
        "edge": np.where(straight[keep], "straight", "curved"),
        "d_e_mm": np.full(n, float(v["assumed.d_e_mm"])),
        "theta_e_deg": np.full(n, float(v["assumed.theta_e_deg"])),
        "applied_scale": np.full(n, float(v["assumed.applied_scale"])),
        # Above 1 the true normal may leave the perceived bound: another condition.
        "normal_error_scale": np.full(n, float(v["true.normal_error_scale"])),
        "delta_minus_alpha_deg": table["delta_minus_alpha_deg"][keep],
    }
    return {
        "band": common | {"failed": ~table["kept_band"][keep]},
        "evt1": common | {"failed": ~table["kept_evt1"][keep]},
    }


def _zmtep_rows(run_dir: Path, experiment: str, table: dict) -> dict[str, dict]:
    """zmtep_push rows (friction_condition) or zmtep_plan rows (translation): planned, not
    broken; a failure is a push (any push of the plan) that turned more than 2 deg."""
    keep = table["planned"] & ~table["broken"]
    if experiment == "friction_condition":
        if "separation_over_region_width" not in table:
            raise EvtjaxError(
                f"{run_dir}: no column separation_over_region_width (a friction_condition run "
                "from before it was recorded; rerun it with `evtjax run` into a new directory)"
            )
        return {
            "zmtep_push": {
                "category": table["category"][keep].astype(str),
                "separation_bin": separation_bin(table["separation_over_region_width"][keep]),
                "alpha_over_delta": table["alpha_over_delta"][keep],
                "failed": ~(table["rotation_deg"][keep] <= PLAN_MAX_ROTATION_DEG),
            }
        }
    rotation = np.fmax(table["relative_rotation_deg_1"], table["relative_rotation_deg_2"])
    return {
        "zmtep_plan": {
            "category": table["category"][keep].astype(str),
            "n_pushes": table["n_pushes"][keep].astype(int),
            "failed": ~(rotation[keep] <= PLAN_MAX_ROTATION_DEG),
        }
    }


def _source(run_dir: Path, manifest: dict, study, rows: int) -> dict:
    return {
        "run_dir": str(run_dir),
        "study_file": manifest["study_file"],
        "study_name": manifest["study_name"],
        "study_sha256": manifest["study_sha256"],
        "experiment": manifest["experiment"],
        "seed": manifest["seed"],
        "engine": study.values["physics.engine"],
        "rows": rows,
        "versions": manifest["versions"],
    }


def calibrate(run_dirs: list[Path]) -> dict:
    """The calibration of finished runs: every rule's bins over all their rows, and the sources."""
    if not run_dirs:
        raise EvtjaxError("calibrate: expected at least one RUN_DIR")
    library = load_library()
    rows: dict[str, list[dict]] = {}
    sources = []
    for run_dir in run_dirs:
        manifest, study, table = load_run(run_dir)
        if manifest["experiment"] == "single_push":
            found = _single_push_rows(study, table, library)
        else:
            found = _zmtep_rows(run_dir, manifest["experiment"], table)
        for rule, r in found.items():
            rows.setdefault(rule, []).append(r)
        sources.append(_source(run_dir, manifest, study, len(table["trial"])))
    rules = {}
    for rule, parts in rows.items():
        merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        rules[rule] = bin_rule(rule, merged)
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "confidence": CONFIDENCE,
        "evtjax_version": versions()["evtjax"],
        "bin_edges": bin_edges(),
        "plan_max_rotation_deg": PLAN_MAX_ROTATION_DEG,
        "sources": sources,
        "rules": rules,
    }


def write_calibration(path: Path, calib: dict) -> None:
    """The calibration as JSON, written to a temporary name and renamed."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(calib, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        tmp.replace(path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise EvtjaxError(f"{path}: cannot write ({err.strerror or err})") from None
