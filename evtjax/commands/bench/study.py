"""A study's pushes per second beside its engine's: on the study's own pushes and on bench physics's.

Chunks of the study are computed as `evtjax run` computes them (nothing written), after one
warm-up chunk per object; the engine's seconds inside them are heard from the push layer
(evtjax.study.throughput). The reference is `bench physics`'s batch (pushes up from the bottom
edge, lines spread over +-15 mm, CoM at the centroid, 20 mm) on the study's engine at the
study's chunk size, measured in the same run, on the study's first object.
"""

from __future__ import annotations

from pathlib import Path


def add_arguments(parser) -> None:
    from evtjax.commands.flags import count

    parser.add_argument(
        "study",
        type=Path,
        nargs="?",
        default=Path("studies/evt_million.toml"),
        help="the study file (default studies/evt_million.toml)",
    )
    parser.add_argument(
        "--object",
        action="append",
        metavar="NAME",
        help="time this object of the study only (repeatable; default every object)",
    )
    parser.add_argument(
        "--chunks",
        type=count("chunks per object", 1, 100),
        default=1,
        help="timed chunks per object, 1-100 (default 1), after one warm-up chunk",
    )


def run(args) -> None:
    import sys

    from evtjax.commands.flags import print_json, readable_file

    readable_file(args.study, "study file")

    from evtjax.study.loading import load_studies
    from evtjax.study.throughput import study_throughput

    studies = load_studies(args.study)
    if len(studies) > 1:
        from evtjax.errors import EvtjaxError

        raise EvtjaxError(f"{args.study}: bench study times single studies, not a file of parts")
    (study,) = studies

    def progress(done, total, name):
        print(f"  {done}/{total} {name}", file=sys.stderr, flush=True)

    out = study_throughput(study, tuple(args.object or ()), args.chunks, progress_fn=progress)
    out["reference"] = _reference(study)
    ref = out["reference"]
    out["ratio_study_vs_reference"] = (
        out["all"]["study_pushes_per_s"] / ref["pushes_per_s"] if ref else None
    )
    if args.json:
        print_json(out)
        return
    _print(out)


def _reference(study) -> dict | None:
    """bench physics's pushes on the study's engine at its chunk size (None for 'mvt')."""
    from types import SimpleNamespace

    from evtjax.commands.bench.physics import _batch, _timed
    from evtjax.objects import get_object
    from evtjax.sim.scene import SceneConfig, build_scene

    v = study.values
    engine = v["physics.engine"]
    if engine == "mvt":
        return None
    # bench physics's run names: "quasistatic" is the exact surface, "quasistatic_ellipsoid".
    ellipsoid = engine == "quasistatic" and v["physics.limit_surface"] == "ellipsoid"
    run = "quasistatic_ellipsoid" if ellipsoid else engine
    spec = get_object(study.objects[0])
    scene = build_scene(spec, SceneConfig(pressure=v["physics.pressure"]))
    flags = SimpleNamespace(speed_mm_s=50.0, distance_mm=20.0)
    n = study.chunk_size
    seconds, _, _ = _timed(scene, run, *_batch(spec, scene, n, flags))
    return {"object": spec.name, "engine": run, "batch": n, "pushes_per_s": n / seconds}


def _print(out: dict) -> None:
    print(f"{out['study']} ({out['experiment']}): pushes per second, timed chunks")
    print(f"{'object':<14}{'trials':>8}{'pushes':>9}{'study/s':>10}{'engine/s':>10}{'ratio':>7}")
    for name, r in [*out["objects"].items(), ("all", out["all"])]:
        print(
            f"{name:<14}{r['trials']:>8}{r['pushes']:>9}{r['study_pushes_per_s']:>10.0f}"
            f"{r['engine_pushes_per_s']:>10.0f}{r['ratio_study_vs_engine']:>7.2f}"
        )
    ref = out["reference"]
    if ref is not None:
        print(
            f"bench physics's pushes ({ref['engine']}, {ref['object']}, batch {ref['batch']}, "
            f"20 mm from the centroid): {ref['pushes_per_s']:.0f}/s; the study's "
            f"{out['all']['study_pushes_per_s']:.0f}/s is {out['ratio_study_vs_reference']:.2f} "
            "of it"
        )
