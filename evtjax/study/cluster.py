"""Running a study's chunks as Dask tasks: on a local cluster of worker processes
(`evtjax run --workers N`) or on an existing Dask scheduler (`--scheduler ADDRESS`).

Each pending chunk is one task. A worker computes the chunk exactly as the in-process runner does
(evtjax.study.runner.chunk_columns) and returns its table as Arrow IPC bytes; the client alone
writes: the chunk file and its manifest record, atomically, as results arrive, and results.parquet
from the manifest's chunks in chunk order at the end. So resume, --chunks, merge and the store's
checks mean what they mean for an in-process run, and the bytes do not depend on the worker count
or on the order in which chunks finish. A task that raises, or whose worker dies, is tried once
more; a chunk that fails twice is reported, left pending and noted in the manifest
(`chunks_failed`), and the other chunks finish.

Dask is an optional dependency (the `cluster` extra), imported only here and only when asked for.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import socket
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import pyarrow as pa

from evtjax import compile_cache
from evtjax.errors import EvtjaxError
from evtjax.experiments.registry import EXPERIMENTS
from evtjax.objects import load_library
from evtjax.schema import Study
from evtjax.study.runner import chunk_columns, chunk_label, open_for_run, record_chunk
from evtjax.study.store import (
    MANIFEST,
    chunk_table,
    finish_results,
    locked,
    write_chunk,
    write_json,
)

if TYPE_CHECKING:
    from types import ModuleType

    import distributed

# The environment of each local worker process: one XLA CPU device (the client's other XLA flags
# kept) and one OpenMP/BLAS thread, so N workers do not each split their batches over every core.
# Neither changes what a trial computes (checked on quick's com_estimation part, where the
# QP-EVT baseline is the sensitive column). --xla_cpu_multi_thread_eigen=false does change it:
# the QP-EVT errors change (by up to 6e-5 mm on quick), so workers keep the client's Eigen setting.
# XLA reads XLA_FLAGS once, when JAX starts its CPU backend: in a worker, at its first chunk, after
# the Nanny has set this environment.
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
DEVICE_FLAG = "--xla_force_host_platform_device_count"


def worker_env() -> dict[str, str]:
    """THREAD_ENV and the client's XLA_FLAGS with one CPU device."""
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(DEVICE_FLAG)]
    return {**THREAD_ENV, "XLA_FLAGS": " ".join([*flags, f"{DEVICE_FLAG}=1"])}


RETRIES = 1  # a chunk is tried at most twice, whether its task raised or its worker died
MISSING = (
    '--workers/--scheduler: need Dask\'s distributed scheduler (pip install -e ".[cluster]"), '
    "which is not installed"
)


def require_distributed() -> ModuleType:
    """The `distributed` module; EvtjaxError (one line: how to install it) when it is missing."""
    try:
        import distributed
    except ImportError:
        raise EvtjaxError(MISSING) from None
    return distributed


@contextlib.contextmanager
def connect(
    workers: int | None = None, scheduler: str | None = None
) -> Iterator[distributed.Client]:
    """A Dask client: of a new LocalCluster of `workers` processes (one thread each, worker_env()),
    closed on exit, or of the existing scheduler at `scheduler` (e.g. tcp://10.0.0.5:8786)."""
    distributed = require_distributed()
    if scheduler is not None:
        try:
            client = distributed.Client(scheduler, timeout="5s")
        except (OSError, TimeoutError) as err:
            raise EvtjaxError(f"--scheduler {scheduler}: cannot connect ({err})") from None
        with client:
            yield client
        return
    import dask

    # A worker that dies counts as a failed try: after RETRIES deaths the task is given up.
    with dask.config.set({"distributed.scheduler.allowed-failures": RETRIES}):
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            env=worker_env(),
            silence_logs=logging.CRITICAL,
        )
    with cluster, distributed.Client(cluster) as client:
        yield client


@functools.cache
def _library() -> dict:
    return load_library()


def compute_chunk(study: Study, chunk: int) -> tuple[bytes, dict]:
    """One chunk, on a worker: its table as Arrow IPC bytes, and who ran it (worker address,
    host, pid) and for how long (`compute_s`, seconds)."""
    start = time.perf_counter()
    # A local worker inherits the client's cache (JAX_COMPILATION_CACHE_DIR or
    # EVTJAX_CACHE_DIR=off); a remote one uses its own user's cache. Before the first compile.
    compile_cache.enable(compile_cache.settings())
    spec = _library()[study.chunk_object(chunk)]
    columns = chunk_columns(study, EXPERIMENTS[study.experiment], spec, chunk)
    table = chunk_table(study.text_hash, chunk, columns)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    try:
        worker = require_distributed().get_worker().address
    except ValueError:  # called outside a worker (a test calling it directly)
        worker = "in-process"
    info = {
        "worker": worker,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "worker_devices": len(jax.local_devices()),  # 1 when worker_env() reached JAX in time
        "compute_s": round(time.perf_counter() - start, 3),
    }
    return sink.getvalue().to_pybytes(), info


def _write_arrived(out_dir: Path, manifest: dict, chunk: int, payload: bytes, info: dict) -> int:
    """Writes a chunk that came back from a worker and records it; returns its row count."""
    table = pa.ipc.open_stream(payload).read_all()
    record = write_chunk(out_dir, manifest, chunk, table) | info
    record_chunk(out_dir, manifest, chunk, record)
    return record["rows"]


def _error_text(future) -> str:
    try:
        err = future.exception()
    except Exception as cancelled:  # cancelled from elsewhere: no exception of its own
        err = cancelled
    return f"{type(err).__name__}: {err}".strip()


def run_study_on_cluster(
    study: Study,
    out_dir: str | Path,
    client,
    chunks: range | None = None,
    progress_fn: Callable[[int, int, str], None] | None = None,
    on_chunk: Callable[[int], None] | None = None,
    on_repair: Callable[[str], None] | None = None,
    on_failure: Callable[[int, str], None] | None = None,
    compute: Callable[[Study, int], tuple[bytes, dict]] = compute_chunk,
) -> dict:
    """run_study (evtjax.study.runner) with each pending chunk a task on `client`'s workers.

    Same checks, lock, files and interrupt behaviour; `progress_fn` also hears the chunk and
    worker counts in its label; `on_failure(chunk, error)` hears each chunk given up after its
    retry. `compute` is the task (tests pass one that fails or dies). Returns the manifest, whose
    `chunks_failed` lists the chunks of this run that failed twice with their errors."""
    distributed = require_distributed()
    with locked(out_dir) as out_dir:
        manifest, todo = open_for_run(study, out_dir, chunks, on_repair)
        total, trials_done, failed = sum(len(study.chunk_trials(c)) for c in todo), 0, {}
        tag = uuid.uuid4().hex[:8]
        futures = {
            client.submit(
                compute, study, c, retries=RETRIES, pure=False, key=f"evtjax-chunk-{c}-{tag}"
            ): c
            for c in todo
        }
        if progress_fn is not None:
            progress_fn(0, total, _cluster_label(client, 0, len(todo), ""))
        try:
            for count, future in enumerate(distributed.as_completed(futures), start=1):
                chunk = futures[future]
                if future.status != "finished":
                    failed[str(chunk)] = _error_text(future)
                    if on_failure is not None:
                        on_failure(chunk, failed[str(chunk)])
                    continue
                trials_done += _write_arrived(out_dir, manifest, chunk, *future.result())
                if progress_fn is not None:
                    label = _cluster_label(client, count, len(todo), chunk_label(study, chunk))
                    progress_fn(trials_done, total, label)
                if on_chunk is not None:
                    on_chunk(chunk)
        finally:
            client.cancel(list(futures))
            _note_failures(out_dir, manifest, failed)
            finish_results(out_dir, manifest)  # also on Ctrl-C: the finished chunks are usable
    return manifest


def _note_failures(out_dir: Path, manifest: dict, failed: dict[str, str]) -> None:
    if failed:
        manifest["chunks_failed"] = {**manifest.get("chunks_failed", {}), **failed}
        write_json(out_dir / MANIFEST, manifest)


def _cluster_label(client, count: int, todo: int, last: str) -> str:
    workers = len(client.nthreads())
    return f"{count}/{todo} chunks, {workers} workers" + (f", {last}" if last else "")
