"""Running a study: chunks of trials → results.parquet + manifest.json (evtjax.study.store).

A study names an experiment (evtjax.experiments.registry), the objects, the parameter distributions
and the trial count. Trials run in chunks of a fixed size per object (the last chunk of an object is
padded, so every chunk has the same static shapes and compiles once). Each chunk's randomness is
`fold_in(key(seed), chunk_index)`, so any chunk can run alone, in any order, on any machine, and
give the same rows. Finished chunks are written atomically under DIR/chunks/ and recorded in the
manifest with their row count and sha256; results.parquet is written from the manifest's chunks (in
chunk order) when a run ends. Every command checks the files against the manifest first and holds an
advisory lock on the directory while it writes (evtjax.study.store).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import jax
import numpy as np

from evtjax.errors import input_error
from evtjax.experiments.registry import EXPERIMENTS
from evtjax.objects import load_library
from evtjax.progress import counting_pushes
from evtjax.schema import Study, chunk_key, column_name, param_key
from evtjax.study.store import (
    CHUNK_DIR,
    MANIFEST,
    check_chunks,
    check_unlisted,
    chunk_table,
    finish_results,
    locked,
    open_run,
    write_chunk,
    write_json,
)

# The bar inside a chunk hears of its pushes at most this often (s).
PROGRESS_SECONDS = 0.25

# ---------------------------------------------------------------------------------------------
# Sampling


def sample_params(study: Study, chunk: int) -> dict[str, np.ndarray]:
    """Every distribution field drawn for the chunk's `chunk_size` trials (padding included).

    Uniform draws come from the field's own key; grid fields take a full-factorial cell by trial
    index, so each object sees every grid combination equally often.
    """
    key = chunk_key(study, chunk)
    local = (chunk % study.chunks_per_object) * study.chunk_size + np.arange(study.chunk_size)
    grids = study.grid_params()
    sizes = [len(study.values[g][1]) for g in grids]
    out: dict[str, np.ndarray] = {}
    for name, value in study.values.items():
        if not (isinstance(value, tuple) and value and value[0] in ("const", "uniform", "grid")):
            continue
        column = column_name(name)
        if value[0] == "const":
            out[column] = np.full(study.chunk_size, value[1])
        elif value[0] == "uniform":
            draw = jax.random.uniform(
                param_key(key, name), (study.chunk_size,), minval=value[1], maxval=value[2]
            )
            out[column] = np.asarray(draw, dtype=np.float64)
        else:
            position = grids.index(name)
            stride = int(np.prod(sizes[position + 1 :], dtype=np.int64))
            index = (local // stride) % sizes[position]
            out[column] = np.asarray(value[1])[index]
    return out


# ---------------------------------------------------------------------------------------------
# Running


def parse_chunks(text: str | None, n_chunks: int, source: str = "--chunks") -> range:
    """'a:b' (half-open, like a Python slice; either end may be left out) → a range of chunks."""
    if text is None:
        return range(n_chunks)
    try:
        start_text, stop_text = text.split(":")
        start = int(start_text) if start_text else 0
        stop = int(stop_text) if stop_text else n_chunks
    except ValueError:
        raise input_error(
            "command line", source, "A:B, a half-open range of chunk indices", text
        ) from None
    if not 0 <= start <= stop <= n_chunks:
        raise input_error(
            "command line",
            source,
            f"0 <= A <= B <= {n_chunks} (the study has {n_chunks} chunks)",
            text,
        )
    return range(start, stop)


def run_study(
    study: Study,
    out_dir: str | Path,
    chunks: range | None = None,
    progress_fn: Callable[[int, int, str], None] | None = None,
    stop_after: int | None = None,
    on_chunk: Callable[[int], None] | None = None,
    on_repair: Callable[[str], None] | None = None,
) -> dict:
    """Runs the study's chunks that are not done yet (all, or those in `chunks`) into out_dir.

    Under the directory's lock: first the files are checked against the manifest (damaged or
    missing chunks are recomputed, a stale results.parquet rebuilt, chunks of another study
    refused); then each new chunk is written, and recorded in the manifest; results.parquet is
    written once at the end (or on Ctrl-C), from the manifest's chunks. An interrupt loses at most
    the chunk in flight. `stop_after` ends the run after that many new chunks (tests use it to
    interrupt); `on_repair` hears one line per repaired file. `progress_fn(done, total, label)`
    hears the trials done so far of those to do, once before the first chunk and after each,
    and inside a chunk at most every PROGRESS_SECONDS as its pushes finish (the label then
    counts them; `_ChunkProgress`). The runner prints nothing; `evtjax run` draws a bar.
    Returns the manifest.
    """
    with locked(out_dir) as out_dir:
        manifest, todo = open_for_run(study, out_dir, chunks, on_repair)
        experiment = EXPERIMENTS[study.experiment]
        library = load_library()
        total, trials_done = sum(len(study.chunk_trials(c)) for c in todo), 0
        if progress_fn is not None:
            progress_fn(0, total, "")
        # For the bar inside a chunk: the experiment's guess, or what the last chunk took.
        per_trial = experiment.pushes_per_trial
        pushes_per_chunk = per_trial(study) * study.chunk_size if per_trial else None
        try:
            for count, chunk in enumerate(todo):
                if stop_after is not None and count >= stop_after:
                    break
                inside = _ChunkProgress(
                    progress_fn, study, chunk, trials_done, total, pushes_per_chunk
                )
                with counting_pushes(inside):
                    spec = library[study.chunk_object(chunk)]
                    columns = chunk_columns(study, experiment, spec, chunk)
                if per_trial is None:
                    pushes_per_chunk = inside.pushes or None
                table = chunk_table(study.text_hash, chunk, columns)
                record = write_chunk(out_dir, manifest, chunk, table)
                record_chunk(out_dir, manifest, chunk, record)
                trials_done += record["rows"]
                if progress_fn is not None:
                    progress_fn(trials_done, total, chunk_label(study, chunk))
                if on_chunk is not None:
                    on_chunk(chunk)
        except KeyboardInterrupt:
            finish_results(out_dir, manifest)  # Ctrl-C: the finished chunks are all usable
            raise
        finish_results(out_dir, manifest)
    return manifest


class _ChunkProgress:
    """progress_fn inside a chunk: hears the pushes the chunk finishes (evtjax.progress) and
    passes them on at most every PROGRESS_SECONDS, the chunk's label with its push count, and
    the trials done estimated from the pushes a chunk took before (never a whole chunk, which
    only the finished chunk counts)."""

    def __init__(self, progress_fn, study: Study, chunk: int, done: int, total: int, expected):
        self.progress_fn, self.done, self.total, self.expected = progress_fn, done, total, expected
        self.trials = len(study.chunk_trials(chunk))
        self.label = chunk_label(study, chunk)
        self.pushes, self.last = 0, time.monotonic()

    def __call__(self, n: int, seconds: float = 0.0) -> None:
        self.pushes += n
        if self.progress_fn is None or time.monotonic() - self.last < PROGRESS_SECONDS:
            return
        self.last = time.monotonic()
        share = min(self.pushes / self.expected, 0.99) if self.expected else 0.0
        self.progress_fn(
            self.done + int(share * self.trials),
            self.total,
            f"{self.label}: {self.pushes:,} pushes",
        )


def open_for_run(
    study: Study,
    out_dir: Path,
    chunks: range | None,
    on_repair: Callable[[str], None] | None,
) -> tuple[dict, list[int]]:
    """The checked (and repaired) manifest of a locked out_dir and the chunks still to run."""
    manifest = open_run(study, out_dir)
    for line in check_chunks(out_dir, manifest, repair=True):
        if on_repair is not None:
            on_repair(f"{out_dir / CHUNK_DIR}: recomputing {line}")
    check_unlisted(out_dir, manifest)
    if not (out_dir / MANIFEST).exists():
        write_json(out_dir / MANIFEST, manifest)
    selected = chunks if chunks is not None else range(study.n_chunks)
    done = set(manifest["chunks_done"])
    return manifest, [c for c in selected if c not in done]


def record_chunk(out_dir: Path, manifest: dict, chunk: int, record: dict) -> None:
    """Records a written chunk in the manifest (and clears a failure an earlier run noted)."""
    manifest["chunks"][str(chunk)] = record
    manifest["chunks_done"] = sorted(set(manifest["chunks_done"]) | {chunk})
    failed = manifest.get("chunks_failed", {})
    failed.pop(str(chunk), None)
    if not failed:
        manifest.pop("chunks_failed", None)
    manifest["updated"] = datetime.now(UTC).isoformat(timespec="seconds")
    write_json(out_dir / MANIFEST, manifest)


def chunk_label(study: Study, chunk: int) -> str:
    return f"chunk {chunk + 1}/{study.n_chunks} {study.chunk_object(chunk)}"


def chunk_columns(study: Study, experiment, spec, chunk: int) -> dict[str, np.ndarray]:
    """One chunk's rows (padding dropped): ids, every sampled parameter, every outcome."""
    params = sample_params(study, chunk)
    key = param_key(chunk_key(study, chunk), "experiment")
    local = (chunk % study.chunks_per_object) * study.chunk_size + np.arange(study.chunk_size)
    outcome = experiment.run_chunk(study, spec, params, key, local)
    real = study.chunk_trials(chunk)
    keep = len(real)
    columns = {
        "chunk": np.full(keep, chunk, dtype=np.int64),
        "object": np.array([spec.name] * keep),
        "category": np.array([spec.category] * keep),
        "trial": real.astype(np.int64),
    }
    for name, column in {**params, **outcome}.items():
        column = np.asarray(column)
        if column.shape[0] != study.chunk_size:
            raise AssertionError(f"{study.experiment}: column {name} has {column.shape[0]} rows")
        columns[name] = column[:keep]
    return columns
