"""The work behind `evtjax estimate` and `evtjax translate` on one trial, from their flags: the
true CoM and contact candidates, Algorithm 1 (or a QP baseline), the ZMTEP plan and its
execution, and the JSON summaries (their keys are an interface). Imported only when one of those
commands runs, so `evtjax --help` stays quick."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from evtjax import region
from evtjax.commands.flags import engine_push_config, true_com
from evtjax.errors import EvtjaxError, input_error
from evtjax.estimate import baselines, pushnet
from evtjax.estimate.algorithm1 import (
    EstimateConfig,
    EstimateRecord,
    initial_regions,
    run_algorithm1,
)
from evtjax.estimate.contacts import outline_contacts
from evtjax.estimate.output import json_deg, json_mm, region_outline_mm
from evtjax.estimate.push_sources import mvt_push_fn, physics_push_fn
from evtjax.objects import ObjectSpec, get_object
from evtjax.perception import Camera, perceive
from evtjax.sim.engines import default_engine
from evtjax.sim.push import make_params
from evtjax.sim.scene import SceneConfig, build_scene
from evtjax.types import Contacts, RegionGrid
from evtjax.zmtep.execute import execute_plans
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


@dataclasses.dataclass(frozen=True)
class SingleEstimate:
    """One trial of `evtjax estimate`: the object, its grid, the true CoM, the record (B = 1)
    and every intermediate region (T + 1, for plots)."""

    spec: ObjectSpec
    grid: RegionGrid
    com: np.ndarray
    record: EstimateRecord | None  # None for qp-uniform and pushnet, which keep no region
    regions: list
    contacts: Contacts
    method: str
    qp: object = None  # baselines.QPRecord for the QP methods, a PushNetRecord for pushnet
    calibration: dict | None = None  # --calibration: the choice, its prediction and cost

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
        """With --calibration: the predicted containment (the union bound over the pushes
        made) and what the choice cost in area against the uncalibrated algorithm."""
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


def trial_params(args, spec, blocks, com):
    """(1,) PushParams of one command-line trial: mass and inertia of the lead-block
    configuration `blocks` (None: the shell alone), the CoM `com`, and the flags' frictions and
    speed."""
    return make_params(
        spec,
        1,
        config=blocks,
        com=com,
        mu_p=args.mu_p,
        mu_g=args.mu_g,
        speed=args.speed_mm_s * 1e-3,
    )


def run_single_estimate(args, assumed_friction=None, key=None) -> SingleEstimate:
    """`evtjax estimate`: perceive (or take exact normals), then Algorithm 1 on one trial.
    assumed_friction: translate's, a function of the contact candidates giving the pusher
    friction the robot asserts (None: estimate assumes none); with args.method None it decides
    the variant (`estimation_method`). key: default jax.random.key(args.seed)."""
    from evtjax.objects import get_object

    spec = get_object(args.object)
    com, config_name = true_com(spec, args.com_mm, args.blocks)
    if args.pushes < 1:
        raise EvtjaxError(f"--pushes: expected at least 1, got {args.pushes}")
    key = jax.random.key(args.seed) if key is None else key
    key_perception, key_pushes = jax.random.split(key)
    contacts = contact_candidates(args, spec, key_perception)
    batched = jax.tree.map(lambda x: jnp.asarray(x)[None], contacts)
    mu_a = None if assumed_friction is None else assumed_friction(contacts)
    method = args.method or estimation_method(contacts, mu_a, math.radians(args.theta_e_deg))
    config = EstimateConfig(
        variant="evt1" if method == "evt1" else "band",
        pushes=args.pushes,
        d_e=args.d_e_mm * 1e-3,
        theta_e=math.radians(args.theta_e_deg),
    )
    uncalibrated = config
    schedule = _calibrated_schedule(args, spec, contacts, config, mu_a)
    if schedule is not None:
        config = dataclasses.replace(config, schedule=schedule[0])
    grid = region.make_grid([spec.hull])[0]
    coms = com[None]
    if args.engine == "mvt":
        push_fn = mvt_push_fn(spec, coms, np.array([args.mu_p]))
    else:
        scene = build_scene(spec, SceneConfig(pressure=args.pressure))
        params = trial_params(args, spec, config_name, coms)
        push_fn = physics_push_fn(
            scene,
            params,
            config.distance,
            config.theta_pt,
            args.engine,
            config=engine_push_config(args),
        )

    key_qp = jax.random.fold_in(key_pushes, 1)
    qp_config = baselines.QPConfig(pushes=args.pushes, d_e=config.d_e, theta_e=config.theta_e)
    if method == "qp-uniform":
        qp = baselines.run_qp_uniform(spec, batched, coms, push_fn, key_qp, qp_config)
        return SingleEstimate(spec, grid, com, None, [], contacts, method, qp)
    if method == "pushnet":
        net = pushnet.run_pushnet(
            spec, batched, coms, push_fn, key_qp, args.pushes, config.d_e, config.theta_e
        )
        return SingleEstimate(spec, grid, com, None, [], contacts, method, net)
    regions = [jax.tree.map(lambda x: x[0], initial_regions(grid, spec, 1))]
    history = baselines.RegionHistory()

    def on_round(t, r):
        regions.append(jax.tree.map(lambda x: x[0], r))
        history(t, r)

    record = run_algorithm1(
        spec, grid, batched, coms, push_fn, key_pushes, config, on_round=on_round
    )
    qp = None
    if method == "qp-evt":
        qp = baselines.qp_evt(
            record, history.stacked(config.pushes), grid, spec, coms, key_qp, qp_config
        )
    calibration = None
    if schedule is not None:
        baseline = run_algorithm1(spec, grid, batched, coms, push_fn, key_pushes, uncalibrated)
        calibration = _calibration_json(args, schedule, record, baseline)
    return SingleEstimate(spec, grid, com, record, regions, contacts, method, qp, calibration)


def estimation_method(contacts: Contacts, mu_a: float | None, theta_e: float) -> str:
    """Algorithm 1's variant where the command names none (translate): "evt1" (C_p) when the
    asserted friction mu_a makes the C_p rule sound at every valid candidate, alpha_a >= delta -
    theta_e for pushes along the perceived normal (docs/theory.md "The CoM region"), else "evt"
    (+C_n, sound for any friction). At the nominal friction (alpha_a = 2 max delta) C_p is
    always sound: the plan that follows relies on the same assertion (Eq. 5)."""
    worst = largest_delta(contacts)
    if mu_a is None or worst is None:
        return "evt"
    return "evt1" if math.atan(mu_a) >= worst - theta_e else "evt"


def _calibrated_schedule(args, spec, contacts, config, mu_a):
    """With --target-containment: (per-push (variant, scale), per-push upper bounds) from the
    calibration file, for the friction the algorithm may assume (mu_a, translate's asserted or
    nominal friction; none, the worst delta - alpha, for estimate). None without it."""
    if getattr(args, "target_containment", None) is None:
        return None
    from evtjax import calibrated

    calib = calibrated.load_calibration(args.calibration)
    alpha = math.atan(mu_a) if mu_a is not None else 0.0
    return calibrated.estimate_schedule(
        calib, spec, contacts, config, alpha, args.target_containment
    )


def _calibration_json(args, schedule, record: EstimateRecord, baseline: EstimateRecord) -> dict:
    """The calibrated choice per push, its predicted containment over the pushes made, and its
    area and error against the uncalibrated run (same perception and execution errors)."""
    from evtjax.calibrated import predicted_containment

    variants, uppers = schedule
    area, _ = _final_area_error(record)
    base_area, base_error = _final_area_error(baseline)
    return {
        "file": str(args.calibration),
        "target_containment": args.target_containment,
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


def contact_candidates(args, spec, key):
    """The contact candidates of `estimate` and `translate`: perceived by the synthetic camera
    (--px-per-mm), or with --exact-normals on the true outline (bounds widened by the normal's
    turn within --d-e-mm)."""
    if args.exact_normals:
        return outline_contacts(spec, d_e=args.d_e_mm * 1e-3)
    camera = Camera.fit(spec, px_per_m=args.px_per_mm * 1e3)
    return perceive(spec, camera, key, m=64)


def run_translate(args) -> tuple[dict, ObjectSpec, StableSet, Plan]:
    """`evtjax translate`: a CoM region (estimated first, or --region-from), plan, execute.
    Returns the JSON summary (keys are an interface: keep them) and what --plot draws."""
    target = np.asarray(args.target_mm, dtype=float)
    if not np.linalg.norm(target) > 1e-6:
        raise input_error("command line", "--target-mm", "a displacement of non-zero length")
    if not args.max_stroke_mm > 0:
        raise input_error(
            "command line", "--max-stroke-mm", "a positive number", args.max_stroke_mm
        )
    spec = get_object(args.object)
    com, blocks = true_com(spec, args.com_mm, args.blocks)
    key_perception, key_pairs = jax.random.split(jax.random.fold_in(jax.random.key(args.seed), 5))
    config = TranslateConfig(
        limits=args.limits,
        n_pairs=args.pairs,
        tolerance=args.tolerance_mm * 1e-3,
        cosine_threshold=args.cosine_threshold,
        max_stroke=args.max_stroke_mm * 1e-3,
        assumed_mu_p=args.assumed_mu_p,
        max_detour=args.max_detour,
    )
    region, source, contacts, estimates = _planning_region(args, spec, key_perception, config)
    # The plan sees the assumed friction only; --mu-p is the simulated truth.
    stable = plan_configurations(spec, contacts, region, key_pairs, config=config)
    stable = _calibrated_stable(args, spec, stable)
    plan = plan_translation(stable, target, config)
    scene = build_scene(
        spec, SceneConfig(pusher="jaw", pressure=args.pressure, max_stroke=config.max_stroke)
    )
    params = trial_params(args, spec, blocks, com)
    engine = default_engine() if args.engine in (None, "mvt") else args.engine
    result = execute_plans(
        scene,
        params,
        [plan],
        asynchrony=args.asynchrony_mm * 1e-3,
        engine=engine,
        config=config,
        quasistatic=engine_push_config(args).quasistatic,
    )
    summary = {
        "object": spec.name,
        "target_mm": json_mm(target),
        "true_com_mm": json_mm(com),
        "region_source": source,
        "estimate_method": estimates[0]["method"] if estimates else None,
        "estimates": estimates,
        "region_area_mm2": round(region_area_mm2(region), 3),
        # What only a simulation knows: did the region the plan tolerates hold the true CoM?
        "true_com_in_region": bool(Polygon(region.vertices).buffer(1e-9).contains(Point(com))),
        "region_centroid_mm": json_mm(region.centroid),
        "n_configurations": len(stable),
        "n_directions": len(stable.directions(config.direction_bin)),
        "spans_plane": stable.spans_plane,
        "assumed_mu_p": round(stable.assumed_mu_p, 4),
        "true_mu_p": args.mu_p,
        "plan": [_plan_push_json(p) for p in plan.pushes],
        "n_pushes": len(plan.pushes),
        "detour": round(plan.detour, 4),
        "plan_note": plan.note,
        "friction_condition_ok": all(p.friction_ok for p in plan.pushes),
        "engine": engine,
        "speed_mm_s": args.speed_mm_s,
        "asynchrony_mm": args.asynchrony_mm,
        **_execution_json(result, len(plan.pushes)),
        **_success_json(args, stable, plan),
    }
    return summary, spec, stable, plan


def _calibrated_stable(args, spec: ObjectSpec, stable: StableSet) -> StableSet:
    """With --calibration: the stable set ranked by each configuration's calibrated success
    (a push translating within 2 deg at alpha_assumed / delta), else as it was."""
    if args.calibration is None:
        return stable
    from evtjax import calibrated

    return calibrated.calibrated_stable(
        calibrated.load_calibration(args.calibration), spec.category, stable
    )


def _success_json(args, stable: StableSet, plan: Plan) -> dict:
    """With --calibration: `predicted_success`, the union bound over the plan's pushes of their
    calibrated failure bounds, and the best any stable configuration had."""
    if stable.success is None:
        return {}
    from evtjax.calibrated import plan_success

    return {
        "predicted_success": round(plan_success(p.success for p in plan.pushes), 6),
        "calibration": {
            "file": str(args.calibration),
            "push_success": [round(p.success, 6) for p in plan.pushes],
            "best_configuration_success": round(float(np.max(stable.success)), 6),
        },
    }


def _planning_region(args, spec: ObjectSpec, key: jax.Array, config: TranslateConfig):
    """The CoM region the plan starts from: read from --region-from, or the intersection of
    --estimates regions, each estimated with `estimate`'s flags and the friction the plan
    assumes (run 0 with --seed's own key, so `evtjax estimate` reproduces it). Returns the
    region, where it came from, the contact candidates (run 0's), and the estimates' methods
    and areas (empty for a region read from a file)."""
    if args.region_from is not None:
        region = region_from_json(args.region_from, spec)
        return region, str(args.region_from), contact_candidates(args, spec, key), []
    seed = jax.random.key(args.seed)
    runs = []
    for r in range(args.estimates):
        key_r = seed if r == 0 else jax.random.fold_in(seed, 1000 + r)
        estimate = run_single_estimate(args, lambda c: assumed_mu_p(c, config), key=key_r)
        polygon = Polygon(np.asarray(estimate.summary()["region_mm"], dtype=float) * 1e-3)
        runs.append((estimate, polygon))
    region = intersect_regions([polygon for _, polygon in runs], spec.name)
    estimates = [{"method": e.method, "area_mm2": round(p.area * 1e6, 3)} for e, p in runs]
    return region, "estimate", runs[0][0].contacts, estimates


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


def _execution_json(result, n: int) -> dict:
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
