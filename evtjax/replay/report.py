"""The report of `evtjax replay`: every file read, voted and updated (evtjax.replay.analysis),
as a dict for --json and as text."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from evtjax.errors import input_error
from evtjax.replay.analysis import (
    CONTACT_LOST_FORCE_N,
    DISAGREEMENT_CAUSES,
    SMALL_ROTATION_RAD,
    containment,
    rotation_over_time,
    update_file,
    vote_file,
)
from evtjax.replay.dataset import CORNER_RADIUS_M, TIP_RADIUS_M, ReplayFile, read_file, unique_paths

# ---------------------------------------------------------------------------------------------
# The report of `evtjax replay`


def _sum_counts(parts: list[dict]) -> dict:
    return {
        cone: {key: sum(p[cone][key] for p in parts) for key in parts[0][cone]}
        for cone in ("inside_cone", "outside_cone")
    }


def _push_row(replay: ReplayFile, i: int) -> dict:
    """One push of a file for the report's lists, in mm and degrees."""
    p = replay.pushes
    return {
        "file": str(replay.path),
        "index": int(i),
        "contact_mm": [round(float(x) * 1e3, 2) for x in p.contact[i]],
        "push_angle_deg": round(math.degrees(float(p.push_angle[i])), 2),
        "dtheta_deg": round(math.degrees(float(p.dtheta[i])), 2),
    }


VARIANTS = ("C_p", "C_n")
SUBSETS = ("along_normal", "all")


def replay_report(
    paths: list[str | Path], *, mu_p: float, d_e: float, theta_e: float, delta: float
) -> dict:
    """Parts 1 and 2 and the recording analysis over `paths`, together and per file.

    mu_p: the assumed pusher-object friction (alpha = atan mu_p). d_e (m), theta_e (rad), delta
    (rad): the bands' bounds. Returns the JSON-ready report (mm and degrees, names say so).
    """
    for name, value in (
        ("mu_p", mu_p),
        ("d_e (m)", d_e),
        ("theta_e (rad)", theta_e),
        ("delta (rad)", delta),
    ):
        if not (math.isfinite(value) and value >= 0):
            raise input_error("replay", name, "a finite number >= 0", value)
    paths, repeats = unique_paths(paths)
    files, votes, disagreements, recordings, causes = {}, [], [], {}, []
    keeps = {v: {s: [] for s in SUBSETS} for v in VARIANTS}
    update_failures = []
    for path in paths:
        replay = read_file(path)
        result = vote_file(replay.pushes, mu_p)
        update = update_file(replay.pushes, d_e, theta_e, delta)
        counts = result.counts()
        votes.append(counts)
        for variant in VARIANTS:
            for subset in SUBSETS:
                keeps[variant][subset].append((update[variant], update[subset]))
        disagreements += _disagreements(replay, result)
        causes.append(result.causes())
        update_failures += _update_failures(replay, update)
        files[str(path)] = _file_summary(replay, counts, update)
        if replay.recording is not None:
            recordings[str(path)] = rotation_over_time(replay)
    update_total = {
        variant: {
            subset: containment(
                np.concatenate([k for k, _ in keeps[variant][subset]]),
                np.concatenate([m for _, m in keeps[variant][subset]]),
            )
            for subset in SUBSETS
        }
        for variant in VARIANTS
    }
    return {
        "parameters": _parameters(mu_p, d_e, theta_e, delta),
        "vote": _sum_counts(votes),
        "disagreements": disagreements,
        "disagreement_causes": _cause_counts(causes),
        "update": update_total,
        "update_failures_along_normal": update_failures,
        "recording": recordings,
        "files": files,
        "duplicate_paths_ignored": [str(p) for p in repeats],
    }


def _parameters(mu_p: float, d_e: float, theta_e: float, delta: float) -> dict:
    """The report's assumptions, in mm and degrees."""
    return {
        "mu_p": mu_p,
        "alpha_deg": round(math.degrees(math.atan(mu_p)), 3),
        "d_e_mm": round(d_e * 1e3, 4),
        "theta_e_deg": round(math.degrees(theta_e), 4),
        "delta_deg": round(math.degrees(delta), 4),
        "theta_pt_deg": round(math.degrees(SMALL_ROTATION_RAD), 4),
        "corner_radius_mm": CORNER_RADIUS_M * 1e3,
        "tip_radius_mm": TIP_RADIUS_M * 1e3,
        "com": "area centroid (origin of O)",
    }


def _disagreements(replay: ReplayFile, result) -> list[dict]:
    """The file's decided pushes whose observed sense is not the MVT's vote, with why."""
    cause = result.causes()
    return [
        _push_row(replay, i)
        | {
            "inside_cone": bool(result.inside_cone[i]),
            "predicted": int(result.predicted[i]),
            "observed": int(result.observed[i]),
            "moment_arm_mm": round(float(result.arm[i]) * 1e3, 2),
            "cause": str(cause[i]),
        }
        for i in np.flatnonzero(result.decided & ~result.agree)
    ]


def _cause_counts(causes: list[np.ndarray]) -> dict:
    """Every push whose observed sense is not the vote's, corner and small ones included, by
    cause (VoteResult.causes)."""
    every = np.concatenate(causes) if causes else np.array([], str)
    return {name: int(np.sum(every == name)) for name in DISAGREEMENT_CAUSES}


def _update_failures(replay: ReplayFile, update: dict) -> list[dict]:
    """The file's pushes along the normal whose update cut the centroid away, per variant."""
    return [
        _push_row(replay, i) | {"variant": variant}
        for variant in VARIANTS
        for i in np.flatnonzero(update["along_normal"] & ~update[variant])
    ]


def _file_summary(replay: ReplayFile, counts: dict, update: dict) -> dict:
    """One file's entry of the report: what it is, its vote counts and update containment."""
    return {
        "kind": replay.kind,
        "object": replay.spec.name,
        "surface": replay.surface,
        "n_pushes": replay.n,
        "median_tip_gap_mm": round(float(np.median(np.asarray(replay.pushes.gap))) * 1e3, 2),
        "median_speed_mm_s": round(float(np.median(np.asarray(replay.pushes.speed))) * 1e3, 1),
        "vote": counts,
        "update": {
            variant: {subset: containment(update[variant], update[subset]) for subset in SUBSETS}
            for variant in VARIANTS
        },
    }


def _vote_lines(vote_counts: dict, indent: str = "  ") -> list[str]:
    lines = []
    for cone in ("inside_cone", "outside_cone"):
        c = vote_counts[cone]
        rate = f"{c['agree'] / c['decided']:.3f}" if c["decided"] else "n/a"
        lines.append(
            f"{indent}{cone:<13} agree {c['agree']:>4}/{c['decided']:<4} ({rate})  "
            f"corner contacts {c['corner_contacts']:>3}  |dtheta|<1deg {c['small_rotation']:>3}"
        )
    return lines


def _rate_text(r: dict) -> str:
    if not r["n"]:
        return "n/a (N=0)"
    return f"{r['kept']}/{r['n']} = {r['rate']:.3f} [95% CI {r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}]"


def format_report(report: dict) -> str:
    """The report of `replay_report` as text for a terminal."""
    p = report["parameters"]
    out = [
        f"MVT vote: mu_p {p['mu_p']} (alpha {p['alpha_deg']:.2f} deg), CoM at the area centroid; "
        f"corner contact within {p['corner_radius_mm']:g} mm of a vertex",
        "all files:",
        *_vote_lines(report["vote"]),
    ]
    for path, f in report["files"].items():
        out.append(
            f"{Path(path).name}: {f['object']} on {f['surface']}, {f['n_pushes']} pushes, "
            f"median tip gap {f['median_tip_gap_mm']} mm, speed {f['median_speed_mm_s']} mm/s"
        )
        out.extend(_vote_lines(f["vote"], "    "))
    out.append(
        f"disagreements ({len(report['disagreements'])}): file index, push angle, dtheta, "
        "predicted/observed, moment arm"
    )
    width = max((len(Path(d["file"]).name) for d in report["disagreements"]), default=0)
    for d in report["disagreements"]:
        cone = "in " if d["inside_cone"] else "out"
        out.append(
            f"  {Path(d['file']).name:<{width}} {d['index']:>4} {cone} t {d['push_angle_deg']:>7.2f} deg"
            f"  dtheta {d['dtheta_deg']:>7.2f} deg  {d['predicted']:+d}/{d['observed']:+d}"
            f"  arm {d['moment_arm_mm']:>7.2f} mm  {d['cause']}"
        )
    out.append(
        "why the observed sense differs from the vote (every push, corner and small included): "
        + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in report["disagreement_causes"].items())
    )
    out.append(
        f"CoM-region update of each push alone: d_e {p['d_e_mm']} mm, theta_e {p['theta_e_deg']} deg,"
        f" delta {p['delta_deg']} deg, theta_PT {p['theta_pt_deg']} deg; centroid kept"
    )
    for variant, label in (("C_p", "C_p (EVT 1)"), ("C_n", "+C_n")):
        u = report["update"][variant]
        out.append(
            f"  {label:<12} pushes along the normal (|t| <= theta_e): {_rate_text(u['along_normal'])}"
        )
        out.append(f"  {'':<12} every non-corner push:                  {_rate_text(u['all'])}")
    for d in report["update_failures_along_normal"]:
        out.append(
            f"  lost by {d['variant']}: {Path(d['file']).name} #{d['index']} at {d['contact_mm']} mm,"
            f" t {d['push_angle_deg']} deg, dtheta {d['dtheta_deg']} deg"
        )
    for path, r in report["recording"].items():
        out.append(f"recording {Path(path).name}:")
        out.append(
            f"  tip travel {r['travel_mm']} mm; touch at {r['touch_travel_mm']} mm, turning from "
            f"{r['turn_onset_travel_mm']} mm; initial sense {r['initial_sense']:+d}, final "
            f"{r['final_sense']:+d} (dtheta {r['dtheta_deg']} deg)"
        )
        out.append(
            f"  sense stayed the same: {'yes' if r['sense_stayed_same'] else 'no'} "
            f"({r['samples_against_final']} samples against the final sense, rate noise "
            f"{r['rate_noise_deg_s']} deg/s); decided from {r['decided_from_travel_mm']} mm of travel;"
            f" push force < {CONTACT_LOST_FORCE_N:g} N over {r['low_force_travel_mm']} mm after touch"
        )
        out.append("  travel mm   time s   yaw change deg   yaw rate deg/s   sense")
        for row in r["timeline"][::5]:
            out.append(
                f"  {row['travel_mm']:>9} {row['time_s']:>8.3f} {row['yaw_change_deg']:>16.2f}"
                f" {row['yaw_rate_deg_s']:>16.1f} {row['sense']:>+7d}"
            )
    return "\n".join(out)
