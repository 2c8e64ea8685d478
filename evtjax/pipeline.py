"""One simulated trial through the whole pipeline, as `evtjax estimate` and `evtjax translate` run
it: the true CoM, the contact candidates (perceived, or exact normals), the push source (the MVT
itself or a simulator), Algorithm 1 or a baseline, the modified-ZMTEP plan from the CoM region and
its execution, and the JSON summaries (their keys are an interface: keep them).

Settings are frozen dataclasses in SI units (m, rad, m/s); nothing here parses flags or prints.
The commands turn flags into these settings and print what comes back; `evtjax.api` wraps the
same calls for scripts. The push-source and method dispatch (`push_source`, `run_method`) is
shared with the com_estimation experiment.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from evtjax import region
from evtjax.errors import EvtjaxError, input_error
from evtjax.estimate import baselines, pushnet
from evtjax.estimate.algorithm1 import (
    EstimateConfig,
    EstimateRecord,
    PushFn,
    initial_regions,
    run_algorithm1,
)
from evtjax.estimate.contacts import outline_contacts
from evtjax.estimate.output import json_deg, json_mm, region_outline_mm
from evtjax.estimate.push_sources import mvt_push_fn, physics_push_fn
from evtjax.objects import ObjectSpec, get_object, true_com
from evtjax.perception import Camera, perceive
from evtjax.sim.config import MU_G, MU_P, PushConfig, QuasistaticConfig
from evtjax.sim.engines import default_engine
from evtjax.sim.push import finger_pushes, make_params, push, push_jaw, snap_to_outline
from evtjax.sim.scene import Scene, SceneConfig, build_scene
from evtjax.types import Contacts, JawOutcome, JawPush, PushOutcome, PushParams, RegionGrid
from evtjax.zmtep.execute import TranslationResult, execute_plans
from evtjax.zmtep.planner import (
    Plan,
    PlanningRegion,
    StableSet,
    TranslateConfig,
    assumed_mu_p,
    largest_delta,
    plan_configurations,
    plan_translation,
    region_area_mm2,
    region_from_json,
)

# progress_fn(done, total, label): how far a long call has come (pushes, estimates).
Progress = Callable[[int, int, str], None]


# ---------------------------------------------------------------------------------------------
# Settings


@dataclasses.dataclass(frozen=True)
class Trial:
    """One simulated trial: the truth only a simulation knows, and how pushes are simulated.

    object: a library name (`evtjax objects`) or an ObjectSpec (a loaded asset). com: (2,) m in O, the true CoM (a point inside
    the convex hull); None: that of `blocks`, else of blocks A (the origin, the outline's
    centroid, on an object without blocks). blocks: "A", "B" or "C", the lead-block
    configuration for mass and inertia (and the CoM when `com` is None).
    mu_p, mu_g: the true pusher-object and object-ground frictions. speed: m/s of the finger.
    engine: "mujoco", "mjx", "quasistatic", or "mvt" (the MVT's votes, no simulation; translate
    executes its plan on the default simulator then); None: `default_engine()`.
    pressure: the ground pressure model. limit_surface: the quasi-static engine's. seed: the
    trial's one PRNG seed.
    """

    object: str | ObjectSpec
    com: tuple[float, float] | None = None
    blocks: str | None = None
    mu_p: float = MU_P
    mu_g: float = MU_G
    speed: float = 0.05
    engine: str | None = None
    pressure: str = "pads"
    limit_surface: str = "exact"
    seed: int = 0

    def push_config(self) -> PushConfig:
        """The sim.config.PushConfig the trial's engine settings ask for."""
        return PushConfig(quasistatic=QuasistaticConfig(limit_surface=self.limit_surface))


@dataclasses.dataclass(frozen=True)
class EstimateSettings:
    """How the CoM is estimated.

    method: "evt", "evt1", "qp-uniform", "qp-evt" or "pushnet"; None: decided from the friction the plan assumes
    (`estimation_method`, translate's default). pushes: most pushes (T of Algorithm 1).
    d_e: m, theta_e: rad, the assumed contact and direction error bounds. px_per_m: the
    synthetic camera's scale; exact_normals: candidates on the true outline instead of
    perceived ones. calibration: a file of `evtjax calibrate`; with target_containment in
    (0, 1), Algorithm 1 chooses each push's variant and band from it (translate also ranks its
    stable configurations by it).
    """

    method: str | None = "evt"
    pushes: int = 8
    d_e: float = 2e-3
    theta_e: float = math.radians(3.0)
    px_per_m: float = 2000.0
    exact_normals: bool = False
    calibration: Path | None = None
    target_containment: float | None = None


@dataclasses.dataclass(frozen=True)
class TranslateSettings:
    """Where and how the object is translated.

    target: (2,) m, the displacement of the object in O at its canonical pose. planner: the
    modified ZMTEP's settings (stroke, tolerance, assumed friction, ...). asynchrony: m, finger
    1 touches this much finger travel after finger 0. region_from: a JSON file with
    `region_mm` to plan from instead of estimating; else the intersection of `estimates`
    estimated regions.
    """

    target: tuple[float, float]
    planner: TranslateConfig = TranslateConfig()
    asynchrony: float = 0.0
    region_from: Path | None = None
    estimates: int = 3


# ---------------------------------------------------------------------------------------------
# The pieces


def trial_object(trial: Trial) -> ObjectSpec:
    """The trial's object: the ObjectSpec given, or the library's of that name."""
    return trial.object if isinstance(trial.object, ObjectSpec) else get_object(trial.object)


def trial_params(spec: ObjectSpec, trial: Trial, blocks: str | None, com: np.ndarray) -> PushParams:
    """(B,) PushParams of one trial: mass and inertia of the lead-block configuration `blocks`
    (None: the shell alone), the CoM `com` ((2,) or (B, 2) m), the trial's frictions and speed."""
    batch = 1 if np.ndim(com) == 1 else len(com)
    return make_params(
        spec,
        batch,
        config=blocks,
        com=com,
        mu_p=trial.mu_p,
        mu_g=trial.mu_g,
        speed=trial.speed,
    )


def contact_candidates(spec: ObjectSpec, settings: EstimateSettings, key: jax.Array) -> Contacts:
    """(M,) contact candidates: perceived by the synthetic camera at `settings.px_per_m`, or with
    exact_normals on the true outline (bounds widened by the normal's turn within d_e)."""
    if settings.exact_normals:
        return outline_contacts(spec, d_e=settings.d_e)
    camera = Camera.fit(spec, px_per_m=settings.px_per_m)
    return perceive(spec, camera, key, m=64)


def estimation_method(contacts: Contacts, mu_a: float | None, theta_e: float) -> str:
    """Algorithm 1's variant where none is named (translate): "evt1" (C_p) when the asserted
    friction mu_a makes the C_p rule sound at every valid candidate, alpha_a >= delta -
    theta_e for pushes along the perceived normal (docs/theory.md "The CoM region"), else "evt"
    (+C_n, sound for any friction). At the nominal friction (alpha_a = 2 max delta) C_p is
    always sound: the plan that follows relies on the same assertion (Eq. 5)."""
    worst = largest_delta(contacts)
    if mu_a is None or worst is None:
        return "evt"
    return "evt1" if math.atan(mu_a) >= worst - theta_e else "evt"


def push_source(
    spec: ObjectSpec,
    com: np.ndarray,
    mu_p: np.ndarray,
    engine: str | None,
    simulated: Callable[[], tuple],
    distance: float,
    theta_pt: float,
    config: PushConfig | None = None,
) -> PushFn:
    """Where Algorithm 1's pushes come from: engine "mvt", the MVT's votes at the true friction
    mu_p (B,) for the true CoMs com (B, 2) m; else pushes of `distance` m simulated on the
    (scene, params) that `simulated()` builds (called only then), senses read with the
    pure-translation threshold theta_pt rad."""
    if engine == "mvt":
        return mvt_push_fn(spec, com, mu_p)
    scene, params = simulated()
    return physics_push_fn(scene, params, distance, theta_pt, engine, config=config)


@dataclasses.dataclass(frozen=True)
class MethodRun:
    """What one estimation method left on a batch of trials: Algorithm 1's record (evt, evt1,
    and qp-evt, which reuses its pushes; None for qp-uniform and pushnet) and the point
    estimates of the QP or the network (baselines.QPRecord, pushnet.PushNetRecord; None for evt
    and evt1)."""

    record: EstimateRecord | None
    point: object = None


def run_method(
    method: str,
    problem: tuple,
    keys: tuple[jax.Array, jax.Array],
    config: EstimateConfig,
    qp_config: baselines.QPConfig,
    on_round: Callable | None = None,
    checkpoint: tuple | None = None,
) -> MethodRun:
    """One method on B trials. problem: (spec, grid, contacts (B, M), com (B, 2) m, push_fn).
    keys: (Algorithm 1's pushes, the baseline's). on_round(t, regions) hears Algorithm 1's
    rounds; checkpoint: PushNet's (default the shipped one)."""
    spec, grid, contacts, com, push_fn = problem
    key_pushes, key_qp = keys
    if method == "qp-uniform":
        return MethodRun(
            None, baselines.run_qp_uniform(spec, contacts, com, push_fn, key_qp, qp_config)
        )
    if method == "pushnet":
        net = pushnet.run_pushnet(
            spec,
            contacts,
            com,
            push_fn,
            key_qp,
            qp_config.pushes,
            qp_config.d_e,
            qp_config.theta_e,
            checkpoint=checkpoint,
        )
        return MethodRun(None, net)
    history = baselines.RegionHistory() if method == "qp-evt" else None

    def rounds(t, regions):
        if history is not None:
            history(t, regions)
        if on_round is not None:
            on_round(t, regions)

    hook = rounds if history is not None or on_round is not None else None
    record = run_algorithm1(spec, grid, contacts, com, push_fn, key_pushes, config, on_round=hook)
    if history is None:
        return MethodRun(record)
    stacked = history.stacked(config.pushes)
    return MethodRun(record, baselines.qp_evt(record, stacked, grid, spec, com, key_qp, qp_config))


# ---------------------------------------------------------------------------------------------
# Pushes of one trial's object, as `evtjax push` runs them


def run_pushes(
    trial: Trial, com, contacts, directions=None, *, distance: float = 0.05, n_frames: int = 0
) -> tuple[Scene, PushOutcome]:
    """B single-finger pushes from the canonical pose (`evtjax push`: B = 1) and their scene.

    com: (2,) m, the true CoM (trial.blocks gives the mass and inertia only). contacts: (B, 2)
    m, each within 5 mm of the outline, snapped onto it. directions: (B, 2) (None: the inward
    normal there). distance: m of travel after the touch. n_frames: keep the trajectory at
    that many instants (sim.push.push)."""
    spec = trial_object(trial)
    scene = build_scene(spec, SceneConfig(pressure=trial.pressure))
    snapped = [snap_to_outline(scene, c) for c in np.atleast_2d(contacts)]
    if directions is None:
        directions = np.array([normal for _, normal in snapped])
    pushes = finger_pushes(np.array([p for p, _ in snapped]), directions, distance=distance)
    com = np.broadcast_to(np.asarray(com, dtype=float), (len(snapped), 2))
    params = trial_params(spec, trial, trial.blocks, com)
    engine = trial.engine or default_engine()
    out = push(scene, params, pushes, engine=engine, config=trial.push_config(), n_frames=n_frames)
    return scene, out


def run_jaw_push(
    trial: Trial, com, pushes: JawPush, config: TranslateConfig, *, n_frames: int = 50
) -> tuple[Scene, JawOutcome]:
    """B two-finger pushes (JawPush, (B,) batched) as a plan's are executed: the fingers start
    config.approach behind their contacts, the opening within config.max_stroke. com: (2,) m,
    the true CoM (trial.blocks: the mass and inertia); engine "mvt" or None: the default
    simulator. n_frames: the instants the outcome keeps."""
    spec = trial_object(trial)
    scene = build_scene(
        spec, SceneConfig(pusher="jaw", pressure=trial.pressure, max_stroke=config.max_stroke)
    )
    batch = int(np.shape(pushes.contacts)[0])
    com = np.broadcast_to(np.asarray(com, dtype=float), (batch, 2))
    params = trial_params(spec, trial, trial.blocks, com)
    engine = default_engine() if trial.engine in (None, "mvt") else trial.engine
    push_config = PushConfig(gap=config.approach, quasistatic=trial.push_config().quasistatic)
    out = push_jaw(scene, params, pushes, engine=engine, config=push_config, n_frames=n_frames)
    return scene, out


def push_outcome_json(out: PushOutcome) -> dict:
    """What trial 0 of a single-finger push did, as `evtjax push --json` prints it after the
    push's own keys (mm, degrees; the keys are an interface)."""
    return {
        "dtheta_deg": round(math.degrees(float(out.dtheta[0])), 3),
        "dx_mm": round(float(out.displacement[0, 0]) * 1e3, 3),
        "dy_mm": round(float(out.displacement[0, 1]) * 1e3, 3),
        "initial_sense": int(out.initial_sense[0]),
        "slid_mm": round(float(out.slid[0]) * 1e3, 3),
        "touched": bool(out.touched[0]),
        "contact_lost": bool(out.contact_lost[0]),
        "max_penetration_mm": round(float(out.max_penetration[0]) * 1e3, 4),
        "broken": bool(out.broken[0]),
        "at_rest": bool(out.at_rest[0]),
        # The shares of the push's steps with a loaded ground and finger contact (as studies
        # record them; docs/physics.md, "Outcome of a push").
        "ground_contact_frac": round(float(out.ground_contact_frac[0]), 4),
        "finger_contact_frac": round(float(out.finger_contact_frac[0]), 4),
    }


def jaw_outcome_json(out: JawOutcome) -> dict:
    """What trial 0 of a two-finger push did, as `evtjax push --json` prints it after the
    push's own keys (mm, degrees; per finger where a list)."""
    touched, travel = np.asarray(out.touched[0], bool), np.asarray(out.touch_travel[0])
    mm = lambda v: [round(float(x) * 1e3, 3) for x in np.ravel(v)]  # noqa: E731
    return {
        "dtheta_deg": round(math.degrees(float(out.dtheta[0])), 3),
        "dx_mm": round(float(out.displacement[0, 0]) * 1e3, 3),
        "dy_mm": round(float(out.displacement[0, 1]) * 1e3, 3),
        "touched": touched.tolist(),
        "touch_asynchrony_mm": mm(travel[1] - travel[0])[0] if touched.all() else None,
        "slid_mm": mm(out.slid[0]),
        "contact_lost": np.asarray(out.contact_lost[0], bool).tolist(),
        "max_penetration_mm": round(float(out.max_penetration[0]) * 1e3, 4),
        "broken": bool(out.broken[0]),
        "at_rest": bool(out.at_rest[0]),
    }


# ---------------------------------------------------------------------------------------------
# Estimating one trial's CoM


@dataclasses.dataclass(frozen=True)
class SingleEstimate:
    """One trial of `evtjax estimate`: the object, its grid, the true CoM (2,) m, the record
    (B = 1) and every intermediate region (T + 1, for plots)."""

    spec: ObjectSpec
    grid: RegionGrid
    com: np.ndarray
    record: EstimateRecord | None  # None for qp-uniform and pushnet, which keep no region
    regions: list
    contacts: Contacts
    method: str
    qp: object = None  # baselines.QPRecord for the QP methods, a PushNetRecord for pushnet
    calibration: dict | None = None  # with a calibration: the choice, its prediction and cost

    def summary(self) -> dict:
        """The JSON of `evtjax estimate --json` (keys are an interface: keep them). For the QP
        methods each push's estimate and error are the QP's after that many pushes; qp-uniform
        keeps no region (area_mm2, contained and region_mm are null / empty)."""
        if self.record is None:
            return self._qp_uniform_summary()
        r = self.record
        pushes = []
        for t in np.flatnonzero(r.pushed[0]):
            pushes.append(
                _push_json(r, t)
                | {
                    "sense": int(r.sense[0, t]),
                    "area_mm2": round(float(r.area[0, t]) * 1e6, 3),
                    "estimate_mm": json_mm(r.estimate[0, t]),
                    "error_mm": round(float(r.error[0, t]) * 1e3, 3),
                    "contained": bool(r.contained[0, t]),
                    "finger_contacts": int(r.finger_contacts[0, t]),
                }
            )
        final = jax.tree.map(lambda x: x[0], r.regions)
        last = pushes[-1] if pushes else None
        centre = np.asarray(region.centroid(self.grid, final))
        if self.qp is not None:  # qp-evt: the QP's weighted point, constrained to the region
            for t, rec in zip(np.flatnonzero(r.pushed[0]), pushes, strict=True):
                rec["estimate_mm"] = json_mm(self.qp.estimate[0, t])
                rec["error_mm"] = round(float(self.qp.error[0, t]) * 1e3, 3)
            centre = self.qp.estimate[0, np.flatnonzero(r.pushed[0])[-1]] if pushes else centre
        error = float(np.linalg.norm(np.asarray(centre) - self.com)) * 1e3
        return {
            **self._head(pushes),
            "region_mm": region_outline_mm(self.grid, final),
            "area_mm2": last["area_mm2"] if last else round(float(r.initial_area[0]) * 1e6, 3),
            "estimate_mm": json_mm(centre),
            "error_mm": round(error, 3),
            "contained": bool(
                region.contains(self.grid, final, jnp.asarray(self.com, jnp.float32))
            ),
            # The observations contradicted the assumptions at this push (1-based; the region
            # is the one before it, and the trial stopped there).
            "inconsistent": bool(r.inconsistent[0]),
            "inconsistent_at_push": int(r.inconsistent_at[0]) + 1 if r.inconsistent[0] else None,
            **self._calibration_keys(),
        }

    def _calibration_keys(self) -> dict:
        """With a calibration: the predicted containment (the union bound over the pushes made)
        and what the choice cost in area against the uncalibrated algorithm."""
        if self.calibration is None:
            return {}
        c = self.calibration
        return {"predicted_containment": c["predicted_containment"], "calibration": c}

    def _head(self, pushes: list[dict]) -> dict:
        """The summary's first keys, the same for every method."""
        return {
            "object": self.spec.name,
            "method": self.method,
            "true_com_mm": json_mm(self.com),
            "pushes": pushes,
            "n_pushes": len(pushes),
        }

    def _qp_uniform_summary(self) -> dict:
        q = self.qp
        pushes = []
        for t in range(q.estimate.shape[1]):
            pushes.append(
                _push_json(q, t)
                | {
                    "area_mm2": None,
                    "estimate_mm": json_mm(q.estimate[0, t]),
                    "error_mm": round(float(q.error[0, t]) * 1e3, 3),
                    "contained": None,
                }
            )
        return {
            **self._head(pushes),
            "region_mm": [],
            "area_mm2": None,
            "estimate_mm": pushes[-1]["estimate_mm"],
            "error_mm": pushes[-1]["error_mm"],
            "contained": None,
            "inconsistent": None,
            "inconsistent_at_push": None,
        }


def _push_json(record, t: int) -> dict:
    """The commanded and actual push t of trial 0 of a record (EstimateRecord or QPRecord)."""
    dtheta = record.dtheta[0, t]
    return {
        "contact_mm": json_mm(record.contact[0, t]),
        "direction_deg": json_deg(record.direction[0, t]),
        "actual_contact_mm": json_mm(record.actual_contact[0, t]),
        "actual_direction_deg": json_deg(record.actual_direction[0, t]),
        "dtheta_deg": None if not np.isfinite(dtheta) else round(math.degrees(dtheta), 4),
        "broken": bool(record.broken[0, t]),
    }


def run_estimate(
    trial: Trial,
    settings: EstimateSettings,
    key: jax.Array | None = None,
    assumed: TranslateConfig | None = None,
    progress_fn: Progress | None = None,
) -> SingleEstimate:
    """`evtjax estimate`: perceive (or take exact normals), then the method on one trial.

    assumed: translate's planner settings; the pusher friction the plan asserts
    (`assumed_mu_p`, nominal where it names none) is resolved from the candidates right after
    perception, and with settings.method None it decides the variant (`estimation_method`).
    key: default jax.random.key(trial.seed). progress_fn(done, total, label) hears each push
    round of Algorithm 1 (the baselines: once, at the end)."""
    spec = trial_object(trial)
    com, config_name = true_com(spec, trial.com, trial.blocks)
    if settings.pushes < 1:
        raise EvtjaxError(f"pushes: expected at least 1, got {settings.pushes}")
    key = jax.random.key(trial.seed) if key is None else key
    key_perception, key_pushes = jax.random.split(key)
    contacts = contact_candidates(spec, settings, key_perception)
    batched = jax.tree.map(lambda x: jnp.asarray(x)[None], contacts)
    mu_a = None if assumed is None else assumed_mu_p(contacts, assumed)
    method = settings.method or estimation_method(contacts, mu_a, settings.theta_e)
    config = EstimateConfig(
        variant="evt1" if method == "evt1" else "band",
        pushes=settings.pushes,
        d_e=settings.d_e,
        theta_e=settings.theta_e,
    )
    uncalibrated = config
    schedule = _calibrated_schedule(settings, spec, contacts, config, mu_a)
    if schedule is not None:
        config = dataclasses.replace(config, schedule=schedule[0])
    grid = region.make_grid([spec.hull])[0]
    coms = com[None]
    push_fn = push_source(
        spec,
        coms,
        np.array([trial.mu_p]),
        trial.engine,
        lambda: (
            build_scene(spec, SceneConfig(pressure=trial.pressure)),
            trial_params(spec, trial, config_name, coms),
        ),
        config.distance,
        config.theta_pt,
        trial.push_config(),
    )
    key_qp = jax.random.fold_in(key_pushes, 1)
    qp_config = baselines.QPConfig(pushes=settings.pushes, d_e=config.d_e, theta_e=config.theta_e)
    regions = [jax.tree.map(lambda x: x[0], initial_regions(grid, spec, 1))]

    def on_round(t, r):
        regions.append(jax.tree.map(lambda x: x[0], r))
        if progress_fn is not None:
            progress_fn(t + 1, config.pushes, f"push {t + 1}")

    problem = (spec, grid, batched, coms, push_fn)
    run = run_method(method, problem, (key_pushes, key_qp), config, qp_config, on_round)
    if run.record is None:
        if progress_fn is not None:
            progress_fn(settings.pushes, settings.pushes, method)
        return SingleEstimate(spec, grid, com, None, [], contacts, method, run.point)
    calibration = None
    if schedule is not None:
        baseline = run_algorithm1(spec, grid, batched, coms, push_fn, key_pushes, uncalibrated)
        calibration = _calibration_json(settings, schedule, run.record, baseline)
    return SingleEstimate(
        spec, grid, com, run.record, regions, contacts, method, run.point, calibration
    )


def _calibrated_schedule(settings: EstimateSettings, spec, contacts, config, mu_a):
    """With a target containment: (per-push (variant, scale), per-push upper bounds) from the
    calibration file, for the friction the algorithm may assume (mu_a, translate's asserted or
    nominal friction; none, the worst delta - alpha, for estimate). None without it."""
    if settings.target_containment is None:
        return None
    from evtjax import calibrated

    calib = calibrated.load_calibration(settings.calibration)
    alpha = math.atan(mu_a) if mu_a is not None else 0.0
    return calibrated.estimate_schedule(
        calib, spec, contacts, config, alpha, settings.target_containment
    )


def _calibration_json(
    settings: EstimateSettings, schedule, record: EstimateRecord, baseline: EstimateRecord
) -> dict:
    """The calibrated choice per push, its predicted containment over the pushes made, and its
    area and error against the uncalibrated run (same perception and execution errors)."""
    from evtjax.calibrated import predicted_containment

    variants, uppers = schedule
    area, _ = _final_area_error(record)
    base_area, base_error = _final_area_error(baseline)
    return {
        "file": str(settings.calibration),
        "target_containment": settings.target_containment,
        "predicted_containment": round(float(predicted_containment(uppers, record.pushed)[0]), 6),
        "predicted_containment_all_pushes": round(1.0 - float(sum(uppers)), 6),
        "pushes": [
            {"variant": v, "band_scale": k, "upper": round(float(u), 6)}
            for (v, k), u in zip(variants, uppers, strict=True)
        ],
        "area_mm2": area,
        "uncalibrated_area_mm2": base_area,
        "area_cost_mm2": round(area - base_area, 3),
        "uncalibrated_error_mm": base_error,
        "uncalibrated_n_pushes": int(baseline.n_pushes[0]),
    }


def _final_area_error(rec: EstimateRecord) -> tuple[float, float]:
    """Trial 0's region area (mm^2) and error (mm) after its last push (before any push if none)."""
    made = np.flatnonzero(rec.pushed[0])
    if not made.size:
        return round(float(rec.initial_area[0]) * 1e6, 3), round(
            float(rec.initial_error[0]) * 1e3, 3
        )
    t = made[-1]
    return round(float(rec.area[0, t]) * 1e6, 3), round(float(rec.error[0, t]) * 1e3, 3)


# ---------------------------------------------------------------------------------------------
# Translating one trial's object


@dataclasses.dataclass(frozen=True)
class SingleTranslation:
    """One trial of `evtjax translate`: the JSON summary (`summary`, keys an interface) and what
    a figure draws: the object, its stable configurations and the plan; `result` is the
    execution record (B = 1)."""

    summary: dict
    spec: ObjectSpec
    stable: StableSet
    plan: Plan
    result: TranslationResult


def run_translate(
    trial: Trial,
    settings: EstimateSettings,
    translation: TranslateSettings,
    progress_fn: Progress | None = None,
) -> SingleTranslation:
    """`evtjax translate`: a CoM region (estimated first, or read from translation.region_from),
    the plan towards translation.target, and its execution with the two-finger pusher (on the
    default simulator where trial.engine is "mvt" or None). progress_fn hears each estimate."""
    target = np.asarray(translation.target, dtype=float)
    if not np.linalg.norm(target) > 1e-6:
        raise input_error("translate", "target", "a displacement of non-zero length (m)")
    config = translation.planner
    spec = trial_object(trial)
    com, blocks = true_com(spec, trial.com, trial.blocks)
    key_perception, key_pairs = jax.random.split(jax.random.fold_in(jax.random.key(trial.seed), 5))
    source = _planning_region(trial, settings, translation, spec, key_perception, progress_fn)
    region_, origin, contacts, estimates = source
    # The plan sees the assumed friction only; trial.mu_p is the simulated truth.
    stable = plan_configurations(spec, contacts, region_, key_pairs, config=config)
    stable = _calibrated_stable(settings, spec, stable)
    plan = plan_translation(stable, target, config)
    scene = build_scene(
        spec, SceneConfig(pusher="jaw", pressure=trial.pressure, max_stroke=config.max_stroke)
    )
    engine = default_engine() if trial.engine in (None, "mvt") else trial.engine
    result = execute_plans(
        scene,
        trial_params(spec, trial, blocks, com),
        [plan],
        asynchrony=translation.asynchrony,
        engine=engine,
        config=config,
        quasistatic=trial.push_config().quasistatic,
    )
    summary = {
        "object": spec.name,
        "target_mm": json_mm(target),
        "true_com_mm": json_mm(com),
        "region_source": origin,
        "estimate_method": estimates[0]["method"] if estimates else None,
        "estimates": estimates,
        "region_area_mm2": round(region_area_mm2(region_), 3),
        # What only a simulation knows: did the region the plan tolerates hold the true CoM?
        "true_com_in_region": bool(Polygon(region_.vertices).buffer(1e-9).contains(Point(com))),
        "region_centroid_mm": json_mm(region_.centroid),
        "n_configurations": len(stable),
        "n_directions": len(stable.directions(config.direction_bin)),
        "spans_plane": stable.spans_plane,
        "assumed_mu_p": round(stable.assumed_mu_p, 4),
        "true_mu_p": trial.mu_p,
        "plan": [_plan_push_json(p) for p in plan.pushes],
        "n_pushes": len(plan.pushes),
        "detour": round(plan.detour, 4),
        "plan_note": plan.note,
        "friction_condition_ok": all(p.friction_ok for p in plan.pushes),
        "engine": engine,
        "speed_mm_s": round(trial.speed * 1e3, 9),
        "asynchrony_mm": round(translation.asynchrony * 1e3, 9),
        **_execution_json(result, len(plan.pushes)),
        **_success_json(settings, stable, plan),
    }
    return SingleTranslation(summary, spec, stable, plan, result)


def _calibrated_stable(
    settings: EstimateSettings, spec: ObjectSpec, stable: StableSet
) -> StableSet:
    """With a calibration: the stable set ranked by each configuration's calibrated success
    (a push translating within 2 deg at alpha_assumed / delta), else as it was."""
    if settings.calibration is None:
        return stable
    from evtjax import calibrated

    return calibrated.calibrated_stable(
        calibrated.load_calibration(settings.calibration), spec.category, stable
    )


def _success_json(settings: EstimateSettings, stable: StableSet, plan: Plan) -> dict:
    """With a calibration: `predicted_success`, the union bound over the plan's pushes of their
    calibrated failure bounds, and the best any stable configuration had."""
    if stable.success is None:
        return {}
    from evtjax.calibrated import plan_success

    return {
        "predicted_success": round(plan_success(p.success for p in plan.pushes), 6),
        "calibration": {
            "file": str(settings.calibration),
            "push_success": [round(p.success, 6) for p in plan.pushes],
            "best_configuration_success": round(float(np.max(stable.success)), 6),
        },
    }


def _planning_region(trial, settings, translation, spec, key, progress_fn):
    """The CoM region the plan starts from: read from translation.region_from, or the
    intersection of translation.estimates regions, each estimated with `settings` and the
    friction the plan assumes (run 0 with the trial's own key, so `evtjax estimate` reproduces
    it). Returns the region, where it came from, the contact candidates (run 0's), and the
    estimates' methods and areas (empty for a region read from a file)."""
    if translation.region_from is not None:
        region_ = region_from_json(translation.region_from, spec)
        where = str(translation.region_from)
        return region_, where, contact_candidates(spec, settings, key), []
    seed = jax.random.key(trial.seed)
    runs = []
    for r in range(translation.estimates):
        key_r = seed if r == 0 else jax.random.fold_in(seed, 1000 + r)
        estimate = run_estimate(trial, settings, key=key_r, assumed=translation.planner)
        polygon = Polygon(np.asarray(estimate.summary()["region_mm"], dtype=float) * 1e-3)
        runs.append((estimate, polygon))
        if progress_fn is not None:
            progress_fn(r + 1, translation.estimates, f"estimate {r + 1}")
    region_ = intersect_regions([polygon for _, polygon in runs], spec.name)
    estimates = [{"method": e.method, "area_mm2": round(p.area * 1e6, 3)} for e, p in runs]
    return region_, "estimate", runs[0][0].contacts, estimates


def intersect_regions(polygons: list, name: str) -> PlanningRegion:
    """The planning region where every estimated region (shapely polygons, m) holds the CoM;
    EvtjaxError where they share no area (the observations contradict the assumptions)."""
    kept = shapely.intersection_all(polygons)
    # Convex regions meet in one convex polygon; shared edges can add lines or points to it.
    pieces = [g for g in getattr(kept, "geoms", [kept]) if g.geom_type == "Polygon"]
    kept = max(pieces, key=lambda g: g.area, default=None)
    if kept is None or kept.area <= 0:
        raise EvtjaxError(
            f"translate: the {len(polygons)} estimated CoM regions of {name} do not overlap in "
            "an area: the observations contradict the assumptions (d_e, theta_e, the assumed "
            "friction)"
        )
    return PlanningRegion.from_outline(np.asarray(kept.exterior.coords)[:-1], "estimate")


def _plan_push_json(push) -> dict:
    """One planned push of the summary."""
    return {
        "contacts_mm": json_mm(push.contacts),
        "direction_deg": json_deg(push.direction),
        "distance_mm": round(push.distance * 1e3, 3),
        "width_mm": round(push.width * 1e3, 3),
        "margin_mm": round(push.margin * 1e3, 3),
        "friction_condition_ok": push.friction_ok,
    }


def _execution_json(result: TranslationResult, n: int) -> dict:
    """What executing the plan's n pushes did (trial 0 of the execution record)."""
    return {
        "final_pose_mm_deg": [
            *json_mm(result.pose_end[0, :2]),
            round(math.degrees(result.pose_end[0, 2]), 3),
        ],
        "translation_error_mm": round(float(result.translation_error[0]) * 1e3, 3),
        "rotation_error_deg": round(math.degrees(float(result.rotation_error[0])), 3),
        "relative_translation_mm": json_mm(result.relative_translation[0, :n]),
        "relative_rotation_deg": np.round(np.degrees(result.relative_rotation[0, :n]), 3).tolist(),
        "touch_asynchrony_mm": [
            None if not np.isfinite(a) else round(float(a) * 1e3, 3)
            for a in result.touch_asynchrony[0, :n]
        ],
        "broken": bool(result.broken[0]),
    }
