"""The Python API: `import evtjax`, then the calls below (each also `evtjax.<name>`).

Units are SI throughout: metres, radians, m/s, m^2; points and directions in the object frame O
(origin at the outline's area centroid, the object at its canonical pose). Results are frozen
dataclasses with `to_dict()` (plain Python values, JSON-ready) and, where a picture helps,
`plot(ax=None)` (matplotlib is imported only then). Nothing here prints; long work takes an
optional `progress_fn(done, total, label)`.

    >>> import evtjax
    >>> spec = evtjax.load_object("rectangle")
    >>> out = evtjax.estimate_com(spec, engine="mvt", pushes=4, exact_normals=True)
    >>> out.contained
    True

The heavy modules (JAX, MuJoCo) are imported when a call needs them, so `import evtjax` is quick.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from evtjax import _API
from evtjax.errors import EvtjaxError, input_error
from evtjax.objects import ObjectSpec, get_object
from evtjax.objects import load_object as _load_asset
from evtjax.sim.config import MU_G, MU_P, SIMULATORS

if TYPE_CHECKING:  # the heavy types, for the signatures only
    import pyarrow
    from matplotlib.axes import Axes

    from evtjax.pipeline import SingleEstimate, SingleTranslation
    from evtjax.replay.heldout import HeldOut
    from evtjax.zmtep.planner import Plan, StableSet, TranslateConfig

# The names `import evtjax` exports, listed once in evtjax/__init__.py (it must not import this).
__all__ = list(_API)

ObjectLike = str | os.PathLike | ObjectSpec
Progress = Callable[[int, int, str], None]
ESTIMATE_METHODS = ("evt", "evt1", "qp-uniform", "qp-evt", "pushnet")
PUSH_ENGINES = SIMULATORS


def _axes(ax):
    """ax, or a new figure's axes (equal aspect, mm)."""
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(6, 5.5))
    ax.set_aspect("equal")
    return ax


def _plain(value):
    """numpy values as plain Python (lists, floats, bools) for to_dict."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


# ---------------------------------------------------------------------------------------------
# Objects


def load_object(name_or_path: ObjectLike) -> ObjectSpec:
    """An object of the library by name, or an asset TOML file by path (validated; outline,
    hull and lead-block cells in m in O). An ObjectSpec is returned as it is.

    >>> spec = evtjax.load_object("hexagon")
    >>> spec.name, spec.category, sorted(spec.configs)
    ('hexagon', 'convex_polygonal', ['A', 'B', 'C'])
    >>> evtjax.load_object(spec.source).name
    'hexagon'
    """
    if isinstance(name_or_path, ObjectSpec):
        return name_or_path
    text = os.fspath(name_or_path)
    if isinstance(name_or_path, os.PathLike) or text.endswith(".toml") or os.sep in text:
        return _load_asset(Path(text))
    return get_object(text)


def _coms(spec: ObjectSpec, coms, blocks: str | None, batch: int) -> np.ndarray:
    """(B, 2) m true CoMs, each inside the hull: `coms` ((2,) or (B, 2)), else those of blocks,
    else the origin (the outline's centroid)."""
    from evtjax.objects import true_com

    if coms is None:
        com, _ = true_com(spec, None, blocks, default=None, source="push")
        return np.broadcast_to(com, (batch, 2)).copy()
    coms = np.broadcast_to(np.asarray(coms, dtype=float), (batch, 2)).copy()
    for i, com in enumerate(coms):
        true_com(spec, com, None, source="push", fields=(f"coms[{i}]", "blocks"))
    return coms


# ---------------------------------------------------------------------------------------------
# Pushes


@dataclasses.dataclass(frozen=True)
class PushBatch:
    """B single-finger pushes and their outcomes (docs/physics.md "Outcome of a push").

    contact: (B, 2) m, the actual contact on the outline in O. direction: (B, 2) unit, the push
    direction. com: (B, 2) m, the true CoM. dtheta: (B,) rad, the object's rotation
    (counter-clockwise positive). displacement: (B, 2) m, of O's origin. initial_sense: (B,)
    int, the sign of the first 2 mm's rotation (0: none). slid: (B,) m along the outline.
    touched, contact_lost, broken, at_rest: (B,) bool. max_penetration: (B,) m.
    finger_contacts: (B,) int, the most separate finger contacts at once.
    """

    object: str
    engine: str
    contact: np.ndarray
    direction: np.ndarray
    com: np.ndarray
    dtheta: np.ndarray
    displacement: np.ndarray
    initial_sense: np.ndarray
    slid: np.ndarray
    touched: np.ndarray
    contact_lost: np.ndarray
    max_penetration: np.ndarray
    broken: np.ndarray
    at_rest: np.ndarray
    finger_contacts: np.ndarray

    def __len__(self) -> int:
        return len(self.dtheta)

    def __getitem__(self, i: int) -> Push:
        rows = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        row = {k: v if k in ("object", "engine") else v[i] for k, v in rows.items()}
        return Push(**{k: _plain(v) if np.ndim(v) == 0 else v for k, v in row.items()})

    def to_dict(self) -> dict:
        """Every field as plain lists (SI units)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def plot(self, ax=None) -> Axes:
        """The object (mm) with each push as an arrow, red where it turned the object
        counter-clockwise, blue clockwise; returns the axes."""
        ax = _axes(ax)
        _draw_outline(ax, self.object)
        for p, d, turn in zip(self.contact, self.direction, self.dtheta, strict=True):
            colour = "tab:red" if turn > 0 else "tab:blue"
            start = (p - 0.02 * d) * 1e3
            ax.annotate(
                "", xy=p * 1e3, xytext=start, arrowprops=dict(arrowstyle="->", color=colour)
            )
        ax.set_title(f"{self.object}: {len(self)} pushes, {self.engine}")
        return ax


@dataclasses.dataclass(frozen=True)
class Push(PushBatch):
    """One push of a PushBatch: the same fields, without the batch axis (dtheta a float)."""

    def __len__(self) -> int:
        return 1

    def plot(self, ax=None) -> Axes:
        """The object (mm) before the push and after it (dashed, moved and turned), the push
        arrow and the true CoM; returns the axes."""
        from evtjax import geometry

        ax = _axes(ax)
        spec = get_object(self.object)
        _draw_outline(ax, self.object)
        after = geometry.rotate(spec.outline, self.dtheta) + self.displacement
        closed = np.vstack([after, after[:1]]) * 1e3
        ax.plot(closed[:, 0], closed[:, 1], "--", color="tab:grey", label="after the push")
        start = (self.contact - 0.02 * self.direction) * 1e3
        ax.annotate(
            "", xy=self.contact * 1e3, xytext=start, arrowprops=dict(arrowstyle="->", lw=1.6)
        )
        ax.plot(*(self.com * 1e3), "o", color="tab:green", mec="k", label="true CoM")
        ax.set_title(f"{self.object}, {self.engine}: dtheta {math.degrees(self.dtheta):+.2f} deg")
        ax.legend(fontsize=8)
        return ax


def _draw_outline(ax, name: str) -> None:
    from evtjax.report import draw_outline

    draw_outline(ax, get_object(name))


def push_batch(
    obj: ObjectLike,
    contacts,
    directions=None,
    *,
    coms=None,
    blocks: str | None = None,
    mu_p=MU_P,
    mu_g=MU_G,
    speed=0.05,
    distance: float = 0.05,
    engine: str | None = None,
    pressure: str = "pads",
    limit_surface: str = "exact",
) -> PushBatch:
    """B straight-line single-finger pushes from the object's canonical pose, in one batch.

    contacts: (B, 2) m in O, each within 5 mm of the outline (projected onto it).
    directions: (B, 2) in O (normalised here); None: the inward normal at each contact.
    coms: (2,) or (B, 2) m, the true CoM, inside the convex hull; None: that of `blocks`, else
    the outline's centroid (the origin). blocks: the lead-block configuration for mass and
    inertia (None: the shell alone). mu_p, mu_g: () or (B,) pusher-object and object-ground
    friction. speed: () or (B,) m/s. distance: m of finger travel after the touch.
    engine: "mujoco" (native), "mjx" or "quasistatic"; None: the fastest on this machine.

    >>> out = evtjax.push_batch(
    ...     "rectangle", [[0.06, 0.01], [0.06, -0.01]], [[-1.0, 0.0], [-1.0, 0.0]],
    ...     engine="quasistatic")
    >>> len(out), bool(out.dtheta[0] > 0 > out.dtheta[1])
    (2, True)
    """
    from evtjax.pipeline import Trial
    from evtjax.sim import push as sim_push
    from evtjax.sim.scene import SceneConfig, build_scene

    if engine is not None and engine not in PUSH_ENGINES:
        raise input_error("push", "engine", f"one of {', '.join(PUSH_ENGINES)}", engine)
    spec = load_object(obj)
    contacts = np.atleast_2d(np.asarray(contacts, dtype=float))
    if contacts.ndim != 2 or contacts.shape[1] != 2:
        raise input_error("push", "contacts", "(B, 2) points in m", contacts.shape)
    batch = len(contacts)
    scene = build_scene(spec, SceneConfig(pressure=pressure))
    snapped = [sim_push.snap_to_outline(scene, c) for c in contacts]
    if directions is None:
        directions = np.array([normal for _, normal in snapped])
    directions = np.broadcast_to(np.asarray(directions, dtype=float), (batch, 2))
    if not np.all(np.linalg.norm(directions, axis=1) > 0):
        raise input_error("push", "directions", "non-zero (B, 2) vectors")
    com = _coms(spec, coms, blocks, batch)
    params = sim_push.make_params(
        spec, batch, config=blocks, com=com, mu_p=mu_p, mu_g=mu_g, speed=speed
    )
    pushes = sim_push.finger_pushes(
        np.array([p for p, _ in snapped]), directions, distance=distance
    )
    config = Trial(spec, limit_surface=limit_surface).push_config()
    engine = engine or sim_push.default_engine()
    out = sim_push.push(scene, params, pushes, engine=engine, config=config)
    outcome = {
        f.name: np.asarray(getattr(out, f.name))
        for f in dataclasses.fields(PushBatch)
        if f.name not in ("object", "engine", "com")
    }
    return PushBatch(object=spec.name, engine=engine, com=com, **outcome)


def push(obj: ObjectLike, contact, direction=None, **options) -> Push:
    """One push: `push_batch` with one contact (2,) m and direction (2,) (None: the inward
    normal), the same keyword options (com (2,) m, blocks, mu_p, mu_g, speed m/s, distance m,
    engine, pressure, limit_surface).

    >>> out = evtjax.push("rectangle", (0.06, 0.01), (-1.0, 0.0), engine="quasistatic")
    >>> out.dtheta > 0, out.to_dict()["touched"]
    (True, True)
    """
    directions = None if direction is None else [direction]
    if "com" in options:
        options["coms"] = options.pop("com")
    return push_batch(obj, [contact], directions, **options)[0]


# ---------------------------------------------------------------------------------------------
# Estimating the CoM


@dataclasses.dataclass(frozen=True)
class Estimate:
    """Algorithm 1 (or a baseline) on one trial.

    method: the one that ran. true_com, estimate: (2,) m in O; error: m between them.
    regions: the CoM region's outline (K, 2) m after every push, regions[0] before any (empty
    for qp-uniform and pushnet, which keep no region). areas: (len(regions),) m^2.
    contained: the true CoM in the final region (None without a region). n_pushes: pushes made.
    trial: the pipeline's record (the Algorithm 1 or baseline record, the contact candidates).
    """

    object: str
    method: str
    true_com: np.ndarray
    estimate: np.ndarray
    error: float
    regions: tuple
    areas: np.ndarray
    contained: bool | None
    n_pushes: int
    trial: SingleEstimate = dataclasses.field(repr=False)

    def to_dict(self) -> dict:
        """The JSON of `evtjax estimate --json` (mm and degrees, as its keys say)."""
        return self.trial.summary()

    def plot(self, ax=None) -> Axes:
        """Like the paper's Fig. 9 (mm): the regions after each push (darker = later), the
        pushes, the true and the estimated CoM; returns the axes."""
        from evtjax.report import draw_estimate

        ax = _axes(ax)
        draw_estimate(ax, self.trial)
        return ax


def estimate_com(
    obj: ObjectLike,
    method: str = "evt",
    *,
    com=None,
    blocks: str | None = None,
    mu_p: float = MU_P,
    mu_g: float = MU_G,
    speed: float = 0.05,
    engine: str | None = None,
    pressure: str = "pads",
    pushes: int = 8,
    d_e: float = 2e-3,
    theta_e: float = math.radians(3.0),
    exact_normals: bool = False,
    px_per_m: float = 2000.0,
    seed: int = 0,
    calibration: str | os.PathLike | None = None,
    target_containment: float | None = None,
    progress_fn: Progress | None = None,
) -> Estimate:
    """Estimates one object's CoM by pushing, as `evtjax estimate` does (same seed, same
    result; `evtjax.estimate` is the package of the algorithms, hence the name).

    method: "evt" (Algorithm 1 with +C_n), "evt1" (with C_p), "qp-evt", "qp-uniform" (the QP
    baselines) or "pushnet". com: (2,) m, the true CoM; None: that of `blocks` (default A).
    mu_p, mu_g: the true frictions; speed: m/s. engine: "mujoco", "mjx", "quasistatic" or "mvt"
    (the MVT's votes, no simulation); None: the fastest simulator here. pushes: most pushes.
    d_e (m), theta_e (rad): the assumed execution error bounds. exact_normals: candidates on
    the true outline instead of the synthetic camera's (px_per_m). calibration and
    target_containment: as `evtjax estimate --calibration --target-containment`.
    progress_fn(done, total, label) hears each push round.

    >>> out = evtjax.estimate_com("hexagon", blocks="B", engine="mvt", exact_normals=True)
    >>> out.contained, len(out.regions) == out.n_pushes + 1
    (True, True)
    >>> bool(out.areas[-1] < out.areas[0])
    True
    """
    from evtjax import pipeline

    if method not in ESTIMATE_METHODS:
        raise input_error("estimate", "method", f"one of {', '.join(ESTIMATE_METHODS)}", method)
    trial = pipeline.Trial(
        load_object(obj), com, blocks, mu_p, mu_g, speed, engine, pressure, seed=seed
    )
    settings = pipeline.EstimateSettings(
        method,
        pushes,
        d_e,
        theta_e,
        px_per_m,
        exact_normals,
        None if calibration is None else Path(calibration),
        target_containment,
    )
    return _estimate(pipeline.run_estimate(trial, settings, progress_fn=progress_fn))


def _estimate(single: SingleEstimate) -> Estimate:
    from evtjax import region
    from evtjax.estimate.output import region_outline_mm

    summary = single.summary()
    outlines = tuple(np.asarray(region_outline_mm(single.grid, r)) * 1e-3 for r in single.regions)
    areas = np.array([float(region.area(single.grid, r)) for r in single.regions])
    return Estimate(
        object=single.spec.name,
        method=single.method,
        true_com=np.asarray(single.com, dtype=float),
        estimate=np.asarray(summary["estimate_mm"]) * 1e-3,
        error=summary["error_mm"] * 1e-3,
        regions=outlines,
        areas=areas,
        contained=summary["contained"],
        n_pushes=summary["n_pushes"],
        trial=single,
    )


# ---------------------------------------------------------------------------------------------
# Translating


@dataclasses.dataclass(frozen=True)
class TranslationPlan:
    """A modified-ZMTEP plan: one or two two-finger pushes towards `target` (2,) m.

    plan: the planner's Plan (pushes with contacts (2, 2) m, direction, distance m, width m).
    stable: the stable configurations it chose from (StableSet). n_configurations: how many.
    spans_plane: their directions positively span the plane. assumed_mu_p: the friction the
    plan relies on (asserted, or the nominal one).
    """

    object: str
    target: np.ndarray
    plan: Plan = dataclasses.field(repr=False)
    stable: StableSet = dataclasses.field(repr=False)

    @property
    def n_configurations(self) -> int:
        return len(self.stable)

    @property
    def spans_plane(self) -> bool:
        return self.stable.spans_plane

    @property
    def assumed_mu_p(self) -> float:
        return self.stable.assumed_mu_p

    def to_dict(self) -> dict:
        """The plan as `evtjax translate --json` gives it (mm and degrees, as the keys say)."""
        from evtjax.pipeline import _plan_push_json

        return {
            "object": self.object,
            "target_mm": _plain(np.round(self.target * 1e3, 3)),
            "n_configurations": self.n_configurations,
            "spans_plane": self.spans_plane,
            "assumed_mu_p": round(self.assumed_mu_p, 4),
            "plan": [_plan_push_json(p) for p in self.plan.pushes],
            "n_pushes": len(self.plan.pushes),
            "detour": round(self.plan.detour, 4),
            "plan_note": self.plan.note,
        }

    def plot(self, ax=None) -> Axes:
        """Like Fig. 16 (mm): the CoM region, stable directions and the plan; returns the axes."""
        from evtjax.report import draw_translation

        ax = _axes(ax)
        draw_translation(ax, get_object(self.object), self.stable, self.plan)
        return ax


def plan_translation(
    obj: ObjectLike,
    region,
    target,
    *,
    exact_normals: bool = False,
    px_per_m: float = 2000.0,
    d_e: float = 2e-3,
    seed: int = 0,
    config: TranslateConfig | None = None,
) -> TranslationPlan:
    """Plans a pure translation by `target` (2,) m with the modified ZMTEP, tolerating every CoM
    in `region` ((K, 2) m outline in O, e.g. `estimate_com(...).regions[-1]`, or an Estimate).
    The contact candidates are perceived (px_per_m) or exact (exact_normals); config: the
    planner's settings (zmtep.planner.TranslateConfig: stroke, tolerance, assumed friction).

    >>> est = evtjax.estimate_com("mit-rect1", "evt1", com=(0.005, -0.003), engine="mvt")
    >>> plan = evtjax.plan_translation("mit-rect1", est, (0.08, -0.06))
    >>> plan.spans_plane, 1 <= len(plan.plan.pushes) <= 2
    (True, True)
    """
    import jax

    from evtjax import pipeline
    from evtjax.zmtep import planner

    spec = load_object(obj)
    outline = region.regions[-1] if isinstance(region, Estimate) else np.asarray(region, float)
    if outline.ndim != 2 or len(outline) < 3:
        raise input_error(
            "plan_translation", "region", "an outline (K >= 3, 2) in m", outline.shape
        )
    config = config or planner.TranslateConfig()
    key_perception, key_pairs = jax.random.split(jax.random.fold_in(jax.random.key(seed), 5))
    settings = pipeline.EstimateSettings(d_e=d_e, px_per_m=px_per_m, exact_normals=exact_normals)
    contacts = pipeline.contact_candidates(spec, settings, key_perception)
    kept = planner.PlanningRegion.from_outline(outline, "estimate")
    stable = planner.plan_configurations(spec, contacts, kept, key_pairs, config=config)
    target = np.asarray(target, dtype=float)
    plan = planner.plan_translation(stable, target, config)
    return TranslationPlan(spec.name, target, plan, stable)


@dataclasses.dataclass(frozen=True)
class Translation:
    """A CoM region estimated (or read), a plan, and its execution with the two-finger pusher.

    translation_error: m between the final position and the target. rotation_error: rad, the
    final rotation. final_pose: (3,) [x m, y m, theta rad]. plan: the TranslationPlan.
    """

    object: str
    translation_error: float
    rotation_error: float
    final_pose: np.ndarray
    plan: TranslationPlan
    summary: dict = dataclasses.field(repr=False)

    def to_dict(self) -> dict:
        """The JSON of `evtjax translate --json` (mm and degrees, as its keys say)."""
        return dict(self.summary)

    def plot(self, ax=None) -> Axes:
        """The plan's figure (TranslationPlan.plot); returns the axes."""
        return self.plan.plot(ax)


def translate(
    obj: ObjectLike,
    target,
    *,
    com=None,
    blocks: str | None = None,
    mu_p: float = MU_P,
    speed: float = 0.05,
    engine: str | None = None,
    method: str | None = None,
    estimates: int = 3,
    exact_normals: bool = False,
    region_from: str | os.PathLike | None = None,
    asynchrony: float = 0.0,
    config: TranslateConfig | None = None,
    seed: int = 0,
    progress_fn: Progress | None = None,
) -> Translation:
    """Translates the object by `target` (2,) m as `evtjax translate` does: the CoM region from
    `estimates` estimates intersected (method None: evt1 where the assumed friction makes C_p
    sound, else evt) or read from `region_from` (a JSON with region_mm), a modified-ZMTEP plan,
    and its execution (engine "mvt" or None: on the fastest simulator here). com: (2,) m, the
    true CoM (None: that of `blocks`, default A); mu_p: the true friction (the plan sees only
    config.assumed_mu_p); speed: m/s; asynchrony: m, finger 1 touching later.

    >>> out = evtjax.translate("mit-rect1", (0.08, -0.06), com=(0.005, -0.003), engine="mvt",
    ...     estimates=1)
    >>> out.translation_error < 0.002
    True
    """
    from evtjax import pipeline

    if method is not None and method not in ESTIMATE_METHODS[:2] + ("qp-evt",):
        raise input_error(
            "translate", "method", "evt, evt1 or qp-evt (a region to plan from)", method
        )
    trial = pipeline.Trial(
        load_object(obj), com, blocks, mu_p=mu_p, speed=speed, engine=engine, seed=seed
    )
    settings = pipeline.EstimateSettings(method=method, exact_normals=exact_normals)
    translation = pipeline.TranslateSettings(
        target=tuple(float(v) for v in target),
        planner=config or _translate_config(),
        asynchrony=asynchrony,
        region_from=None if region_from is None else Path(region_from),
        estimates=estimates,
    )
    done: SingleTranslation = pipeline.run_translate(trial, settings, translation, progress_fn)
    s = done.summary
    return Translation(
        object=done.spec.name,
        translation_error=s["translation_error_mm"] * 1e-3,
        rotation_error=math.radians(s["rotation_error_deg"]),
        final_pose=np.array(
            [
                *np.asarray(s["final_pose_mm_deg"][:2]) * 1e-3,
                math.radians(s["final_pose_mm_deg"][2]),
            ]
        ),
        plan=TranslationPlan(done.spec.name, np.asarray(target, float), done.plan, done.stable),
        summary=s,
    )


def _translate_config() -> TranslateConfig:
    from evtjax.zmtep.planner import TranslateConfig

    return TranslateConfig()


# ---------------------------------------------------------------------------------------------
# Studies, results, calibration


@dataclasses.dataclass(frozen=True)
class StudyRun:
    """A study run into `out_dir` (a suite: each part into out_dir/<part>).

    parts: the study names (one for a single study). complete: every chunk of every part is
    done. report: the report.md written, or None.
    """

    out_dir: Path
    parts: tuple[str, ...]
    suite: bool
    complete: bool
    report: Path | None = None

    def results(self, part: str | None = None) -> pyarrow.Table:
        """load_results of the run (of `part` in a suite)."""
        return load_results(self.out_dir, part)

    def to_dict(self) -> dict:
        return {
            "out_dir": str(self.out_dir),
            "parts": list(self.parts),
            "suite": self.suite,
            "complete": self.complete,
            "report": None if self.report is None else str(self.report),
        }


def _toml_value(value) -> str:
    """A TOML value: strings, booleans, numbers, arrays and inline tables."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, Sequence):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise EvtjaxError(
        f"study: expected TOML values (str, bool, number, list, table), got {value!r}"
    )


def _study_toml(study: Mapping) -> str:
    """A study dict (as tomllib would read the file) as TOML text: top-level keys, then one
    [section] per table (a suite's [[parts]] as arrays of tables)."""
    lines, tables = [], []
    for key, value in study.items():
        if key == "parts" and isinstance(value, list):
            continue
        if isinstance(value, Mapping):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    for key, table in tables:
        lines += ["", f"[{key}]", *(f"{k} = {_toml_value(v)}" for k, v in table.items())]
    for part in study.get("parts", []) if isinstance(study.get("parts"), list) else []:
        scalars = {k: v for k, v in part.items() if not isinstance(v, Mapping)}
        lines += ["", "[[parts]]", *(f"{k} = {_toml_value(v)}" for k, v in scalars.items())]
        for key, table in part.items():
            if isinstance(table, Mapping):
                lines += [f"[parts.{key}]", *(f"{k} = {_toml_value(v)}" for k, v in table.items())]
    return "\n".join(lines) + "\n"


def run_study(
    study: str | os.PathLike | Mapping,
    out_dir: str | os.PathLike,
    *,
    report: bool = False,
    progress_fn: Progress | None = None,
) -> StudyRun:
    """Runs a study (resumable: chunks already done are kept) as `evtjax run` does in process.

    study: a study TOML file, or its contents as a dict (written to out_dir/study.toml, which
    the run then records). out_dir: where results.parquet and manifest.json go (a suite's parts
    into out_dir/<part>). report: also write report.md. progress_fn(done, total, label) hears
    the trials of each part as they finish.

    >>> study = {"name": "tiny", "experiment": "single_push", "objects": ["rectangle"],
    ...          "trials": 4, "physics": {"engine": "mvt"}}
    >>> run = evtjax.run_study(study, tmp / "tiny")
    >>> run.complete, run.results().num_rows
    (True, 4)
    """
    from evtjax.study.loading import load_studies
    from evtjax.study.runner import run_study as run_one
    from evtjax.study.store import check_run_dir, ensure_dir, is_complete, write_suite_index

    out_dir = Path(out_dir)
    if isinstance(study, Mapping):
        ensure_dir(out_dir)
        path = out_dir / "study.toml"
        path.write_text(_study_toml(study), encoding="utf-8")
        study = path
    studies = load_studies(Path(study))
    suite = any(s.part for s in studies)
    for s in studies:
        check_run_dir(s, out_dir / s.name if suite else out_dir)
    if suite:
        write_suite_index(out_dir, studies)
    complete = True
    for s in studies:
        manifest = run_one(s, out_dir / s.name if suite else out_dir, progress_fn=progress_fn)
        complete &= is_complete(manifest)
    written = None
    if report:
        from evtjax.report import write_report

        if suite:
            for s in studies:
                write_report(out_dir / s.name)
        written = write_report(out_dir)
    return StudyRun(out_dir, tuple(s.name for s in studies), suite, complete, written)


def load_results(run_dir: str | os.PathLike, part: str | None = None) -> pyarrow.Table:
    """A finished run's results.parquet as a pyarrow Table (one row per trial; columns as in
    docs/results.md, units in their names), checked against the run's manifest first.
    `.to_pandas()` gives a DataFrame where pandas is installed. part: a suite's part.

    >>> table = evtjax.load_results(tmp / "tiny")
    >>> "kept_band" in table.column_names
    True
    """
    import pyarrow.parquet as pq

    from evtjax.study.store import RESULTS, read_suite_index, verify_store

    run_dir = Path(run_dir)
    if part is None and (run_dir / "suite.json").is_file():
        parts = read_suite_index(run_dir)
        raise input_error(run_dir, "part", f"one of the suite's parts {', '.join(parts)}")
    if part is not None:
        run_dir = run_dir / part
    manifest = verify_store(run_dir)
    if not manifest["chunks_done"]:
        raise EvtjaxError(f"{run_dir / RESULTS}: no results yet (run the study first)")
    return pq.read_table(run_dir / RESULTS)


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Binned failure counts of each rule with one-sided 95% Clopper-Pearson upper bounds, from
    finished runs. data: the calibration file's contents; path: where it was written (or None).
    """

    data: dict = dataclasses.field(repr=False)
    path: Path | None = None

    @property
    def rules(self) -> dict[str, tuple[int, int]]:
        """Per rule (failures, trials) over all its bins."""
        return {
            rule: (sum(b["failures"] for b in bins), sum(b["n"] for b in bins))
            for rule, bins in self.data["rules"].items()
        }

    def to_dict(self) -> dict:
        """The calibration file's JSON."""
        return self.data


def calibrate(
    run_dirs: Sequence[str | os.PathLike], out: str | os.PathLike | None = None
) -> Calibration:
    """The calibration of finished single_push, friction_condition and translation runs, as
    `evtjax calibrate` computes it; written to `out` (JSON) where given, for the
    `calibration=` of estimate_com and translate.

    >>> calib = evtjax.calibrate([tmp / "tiny"])
    >>> failures, trials = calib.rules["band"]
    >>> trials
    4
    """
    from evtjax.calibration import calibrate as compute
    from evtjax.calibration import write_calibration

    data = compute([Path(d) for d in run_dirs])
    path = None
    if out is not None:
        path = Path(out)
        write_calibration(path, data)
    return Calibration(data, path)


def replay_metrics(
    paths: Sequence[str | os.PathLike],
    *,
    split: float = 0.5,
    seed: int = 0,
    engine: str | None = None,
) -> HeldOut:
    """Real pushes (MIT endpoint files, raw recordings, `<name>.pushes.json` recordings) scored
    as `evtjax replay PATH... --metrics` does: the non-corner pushes split at random (numpy
    `seed`, the fraction `split` held out), the quasi-static engine's pressure model, mu_p and
    per-object pressure offsets fitted on the training part, and every model (the mean, the
    engine with its defaults and fitted, `engine` ("mujoco", "mjx") beside it, kNN, a GP and
    the hybrid where scikit-learn is installed) scored on the rest by NMSE per output, in the
    object and contact frames, with bootstrap 95% intervals. `.to_dict()`: the report;
    `.predictions`: each model's (N, 3) [dx m, dy m, dtheta rad] on `.test`;
    `evtjax.replay.plots.residual_figure(result)` draws the scatters and residuals.
    """
    from evtjax.replay.heldout import heldout_metrics

    return heldout_metrics([Path(p) for p in paths], test_fraction=split, seed=seed, engine=engine)


def add_object(
    name: str,
    source,
    *,
    mass_g: float | None = None,
    thickness_mm: float | None = None,
    com_mm: tuple[float, float] | None = None,
    density_g_cm3: float | None = None,
    px_per_mm: float | None = None,
    footprint: str = "section",
) -> ObjectSpec:
    """Imports your own object as `evtjax objects add NAME` does and returns it as the library
    loads it (then `load_object(name)`, every command and study take it by name). `source`:
    vertices in mm ([[x, y], ...] or "x,y;x,y;..."), a CSV/JSON vertex file, a binary PNG mask
    (with `px_per_mm`) or an STL/OBJ/PLY mesh in mm (`footprint`: "section" at mid-height,
    "projection" or "hull"). Give `mass_g` or `density_g_cm3`, and `thickness_mm` (a mesh has
    its own); `com_mm` in the source's frame (default the centroid, a mesh's own). Written to
    $EVTJAX_OBJECTS_PATH (default $XDG_DATA_HOME/evtjax/objects); the checks' findings (size,
    the 85 mm jaw, sliver edges) come as UserWarnings.
    """
    import warnings

    from evtjax.object_import import MassInput
    from evtjax.object_import import add_object as _add

    mass = MassInput(mass_g, thickness_mm, com_mm, density_g_cm3)
    done = _add(name, source, mass, px_per_mm, footprint)
    for warning in done.warnings:
        warnings.warn(warning, UserWarning, stacklevel=2)
    return done.spec
