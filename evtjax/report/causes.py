"""Why trials failed, and the commands that rerun them: the cause tables shared by the
experiments' sections, ZMTEP's failure causes, and the `evtjax push` / `evtjax run` command of a
trial."""

from __future__ import annotations

import numpy as np

from evtjax.experiments.single_push import SLIP_MM
from evtjax.experiments.zmtep import ASYNCHRONY_MM, JAW_BOUNCE_MM, ZMTEP_CAUSES
from evtjax.report.markdown import markdown_table, rate_cell


def cause_rows(causes: tuple[str, ...], columns: list[np.ndarray]) -> list[list[str]]:
    """One row per cause: its share of each column's failures (the entries other than ''), as
    k/n with the 95% interval."""
    return [[cause, *(rate_cell(c[c != ""] == cause) for c in columns)] for cause in causes]


def listed_lines(
    title: str, commands: list[str], total: int, listed: int, notes: list[str] | None = None
) -> list[str]:
    """'title (total; up to `listed` listed):' and one command a line (each followed by its
    note, where given); nothing for none."""
    if not total:
        return [""]
    notes = notes or [""] * len(commands)
    return (
        ["", f"{title} ({total}; up to {listed} listed):", ""]
        + [f"- `{c}`{note}" for c, note in zip(commands, notes, strict=True)]
        + [""]
    )


ANIMATIONS = "animations"  # a study directory's folder of failure animations
# The rerun commands' decimals (mm, deg): a fast MuJoCo push can turn on less than a float32
# step of its CoM (a crescent push at 144 mm/s: +1.38 deg, and -7.83 deg with the CoM 5 nm off).
DIGITS = 6


def failure_animation_name(r: dict, i: int) -> str:
    """Where `evtjax report --animate` puts trial i's animation, relative to its study
    directory (one name per object and trial, so a rerun report finds it again)."""
    return f"{ANIMATIONS}/{r['object'][i]}-trial{int(r['trial'][i])}.gif"


def push_rerun(r: dict, i: int) -> dict:
    """Trial i of a single_push table as its listed command reruns it: the values in the
    command's units and at its precision (`push_command` prints them, `evtjax report --animate`
    pushes them), so that the command and the animation show the same push."""
    return dict(
        object=str(r["object"][i]),
        contact_mm=tuple(round(float(r[f"actual_contact_{x}_mm"][i]), DIGITS) for x in "xy"),
        direction_deg=round(float(r["actual_direction_deg"][i]), DIGITS),
        **true_values(r, i),
    )


def true_values(r: dict, i: int) -> dict:
    """Trial i's true quantities and physics at the precision `true_flags` prints them."""
    engine = str(r["physics_engine"][i])
    # The ideal engine simulates nothing: the quasi-static one is its physics.
    engine = "quasistatic" if engine == "mvt" else engine
    limit_surface = None
    if engine == "quasistatic" and "physics_limit_surface" in r:
        limit_surface = str(r["physics_limit_surface"][i])
    return dict(
        com_mm=tuple(round(float(r[f"com_{x}_mm"][i]), DIGITS) for x in "xy"),
        # The mass and inertia the trial used (older tables: its block configuration).
        config=str(r["mass_config" if "mass_config" in r else "block_config"][i]) or None,
        mu_p=round(float(r["true_mu_p"][i]), 6),
        mu_g=round(float(r["true_mu_g"][i]), 6),
        speed_mm_s=float(f"{float(r['physics_speed_mm_s'][i]):g}"),
        distance_mm=float(f"{float(r['physics_distance_mm'][i]):g}"),
        pressure=str(r["physics_pressure"][i]),
        engine=engine,
        limit_surface=limit_surface,
    )


def push_command(r: dict, i: int) -> str:
    """The `evtjax push` command that reruns trial i of a single_push table."""
    v = push_rerun(r, i)
    x, y = v["contact_mm"]
    return " ".join(
        [
            f"evtjax push --object {v['object']}",
            f"--contact-mm={x:.{DIGITS}f},{y:.{DIGITS}f}",
            f"--direction-deg={v['direction_deg']:.{DIGITS}f}",
            true_flags(r, i),
        ]
    )


def true_flags(r: dict, i: int) -> str:
    """The flags of trial i's true quantities and physics, as `evtjax push` takes them."""
    v = true_values(r, i)
    parts = [
        "--com-mm={:.{d}f},{:.{d}f}".format(*v["com_mm"], d=DIGITS),
        *([f"--config {v['config']}"] if v["config"] else []),
        f"--mu-p {v['mu_p']:.6f} --mu-g {v['mu_g']:.6f}",
        f"--speed-mm-s {v['speed_mm_s']:g} --distance-mm {v['distance_mm']:g}",
        f"--pressure {v['pressure']}",
        f"--engine {v['engine']}",
    ]
    if v["limit_surface"]:
        parts.append(f"--limit-surface {v['limit_surface']}")
    return " ".join(parts)


def jaw_push_command(r: dict, i: int) -> str:
    """The `evtjax push --jaw-contact-mm` command that reruns trial i of a friction_condition
    table (its planned configuration push, on the study's engine)."""
    return " ".join(
        [
            f"evtjax push --object {r['object'][i]}",
            f"--contact-mm={r['contact_0_x_mm'][i]:.{DIGITS}f},{r['contact_0_y_mm'][i]:.{DIGITS}f}",
            f"--jaw-contact-mm={r['contact_1_x_mm'][i]:.{DIGITS}f},"
            f"{r['contact_1_y_mm'][i]:.{DIGITS}f}",
            f"--direction-deg={r['direction_deg'][i]:.{DIGITS}f}",
            f"--asynchrony-mm={r['planner_asynchrony_mm'][i]:g}",
            true_flags(r, i),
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
    return lines + listed_lines(
        "Unexplained failures", [commands(i) for i in index[:listed]], index.size, listed
    )


def chunk_command(r: dict, i: int) -> str:
    """The `evtjax run` command that reruns the chunk of trial i (a plan of two pushes has no
    one-push command: its second starts where the first left the object)."""
    c = int(r["chunk"][i])
    where = f"{r['object'][i]}, trial {r['trial'][i]}"
    return f"evtjax run STUDY.toml --chunks {c}:{c + 1} --out DIR  # {where}"
