"""How fast a study runs against its own engine (`evtjax bench study`).

Chunks of a study are computed exactly as `evtjax run` computes them (runner.chunk_columns:
sampling, perception, the pushes, the rules, the columns; nothing is written), each timed as a
whole, while evtjax.progress hears the pushes the engine finished and the engine's seconds for
them. So the study's pushes per second stand beside the engine's on the very same pushes: the
gap between the two is the study's own overhead, not a difference of pushes.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from evtjax.errors import EvtjaxError
from evtjax.experiments.registry import EXPERIMENTS
from evtjax.objects import load_library
from evtjax.progress import counting_pushes
from evtjax.schema import Study
from evtjax.study import runner


def study_throughput(
    study: Study,
    objects: tuple[str, ...] | None = None,
    chunks: int = 1,
    progress_fn: Callable[[int, int, str], None] | None = None,
) -> dict:
    """Times `chunks` chunks of each object (default: every object of the study) after one
    warm-up chunk per object (its compiles, or their loading from the cache, left out).

    Returns per object and in all: trials, pushes, the chunks' wall seconds (`study_s`) and the
    engine's seconds inside them (`engine_s`); pushes per second of each, and their ratio."""
    names = tuple(objects or study.objects)
    unknown = [n for n in names if n not in study.objects]
    if unknown:
        raise EvtjaxError(f"--object: {unknown[0]!r} is not an object of {study.name}")
    experiment, library = EXPERIMENTS[study.experiment], load_library()
    rows = {}
    for i, name in enumerate(names):
        first = study.objects.index(name) * study.chunks_per_object
        timed = [first + k % study.chunks_per_object for k in range(chunks)]
        row = dict(trials=0, pushes=0, study_s=0.0, engine_s=0.0)
        for count, chunk in enumerate([first, *timed]):
            heard = dict(pushes=0, engine_s=0.0)

            def hear(n: int, seconds: float, heard=heard) -> None:
                heard["pushes"] += n
                heard["engine_s"] += seconds

            t0 = time.perf_counter()
            with counting_pushes(hear):
                columns = runner.chunk_columns(study, experiment, library[name], chunk)
            if count == 0:
                continue  # the warm-up
            row["study_s"] += time.perf_counter() - t0
            row["trials"] += len(columns["trial"])
            row["pushes"] += heard["pushes"]
            row["engine_s"] += heard["engine_s"]
        rows[name] = _rates(row)
        if progress_fn is not None:
            progress_fn(i + 1, len(names), name)
    total = {
        k: sum(r[k] for r in rows.values()) for k in ("trials", "pushes", "study_s", "engine_s")
    }
    return {
        "study": study.name,
        "experiment": study.experiment,
        "objects": rows,
        "all": _rates(total),
    }


def _rates(row: dict) -> dict:
    study_rate = row["pushes"] / row["study_s"] if row["study_s"] else float("nan")
    engine_rate = row["pushes"] / row["engine_s"] if row["engine_s"] else float("nan")
    return row | {
        "study_pushes_per_s": study_rate,
        "engine_pushes_per_s": engine_rate,
        "ratio_study_vs_engine": study_rate / engine_rate if row["engine_s"] else float("nan"),
    }
