"""Pushes per second: MJX and the quasi-static engine against native MuJoCo (mujoco.rollout), all cores.

Both engines run the same scene, solver settings and pushes (line offsets spread over +-15 mm, CoM
at the centroid), two calls per engine and batch size: the first compiles ahead of time (reported
as compile_s; for native MuJoCo the outcome reduction's), the second is timed. The quasi-static engine runs the same kind of pushes at
--quasistatic-batches with each limit surface ("quasistatic": exact, "quasistatic_ellipsoid"). `--study` prints the timestep and iteration study
(sim.solver_study) instead.
"""

from __future__ import annotations

import os
import time

# What the bench times: the two MuJoCo engines, then the quasi-static one with each surface.
ENGINE_RUNS = ("mujoco", "mjx", "quasistatic", "quasistatic_ellipsoid")


def add_arguments(parser) -> None:
    from evtjax.commands.flags import count, count_list, distance_mm, speed_mm_s

    parser.add_argument("--object", default="rectangle", help="object name (default rectangle)")
    parser.add_argument("--pressure", choices=("pads", "corners"), default="pads")
    parser.add_argument(
        "--speed-mm-s", type=speed_mm_s, default=50.0, help="push speed, [1, 1000] (default 50)"
    )
    parser.add_argument(
        "--distance-mm", type=distance_mm, default=20.0, help="push distance, (0, 1000] (20)"
    )
    parser.add_argument(
        "--mjx-batches",
        type=count_list("MJX batch sizes", 1, 8192),
        default=[1, 64, 512, 1024],
        help="MJX batch sizes, each 1-8192 (default 1,64,512,1024)",
    )
    parser.add_argument(
        "--native-batch",
        type=count("native batch size", 1, 8192),
        default=256,
        help="native batch, 1-8192 (256)",
    )
    parser.add_argument(
        "--quasistatic-batches",
        type=count_list("quasi-static batch sizes", 1, 65536),
        default=[4096],
        help="quasi-static engine batch sizes, each 1-65536 (default 4096), both limit surfaces",
    )
    parser.add_argument(
        "--study", action="store_true", help="print the timestep/iteration study table instead"
    )


def run(args) -> None:
    if args.study:
        _print_solver_study(args.json)
        return
    import jax

    from evtjax.commands.flags import print_json
    from evtjax.objects import get_object
    from evtjax.sim.engines import default_engine
    from evtjax.sim.push import rollout_steps
    from evtjax.sim.scene import SceneConfig, build_scene

    spec = get_object(args.object)
    scene = build_scene(spec, SceneConfig(pressure=args.pressure))
    pushes_per_s, compile_s, broken = _measure(spec, scene, args)
    best_mjx = max(pushes_per_s["mjx"].values())
    best_native = max(pushes_per_s["mujoco"].values())
    best_qs = max(pushes_per_s["quasistatic"].values())
    best_qs_ellipsoid = max(pushes_per_s["quasistatic_ellipsoid"].values())
    steps = rollout_steps(scene, args.speed_mm_s * 1e-3, args.distance_mm * 1e-3)
    payload = {
        "object": spec.name,
        "pressure": args.pressure,
        "speed_mm_s": args.speed_mm_s,
        "steps_per_push": steps,
        "timestep_ms": scene.config.solver.timestep * 1e3,
        "iterations": scene.config.solver.iterations,
        "devices": [str(d) for d in jax.local_devices()],
        "threads_native": os.cpu_count(),
        "pushes_per_s": pushes_per_s,
        "compile_s": compile_s,
        "ratio_mjx_best_vs_native": best_mjx / best_native,
        "quasistatic_pushes_per_s": best_qs,
        "ratio_quasistatic_vs_native": best_qs / best_native,
        "quasistatic_ellipsoid_pushes_per_s": best_qs_ellipsoid,
        "ratio_quasistatic_ellipsoid_vs_native": best_qs_ellipsoid / best_native,
        "broken": broken,
        "default_engine": default_engine(),
    }
    if args.json:
        print_json(payload)
        return
    print(
        f"{spec.name}, {args.pressure}, {args.speed_mm_s:g} mm/s, {steps} steps per push, "
        f"devices {payload['devices']}"
    )
    print(f"{'engine':<22}{'batch':>7}{'pushes/s':>11}{'compile s':>11}")
    for engine in ENGINE_RUNS:
        for b, rate in pushes_per_s[engine].items():
            print(f"{engine:<22}{b:>7}{rate:>11.1f}{compile_s[engine][b]:>11.1f}")
    print(
        f"best / native: MJX {payload['ratio_mjx_best_vs_native']:.2f}, quasi-static "
        f"{payload['ratio_quasistatic_vs_native']:.1f} (exact), "
        f"{payload['ratio_quasistatic_ellipsoid_vs_native']:.1f} (ellipsoid); broken rollouts: "
        f"{broken}; default engine here: {payload['default_engine']}"
    )


def _print_solver_study(as_json: bool) -> None:
    """`--study`: the timestep and iteration study (sim.solver_study), as JSON or a table."""
    from evtjax.commands.flags import print_json
    from evtjax.sim.solver_study import STUDY_REFERENCE, solver_study

    rows = solver_study()
    if as_json:
        print_json({"solver_study": rows})
        return
    print(
        f"{'dt ms':>6}{'iters':>6}{'steps':>7}{'max dθ°':>9}{'med dθ°':>9}"
        f"{'max@30':>8}{'max@150':>8}{'max dx mm':>11}{'med dx mm':>11}"
    )
    for r in rows:
        print(
            f"{r['timestep_ms']:>6.1f}{r['iterations']:>6}{r['steps_per_push']:>7}"
            f"{r['dtheta_max_deg']:>9.2f}{r['dtheta_median_deg']:>9.2f}"
            f"{r['dtheta_max_deg_30mm_s']:>8.2f}{r['dtheta_max_deg_150mm_s']:>8.2f}"
            f"{r['disp_max_mm']:>11.2f}{r['disp_median_mm']:>11.2f}"
        )
    print(f"reference: dt {STUDY_REFERENCE[0] * 1e3} ms, {STUDY_REFERENCE[1]} iterations")


def _measure(spec, scene, args) -> tuple[dict, dict, int]:
    """Pushes per second and compile seconds per engine and batch size (two calls each: native
    MuJoCo at --native-batch, MJX at each of --mjx-batches), and the broken rollouts in all."""
    import numpy as np

    pushes_per_s: dict = {e: {} for e in ENGINE_RUNS}
    compile_s: dict = {e: {} for e in ENGINE_RUNS}
    broken = 0
    runs = [("mujoco", args.native_batch)]
    runs += [("mjx", b) for b in args.mjx_batches]
    runs += [(e, b) for e in ENGINE_RUNS[2:] for b in args.quasistatic_batches]
    for engine, n in runs:
        run_s, compiled, out = _timed(scene, engine, *_batch(spec, scene, n, args))
        pushes_per_s[engine][str(n)] = n / run_s
        compile_s[engine][str(n)] = compiled
        broken += int(np.sum(out.broken))
    return pushes_per_s, compile_s, broken


def _batch(spec, scene, n: int, args):
    """n pushes up from the bottom edge, their lines spread over +-15 mm, CoM at the centroid."""
    import numpy as np

    from evtjax.sim.push import finger_pushes, make_params, snap_to_outline

    offsets = np.linspace(-15e-3, 15e-3, n) if n > 1 else np.zeros(1)
    y = spec.outline[:, 1].min()
    contact, _ = zip(*(snap_to_outline(scene, [x, y]) for x in offsets), strict=True)
    params = make_params(spec, n, com=[0.0, 0.0], speed=args.speed_mm_s * 1e-3)
    pushes = finger_pushes(np.asarray(contact), [0.0, 1.0], distance=args.distance_mm * 1e-3)
    return params, pushes


def _timed(scene, run: str, params, pushes):
    """Two calls of the same pushes: the seconds the first spent compiling ahead of time, and
    the wall time of the second (the steady state a study's chunks see: a first run also pays
    for allocating buffers and starting threads, 0.4 s of a 0.7 s quasi-static call at batch
    4096), and its outcome. run: an ENGINE_RUNS name (the engine, and for the quasi-static
    one its limit surface)."""
    import numpy as np

    from evtjax.sim.compiled import COMPILE_SECONDS
    from evtjax.sim.config import PushConfig, QuasistaticConfig
    from evtjax.sim.push import push

    engine, _, surface = run.partition("_")
    config = PushConfig(quasistatic=QuasistaticConfig(limit_surface=surface or "exact"))
    COMPILE_SECONDS.clear()
    np.asarray(push(scene, params, pushes, engine=engine, config=config).dtheta)
    compiled = sum(COMPILE_SECONDS.values())
    t0 = time.perf_counter()
    out = push(scene, params, pushes, engine=engine, config=config)
    np.asarray(out.dtheta)
    return time.perf_counter() - t0, compiled, out
