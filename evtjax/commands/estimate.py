"""`evtjax estimate`: Algorithm 1 (or a QP baseline) on one trial: perception or exact normals,
pushes, the region and estimate after each push."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import baselines, region
from evtjax.commands.flags import add_estimate_flags, png_path, print_json, true_com
from evtjax.errors import EvtjaxError
from evtjax.estimate import (
    EstimateConfig,
    EstimateRecord,
    initial_regions,
    json_deg,
    json_mm,
    mvt_push_fn,
    outline_contacts,
    physics_push_fn,
    region_outline_mm,
    run_algorithm1,
)
from evtjax.objects import ObjectSpec
from evtjax.perception import Camera, perceive
from evtjax.physics import make_params
from evtjax.scene import SceneConfig, build_scene
from evtjax.types import Contacts, RegionGrid


def add(sub) -> None:
    p = sub.add_parser("estimate", help="estimate one object's CoM by pushing (Algorithm 1)")
    add_estimate_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, metavar="FILE", help="draw the regions and pushes (PNG)")
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.objects import get_object

    get_object(args.object)  # a typo in the name is refused before perception starts
    plot = None if args.plot is None else png_path(args.plot, "--plot")
    result = run_single_estimate(args)
    if plot is not None:
        from evtjax.report import plot_estimate

        plot_estimate(result, plot)
        print(f"wrote {plot}", file=sys.stderr)
    summary = result.summary()
    if args.json:
        print_json(summary)
        return
    print(
        f"{args.object}: {args.method}, true CoM ({summary['true_com_mm'][0]:.1f}, "
        f"{summary['true_com_mm'][1]:.1f}) mm, mu_p {args.mu_p:g}"
    )
    print(
        f"{'push':>4} {'contact mm':>16} {'dir deg':>8} {'dtheta deg':>10} {'area mm2':>9} "
        f"{'error mm':>8} contained"
    )
    for i, rec in enumerate(summary["pushes"], 1):
        x, y = rec["contact_mm"]
        dth = "—" if rec["dtheta_deg"] is None else f"{rec['dtheta_deg']:.2f}"
        print(
            f"{i:>4} ({x:7.1f},{y:7.1f}) {rec['direction_deg']:8.1f} {dth:>10} "
            f"{rec['area_mm2']:9.1f} {rec['error_mm']:8.2f} {rec['contained']}"
        )
    ex, ey = summary["estimate_mm"]
    print(
        f"estimate ({ex:.1f}, {ey:.1f}) mm, error {summary['error_mm']:.2f} mm, "
        f"contained {summary['contained']}"
    )


@dataclasses.dataclass(frozen=True)
class SingleEstimate:
    """One trial of `evtjax estimate`: the object, its grid, the true CoM, the record (B = 1)
    and every intermediate region (T + 1, for plots)."""

    spec: ObjectSpec
    grid: RegionGrid
    com: np.ndarray
    record: EstimateRecord | None  # None for qp-uniform, which keeps no region
    regions: list
    contacts: Contacts
    method: str
    qp: object = None  # baselines.QPRecord for the QP methods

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
            "object": self.spec.name,
            "method": self.method,
            "true_com_mm": json_mm(self.com),
            "pushes": pushes,
            "n_pushes": len(pushes),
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
            "object": self.spec.name,
            "method": self.method,
            "true_com_mm": json_mm(self.com),
            "pushes": pushes,
            "n_pushes": len(pushes),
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


def run_single_estimate(args) -> SingleEstimate:
    """`evtjax estimate`: perceive (or take exact normals), then Algorithm 1 on one trial."""
    from evtjax.objects import get_object

    spec = get_object(args.object)
    com, config_name = true_com(spec, args.com_mm, args.blocks)
    if args.pushes < 1:
        raise EvtjaxError(f"--pushes: expected at least 1, got {args.pushes}")
    key = jax.random.key(args.seed)
    key_perception, key_pushes = jax.random.split(key)
    contacts = contact_candidates(args, spec, key_perception)
    batched = jax.tree.map(lambda x: jnp.asarray(x)[None], contacts)
    config = EstimateConfig(
        variant="evt1" if args.method == "evt1" else "band",
        pushes=args.pushes,
        d_e=args.d_e_mm * 1e-3,
        theta_e=math.radians(args.theta_e_deg),
    )
    grid = region.make_grid([spec.hull])[0]
    coms = com[None]
    if args.engine == "mvt":
        push_fn = mvt_push_fn(spec, coms, np.array([args.mu_p]))
    else:
        scene = build_scene(spec, SceneConfig(pressure=args.pressure))
        params = make_params(
            spec,
            1,
            config=config_name,
            com=coms,
            mu_p=args.mu_p,
            mu_g=args.mu_g,
            speed=args.speed_mm_s * 1e-3,
        )
        push_fn = physics_push_fn(scene, params, config.distance, config.theta_pt, args.engine)

    key_qp = jax.random.fold_in(key_pushes, 1)
    qp_config = baselines.QPConfig(pushes=args.pushes, d_e=config.d_e, theta_e=config.theta_e)
    if args.method == "qp-uniform":
        qp = baselines.run_qp_uniform(spec, batched, coms, push_fn, key_qp, qp_config)
        return SingleEstimate(spec, grid, com, None, [], contacts, args.method, qp)
    regions = [jax.tree.map(lambda x: x[0], initial_regions(grid, spec, 1))]
    history = baselines.RegionHistory()

    def on_round(t, r):
        regions.append(jax.tree.map(lambda x: x[0], r))
        history(t, r)

    record = run_algorithm1(
        spec, grid, batched, coms, push_fn, key_pushes, config, on_round=on_round
    )
    qp = None
    if args.method == "qp-evt":
        qp = baselines.qp_evt(
            record, history.stacked(config.pushes), grid, spec, coms, key_qp, qp_config
        )
    return SingleEstimate(spec, grid, com, record, regions, contacts, args.method, qp)


def contact_candidates(args, spec, key):
    """The contact candidates of `estimate` and `translate`: perceived by the synthetic camera
    (--px-per-mm), or with --exact-normals on the true outline (bounds widened by the normal's
    turn within --d-e-mm)."""
    if args.exact_normals:
        return outline_contacts(spec, d_e=args.d_e_mm * 1e-3)
    camera = Camera.fit(spec, px_per_m=args.px_per_mm * 1e3)
    return perceive(spec, camera, key, m=64)
