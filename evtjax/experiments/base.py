"""What every experiment is and the pieces they share.

An experiment declares the study fields it takes (with defaults, ranges and what they mean),
checks a parsed study against the library, runs one chunk (static size `chunk_size`) from the
sampled parameters and a key of its own, and returns one column per outcome. Each lives in a
module of its own beside its fields (`fields()`); `registry` collects them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import quantities
from evtjax.calibrated import load_calibration
from evtjax.errors import EvtjaxError, input_error
from evtjax.objects import ObjectSpec, reaches_second_contact, sample_in_convex_polygon
from evtjax.schema import Field, Study
from evtjax.sim.config import (
    ENGINES,
    LIMIT_SURFACES,
    PRESSURE_MODELS,
    PushConfig,
    QuasistaticConfig,
)
from evtjax.sim.push import make_params
from evtjax.sim.scene import SceneConfig, build_scene

if TYPE_CHECKING:
    from evtjax.sim.scene import Scene
    from evtjax.types import PushParams


def validate_block_objects(study: Study, library) -> None:
    """The checks every experiment shares (each calls this from its own validate): the pressure
    model against the engine, lead-block objects for true.com = 'blocks', and draws that can be
    made on every object (a CoM margin that leaves part of the hull, contacts clear of the
    corners), so that a study which would fail in its first chunk is refused before DIR is
    written."""
    _validate_draws(study, library)
    engine = ENGINES[study.values["physics.engine"]]
    if study.values["physics.pressure"] not in engine.pressures and engine.simulates:
        raise input_error(
            study.path,
            "physics.pressure",
            "'pads' or 'corners' with a MuJoCo engine ('uniform' is the quasi-static engine's)",
            "uniform",
        )
    if study.values["true.com"] == "blocks":
        for i, name in enumerate(study.objects):
            if not library[name].configs:
                raise input_error(
                    study.path,
                    f"objects[{i}]",
                    "objects with lead-block configurations when true.com = 'blocks'",
                    name,
                )


def _validate_draws(study: Study, library) -> None:
    v = study.values
    if v.get("true.com") == "hull" and v.get("true.com_margin_mm") is not None:
        margin = v["true.com_margin_mm"] * 1e-3
        for i, name in enumerate(study.objects):
            hull = library[name].polygon.convex_hull
            if margin > 0 and not hull.buffer(-margin).area > 0:
                raise input_error(
                    study.path,
                    "true.com_margin_mm",
                    f"a margin that leaves part of the convex hull of {name} (objects[{i}]) to "
                    f"draw CoMs in; it has none {margin * 1e3:g} mm from its rim",
                    v["true.com_margin_mm"],
                )
    if v.get("contacts.corner_margin_mm") is not None:
        edges, margin = v["contacts.edges"], v["contacts.corner_margin_mm"] * 1e-3
        d_e = v["assumed.d_e_mm"] * 1e-3
        for i, name in enumerate(study.objects):
            spec = library[name]
            if edges != "any" and not any(e.straight == (edges == "straight") for e in spec.edges):
                continue  # no such edges at all: single_push's own check says so
            if _single_contact_arc(spec, edges, margin, d_e).size == 0:
                raise input_error(
                    study.path,
                    "contacts.corner_margin_mm",
                    f"a margin that leaves contacts on {name} (objects[{i}]); it has none on "
                    f"{edges} edges {margin * 1e3:g} mm clear of its corners where a finger "
                    f"within d_e {d_e * 1e3:g} mm touches one wall only",
                    v["contacts.corner_margin_mm"],
                )


def check_calibration(study: Study, field: str) -> dict | None:
    """The calibration file a study names in `field` (None when it names none), read and checked
    as the commands' --calibration is; EvtjaxError naming the study file and the field."""
    path = study.values[field]
    if path is None:
        return None
    try:
        return load_calibration(path)
    except EvtjaxError as err:
        raise input_error(
            study.path, field, f"a calibration file from `evtjax calibrate` ({err})", path
        ) from None


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A study's experiment. run_chunk(study, spec, params, key, trials) -> columns; validate(
    study, library) checks a parsed study against the library beyond its fields (by default the
    lead-block objects that true.com = 'blocks' needs, a field every experiment takes).
    pushes_per_trial(study): about how many pushes of its main engine a trial makes, so that a
    progress bar can move inside the first chunk (None: the runner learns it from that chunk)."""

    name: str
    description: str
    fields: Mapping[str, Field]
    run_chunk: Callable
    validate: Callable = validate_block_objects
    conditions: tuple[str, ...] = ()
    pushes_per_trial: Callable | None = None


def physics_fields(
    engines: tuple[str, ...], *, mu_p, com: str, distance_mm: float
) -> dict[str, Field]:
    """The push and the true quantities. The defaults experiments differ in (the true friction,
    where the true CoMs come from, the push length) are arguments: each experiment declares its
    own, with the reason, beside its other fields."""
    return {
        "physics.engine": Field(
            "choice",
            engines[0],
            "push outcome source: 'mvt' lets the MVT itself "
            "decide (ideal quasi-static pushing, no simulation)",
            choices=engines,
        ),
        "physics.pressure": Field(
            "choice", "pads", "ground pressure model", choices=PRESSURE_MODELS
        ),
        "physics.limit_surface": Field(
            "choice",
            "exact",
            "the quasi-static engine's limit surface: from the supports, or its ellipsoid",
            choices=LIMIT_SURFACES,
        ),
        "physics.speed_mm_s": quantities.SPEED.field("finger speed", kind="dist"),
        "physics.distance_mm": quantities.DISTANCE.field("push length", default=distance_mm),
        "true.mu_p": quantities.MU_P.field(
            "true pusher-object friction", kind="dist", default=mu_p
        ),
        "true.mu_g": quantities.MU_G.field("true object-ground friction", kind="dist"),
        "true.com_margin_mm": Field(
            "number", 3.0, "CoMs drawn in the hull keep this far from its rim", lo=0.0, hi=50.0
        ),
        "true.com": Field(
            "choice",
            com,
            "CoM source: uniform in the hull, or the lead-block configurations in turn",
            choices=("hull", "blocks"),
        ),
    }


ERROR_FIELDS = {
    "assumed.d_e_mm": quantities.D_E.field("assumed contact position error bound"),
    "assumed.theta_e_deg": quantities.THETA_E.field("assumed push direction error bound"),
    "assumed.theta_pt_deg": Field("number", 1.0, "pure-translation threshold", lo=0.0, hi=45.0),
    "assumed.applied_scale": Field(
        "number",
        1.0,
        "execution errors are drawn uniformly within this "
        "multiple of the assumed bounds (> 1 tests bound violations)",
        lo=0.0,
        hi=10.0,
    ),
}


def engine_choices() -> tuple[str, ...]:
    """Every push source, native MuJoCo first (the studies' default)."""
    return tuple(ENGINES)


def rerun_columns(values: Mapping, n: int, limit_surface: bool = False) -> dict:
    """(n,) columns of the fixed physics settings `evtjax push` needs, besides the per-trial
    columns, to rerun a trial (the reports' lists of unexplained failures)."""
    out = {
        "physics_engine": np.full(n, values["physics.engine"]),
        "physics_pressure": np.full(n, values["physics.pressure"]),
        "physics_distance_mm": np.full(n, float(values["physics.distance_mm"])),
    }
    if limit_surface:
        out["physics_limit_surface"] = np.full(n, values["physics.limit_surface"])
    return out


def push_config(values: Mapping) -> PushConfig:
    """How a study's pushes run besides the trial quantities (the quasi-static engine's surface)."""
    return PushConfig(quasistatic=QuasistaticConfig(limit_surface=values["physics.limit_surface"]))


_SCENES: dict = {}
_ARCS: dict = {}  # (object, edges, corner margin, d_e) -> single-contact arc lengths (m)


def cached_scene(spec: ObjectSpec, pressure: str, pusher: str = "finger", **options) -> Scene:
    """One scene per object, pressure model and pusher for the whole process (compiles are per
    scene). options: further SceneConfig fields (e.g. max_stroke for the jaw)."""

    key = (str(spec.source), spec.name, pressure, pusher, tuple(sorted(options.items())))
    if key not in _SCENES:
        _SCENES[key] = build_scene(spec, SceneConfig(pressure=pressure, pusher=pusher, **options))
    return _SCENES[key]


def _single_contact_arc(spec: ObjectSpec, edges: str, corner_margin: float, d_e: float):
    """The admissible arc lengths where a finger touches one wall only, once per object and
    setting for the whole process (the distance tables cost most of a small chunk)."""
    key = (str(spec.source), spec.name, edges, float(corner_margin), float(d_e))
    if key not in _ARCS:
        arc = spec.admissible_arc(corner_margin, edges)
        point, normal, _ = spec.boundary.at(arc)
        arc = arc[~reaches_second_contact(point, normal, spec.outline_samples(), d_e=d_e)]
        arc.setflags(write=False)
        _ARCS[key] = arc
    return _ARCS[key]


def sample_contacts(
    spec: ObjectSpec, key: jax.Array, n: int, edges: str, corner_margin: float, d_e: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 2) m contact points uniform in arc length over the chosen edges ('any', 'straight',
    'curved'), at least `corner_margin` m along the boundary from any corner and not where the
    finger, within d_e, can reach a second wall (objects.reaches_second_contact), with the
    inward normal (n, 2) of their segment and their edge id (n,)."""

    arc = _single_contact_arc(spec, edges, corner_margin, d_e)
    if arc.size == 0:
        raise input_error(
            spec.source,
            "contacts",
            f"{edges} edges with contacts {corner_margin * 1e3:g} mm "
            "clear of corners; the object has none",
        )
    point, normal, segment = spec.boundary.at(
        arc[np.asarray(jax.random.choice(key, arc.size, (n,)))]
    )
    return point, normal, spec.segment_edge[segment]


def sample_coms(
    spec: ObjectSpec, key: jax.Array, n: int, source: str, trials: np.ndarray, margin: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) m true CoMs and the lead-block configuration name of each ('' for the hull).
    'hull': uniform in the convex hull shrunk by `margin` m (a CoM at the very rim tips the object
    over when pushed, which says nothing about the theorems)."""
    if source == "hull":
        inner = spec.polygon.convex_hull.buffer(-margin) if margin > 0 else spec.polygon.convex_hull
        vertices = np.asarray(inner.exterior.coords)[:-1]
        com = sample_in_convex_polygon(key, jnp.asarray(vertices), n)
        return np.asarray(com, dtype=float), np.array([""] * n)
    names = sorted(spec.configs)
    config = np.array([names[i % len(names)] for i in trials])
    coms = {c: spec.mass_properties(c).com_xy for c in names}
    return np.stack([coms[c] for c in config]), config


def deg(angle_rad) -> np.ndarray:
    return np.degrees(np.asarray(angle_rad, dtype=float))


def hull_mass_config(spec: ObjectSpec) -> str:
    """The lead-block configuration whose mass and inertia a CoM drawn in the hull takes (the
    CoM moved, the mass kept): 'A' where the object has it, else '' (the shell alone)."""
    return "A" if "A" in spec.configs else ""


def mass_configs(study: Study, spec: ObjectSpec, config: np.ndarray) -> np.ndarray:
    """(B,) str: the configuration whose mass and inertia each trial's physics uses (the
    `mass_config` column; `evtjax push --config` with `--com-mm` reruns it): a trial's own for
    lead-block CoMs, else hull_mass_config."""
    if study.values["true.com"] == "blocks":
        return np.asarray(config)
    return np.full(len(config), hull_mass_config(spec))


def trial_physics_params(
    study: Study, spec: ObjectSpec, params: dict, com: np.ndarray, config: np.ndarray
) -> PushParams:
    """(B,) PushParams of a chunk's true quantities: mass and inertia of each trial's
    `mass_configs`, the CoM drawn, and the drawn frictions and speeds."""

    v = study.values
    speed = params["physics_speed_mm_s"] * 1e-3
    if v["true.com"] == "blocks":
        per_config = {c: make_params(spec, 1, config=c) for c in set(config)}
        stacked = jax.tree_util.tree_map(
            lambda *xs: jnp.concatenate(xs), *[per_config[c] for c in config]
        )
        return dataclasses.replace(
            stacked,
            mu_p=jnp.asarray(params["true_mu_p"]),
            mu_g=jnp.asarray(params["true_mu_g"]),
            speed=jnp.asarray(speed),
        )
    return make_params(
        spec,
        len(com),
        config=hull_mass_config(spec) or None,
        com=com,
        mu_p=params["true_mu_p"],
        mu_g=params["true_mu_g"],
        speed=speed,
    )
