"""Decisions from a calibration file (`evtjax calibrate`, evtjax.calibration): the file read and
checked, the bound of a rule's bin, Algorithm 1's variant and band per push under a union bound
and its predicted containment, and ZMTEP's configuration success and a plan's predicted success.
Below the experiments, so that a study and the commands decide with the same code.

A rule's bins are keyed by what the algorithm knows when it decides (RULES); each bin's
`upper_monotone` is the one-sided upper bound the choices use.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from evtjax.errors import EvtjaxError, input_error
from evtjax.user_files import load_json
from evtjax.zmtep.planner import separation_over_region_width

if TYPE_CHECKING:
    from evtjax.zmtep.planner import StableSet

FORMAT = "evtjax-calibration"
FORMAT_VERSION = 2
CONFIDENCE = 0.95  # one-sided
DELTA_MINUS_ALPHA_EDGES_DEG = tuple(float(x) for x in np.arange(-30.0, 30.1, 2.5))
ALPHA_OVER_DELTA_EDGES = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0)
# A ZMTEP configuration's contact separation over the CoM region's width across its push
# (evtjax.zmtep.planner.separation_over_region_width): steps of 2 where the planned pushes lie
# (about 3 to 17 with the studies' 5 mm octagon, 6 to 13 in 10-90% of them), wider beyond.
SEPARATION_RATIO_EDGES = (2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 16.0)
# A ZMTEP push translated when |rotation| stays within this (friction_condition's default).
PLAN_MAX_ROTATION_DEG = 2.0
REGION_RULES = ("band", "evt1")
# Key fields that are themselves bins of a known quantity: a value the file has no bin for had
# no trials, so its bound is that of 0 failures in 0 (1), not a refusal.
BINNED_KEYS = ("separation_bin",)
# rule -> (key fields besides the bin, the binned quantity, its edges, the rate only grows
# towards larger values of it).
RULES = {
    "band": (
        ("category", "edge", "d_e_mm", "theta_e_deg", "applied_scale", "normal_error_scale"),
        "delta_minus_alpha_deg",
        DELTA_MINUS_ALPHA_EDGES_DEG,
        True,
    ),
    "evt1": (
        ("category", "edge", "d_e_mm", "theta_e_deg", "applied_scale", "normal_error_scale"),
        "delta_minus_alpha_deg",
        DELTA_MINUS_ALPHA_EDGES_DEG,
        True,
    ),
    # Monotone in alpha / delta within each separation bin only: the theory (Eq. 5) says
    # nothing about how the rate moves with the separation, so the bins are not pooled across it.
    "zmtep_push": (
        ("category", "separation_bin"),
        "alpha_over_delta",
        ALPHA_OVER_DELTA_EDGES,
        False,
    ),
    "zmtep_plan": (("category", "n_pushes"), None, (), True),
}


def bin_index(values: np.ndarray, edges) -> np.ndarray:
    """(n,) bin of each value: 0 below edges[0], i for edges[i-1] <= v < edges[i], len(edges)
    from the last edge up."""
    return np.searchsorted(np.asarray(edges, float), np.asarray(values, float), side="right")


def key_value(v) -> str | bool | int | float:
    """A key value as JSON keeps it: str, int, or a float rounded to 6 digits."""
    if isinstance(v, str | np.str_):
        return str(v)
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    return round(float(v), 6)


def bin_edges() -> dict[str, list[float]]:
    """The edges a calibration file records and must match (`bin_edges`)."""
    return {
        "delta_minus_alpha_deg": list(DELTA_MINUS_ALPHA_EDGES_DEG),
        "alpha_over_delta": list(ALPHA_OVER_DELTA_EDGES),
        "separation_over_region_width": list(SEPARATION_RATIO_EDGES),
    }


def separation_bin(ratio) -> np.ndarray:
    """(n,) the `separation_bin` key of contact separations over region widths `ratio` (n,)."""
    return bin_index(ratio, SEPARATION_RATIO_EDGES)


# ---------------------------------------------------------------------------------------------
# Reading a calibration file


def load_calibration(path: Path) -> dict:
    """A calibration file, checked field by field before any work: its format, format version
    and bin edges must be this module's (a file of another version is refused, naming the
    field), and every bin of every rule must hold the keys, counts and bounds `evtjax
    calibrate` writes (a hand-edited bound that is negative, NaN or a string is refused)."""
    path = Path(path)
    calib = load_json(path, "calibration file")
    if not isinstance(calib, dict) or calib.get("format") != FORMAT:
        got = calib.get("format") if isinstance(calib, dict) else type(calib).__name__
        raise input_error(path, "format", f'"{FORMAT}" (from `evtjax calibrate`)', got)
    if calib.get("format_version") != FORMAT_VERSION:
        raise input_error(path, "format_version", str(FORMAT_VERSION), calib.get("format_version"))
    edges = calib.get("bin_edges")
    for name, values in bin_edges().items():
        if not isinstance(edges, dict) or edges.get(name) != values:
            raise input_error(path, f"bin_edges.{name}", f"{values}", None)
    rules = calib.get("rules")
    if not isinstance(rules, dict):
        raise input_error(path, "rules", "an object of rule bins", rules)
    for rule, bins in rules.items():
        _check_bins(path, rule, bins)
    calib["_path"] = str(path)
    return calib


MAX_BINS = 100_000  # per rule; a calibration of every object and band has a few thousand


def _check_bins(path: Path, rule: str, bins) -> None:
    """One rule's bins as `bin_rule` writes them; EvtjaxError naming the file and the field."""
    where = f"rules.{rule}"
    if rule not in RULES:
        raise input_error(path, where, f"a rule of {', '.join(RULES)}")
    if not (isinstance(bins, list) and len(bins) <= MAX_BINS):
        got = f"{len(bins)} bins" if isinstance(bins, list) else type(bins).__name__
        raise input_error(path, where, f"a list of at most {MAX_BINS:,} bins", got)
    keys, quantity, edges, _ = RULES[rule]
    last_bin = 0 if quantity is None else len(edges)
    seen = set()
    for i, b in enumerate(bins):
        at = f"{where}[{i}]"
        if not isinstance(b, dict):
            raise input_error(path, at, "an object (one bin)", type(b).__name__)
        for name in keys:
            value = b.get(name)
            if name in ("category", "edge"):
                ok = isinstance(value, str)
                want = "a string"
            elif name in ("separation_bin", "n_pushes"):
                ok = _is_count(value)
                want = "a whole number >= 0"
            else:
                ok = _is_finite(value)
                want = "a finite number"
            if not ok:
                raise input_error(path, f"{at}.{name}", f"{want} (a key of every bin)", value)
        if not (_is_count(b.get("bin")) and b["bin"] <= last_bin):
            raise input_error(path, f"{at}.bin", f"a bin index in 0..{last_bin}", b.get("bin"))
        n = b.get("n")
        if not _is_count(n):
            raise input_error(path, f"{at}.n", "a whole number >= 0 (trials in the bin)", n)
        failures = b.get("failures")
        if not (_is_count(failures) and failures <= n):
            raise input_error(path, f"{at}.failures", f"a whole number in 0..{n}", failures)
        for name in ("upper", "upper_monotone"):
            value = b.get(name)
            if not (_is_finite(value) and 0.0 <= value <= 1.0):
                raise input_error(path, f"{at}.{name}", "a probability in [0, 1]", value)
        for name in ("lo", "hi"):
            if b.get(name) is not None and not _is_finite(b[name]):
                raise input_error(path, f"{at}.{name}", "a finite number or null", b[name])
        identity = (*(key_value(b[name]) for name in keys), b["bin"])
        if identity in seen:
            raise input_error(
                path, at, "each key and bin once", dict(zip(keys, identity, strict=False))
            )
        seen.add(identity)


def _is_count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _is_finite(v) -> bool:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    return abs(v) <= 1e300 if isinstance(v, int) else math.isfinite(v)  # JSON ints are unbounded


def rule_bound(calib: dict, rule: str, key: dict, value: float | None = None) -> float:
    """The monotone upper bound of `rule`'s bin for `key` (its key fields) and the binned
    `value`; EvtjaxError naming the file and the field when the file has no such bin."""
    path = calib["_path"]
    keys, quantity, edges, _ = RULES[rule]
    bins = calib["rules"].get(rule)
    if not bins:
        raise input_error(path, f"rules.{rule}", f"bins of {rule} (calibrate on a run of it)")
    matching = bins
    for name in keys:
        want = key_value(key[name])
        have = sorted({b[name] for b in matching}, key=str)
        matching = [b for b in matching if _same(b[name], want)]
        if not matching and name in BINNED_KEYS:
            return 1.0
        if not matching:
            raise input_error(path, f"rules.{rule}.{name}", f"a bin for {want!r}", have)
    b = 0 if quantity is None else int(bin_index([value], edges)[0])
    found = [m for m in matching if m["bin"] == b]
    if not found:
        raise input_error(path, f"rules.{rule}.bin", f"bin {b}", None)
    return float(found[0]["upper_monotone"])


def _same(have, want) -> bool:
    if isinstance(want, float) and isinstance(have, int | float):
        return math.isclose(float(have), want, rel_tol=1e-6, abs_tol=1e-9)
    return have == want


# ---------------------------------------------------------------------------------------------
# Algorithm 1: a variant and band per push under a union bound

BAND_LADDER = (1.0, 1.5, 2.0, 3.0)  # d_e and theta_e widened by these factors


def choose_schedule(costs, uppers, rounds: int, target: float) -> list[int]:
    """Option index per round, the least total cost whose per-round upper bounds sum to at most
    1 - target (the union bound keeps the final region's containment at least target): one
    option for every round, or a cheaper one for the first rounds and another for the rest.
    EvtjaxError when no option meets it."""
    costs, uppers = np.asarray(costs, float), np.asarray(uppers, float)
    budget = 1.0 - target
    best, best_cost = None, math.inf
    for b in range(len(costs)):
        if rounds * uppers[b] > budget:
            continue
        for a in range(len(costs)):
            m = 0
            if a != b and uppers[a] > uppers[b] and costs[a] < costs[b]:
                m = min(rounds, int((budget - rounds * uppers[b]) / (uppers[a] - uppers[b])))
            elif a != b:
                continue
            cost = m * costs[a] + (rounds - m) * costs[b]
            if cost < best_cost:
                best, best_cost = [a] * m + [b] * (rounds - m), cost
    if best is None:
        least = float(uppers.min()) if len(uppers) else 1.0
        raise EvtjaxError(
            f"--target-containment: {target:g} cannot be met: the least per-push upper bound "
            f"in the calibration is {least:.3g}, and {rounds} pushes need at most "
            f"{budget / rounds:.3g} each (calibrate on more trials, or use fewer --pushes)"
        )
    return best


def estimate_options(
    calib: dict, spec, contacts, d_e: float, theta_e: float, alpha: float
) -> list[dict]:
    """Algorithm 1's options (variant, band scale) with their per-push upper bounds and costs.

    contacts: the trial's candidates (M,); a push's bound is the largest over the valid ones
    (the choice is made before the rounds, whichever candidate each round picks). alpha: rad,
    the friction half angle the algorithm may assume (0: none, the worst delta - alpha). The
    cost is the band's half spread (rad): the rays of C_p, and of [n_r, n_l] for +C_n."""
    valid = np.asarray(contacts.valid, bool)
    if not valid.any():
        raise EvtjaxError(f"{spec.name}: no valid contact candidates to choose pushes from")
    delta = np.asarray(contacts.delta, float)[valid]
    edges = np.asarray(contacts.edge_id)[valid]
    x = {}  # edge kind -> the deltas of its candidates
    for e, dl in zip(edges, delta, strict=True):
        x.setdefault("straight" if spec.edges[int(e)].straight else "curved", []).append(dl)
    options, first_error = [], None
    for variant in REGION_RULES:
        for scale in BAND_LADDER:
            key = {
                "category": spec.category,
                "d_e_mm": scale * d_e * 1e3,
                "theta_e_deg": scale * math.degrees(theta_e),
                "applied_scale": 1.0 / scale,
                "normal_error_scale": 1.0,  # the true normal within the perceived bound
            }
            try:
                upper = max(
                    rule_bound(calib, variant, key | {"edge": kind}, math.degrees(max(v) - alpha))
                    for kind, v in x.items()
                )
            except EvtjaxError as err:
                first_error = first_error or err
                continue
            spread = scale * theta_e if variant == "evt1" else max(delta.max(), scale * theta_e)
            options.append({"variant": variant, "scale": scale, "upper": upper, "cost": spread})
    if not options:
        raise first_error
    return options


def estimate_schedule(
    calib: dict, spec, contacts, config, alpha: float, target: float
) -> tuple[tuple[tuple[str, float], ...], list[float]]:
    """(schedule, per-round upper bounds): Algorithm 1's (variant, scale) per push for
    `config` (its d_e, theta_e, pushes) meeting `target` by the union bound."""
    options = estimate_options(calib, spec, contacts, config.d_e, config.theta_e, alpha)
    # Ties: the narrower d_e, then C_p (inside +C_n, so it cuts at least as much).
    costs = [o["cost"] + 1e-6 * o["scale"] + 1e-9 * (o["variant"] == "band") for o in options]
    chosen = choose_schedule(costs, [o["upper"] for o in options], config.pushes, target)
    schedule = tuple((options[i]["variant"], options[i]["scale"]) for i in chosen)
    return schedule, [options[i]["upper"] for i in chosen]


def predicted_containment(uppers, pushed) -> np.ndarray:
    """(B,) the union bound on containment after the pushes made: 1 - the sum of the per-round
    upper bounds `uppers` (T,) over the rounds each trial pushed in, `pushed` (B, T) bool."""
    pushed = np.asarray(pushed, bool)
    return 1.0 - (pushed * np.asarray(uppers, float)[: pushed.shape[1]]).sum(axis=1)


# ---------------------------------------------------------------------------------------------
# ZMTEP: calibrated success of the stable configurations


def configuration_success(
    calib: dict, category: str, alpha: float, delta, separation_ratio
) -> np.ndarray:
    """(K,) lower bounds on each configuration's success (one push translating within
    2 deg), from the zmtep_push bins of its separation bin at alpha / delta: alpha (rad) the
    assumed friction's half angle, delta (K,) rad the configurations' larger normal bound,
    separation_ratio (K,) their contact separation over the CoM region's width across the push
    (evtjax.zmtep.planner.separation_over_region_width)."""
    ratio = alpha / np.maximum(np.asarray(delta, float), 1e-9)
    keys = [
        {"category": category, "separation_bin": int(b)} for b in separation_bin(separation_ratio)
    ]
    return np.array(
        [1.0 - rule_bound(calib, "zmtep_push", k, r) for k, r in zip(keys, ratio, strict=True)]
    )


def calibrated_stable(calib: dict, category: str, stable) -> StableSet:
    """The stable set (evtjax.zmtep.planner.StableSet) with each configuration's calibrated
    success at alpha_assumed / delta in the bin of its own contact separation over the region's
    width, which then ranks the configurations first."""
    c = stable.configs
    *_, separation = separation_over_region_width(c["contacts"], c["direction"], stable.region.hull)
    success = configuration_success(
        calib, category, math.atan(stable.assumed_mu_p), c["delta"], separation
    )
    return dataclasses.replace(stable, success=success)


def plan_success(push_success) -> float:
    """A plan's predicted success: 1 - the sum of its pushes' failure bounds (union bound), at
    least 0. push_success: each push's calibrated success."""
    return max(0.0, 1.0 - sum(1.0 - float(s) for s in push_success))
