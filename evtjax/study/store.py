"""The files of a study run: the manifest, chunk files and results.parquet (Parquet, written
atomically), the directory's advisory lock, checks of the files against the manifest, and merging
runs of one study from several directories.

The manifest is the one record of what a directory holds: for each finished chunk the name,
row count and sha256 of its file, and for results.parquet the chunks it was built from and its
own sha256. Every command checks the files against it before trusting them, and never reads a
file the manifest does not list (it only reads a footer to tell whose an unlisted chunk is).
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import hashlib
import json
import math
import os
import platform
import re
import shutil
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

import jax
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from evtjax.errors import EvtjaxError, input_error
from evtjax.schema import Study
from evtjax.user_files import check_existing_dir

MANIFEST = "manifest.json"
RESULTS = "results.parquet"
CHUNK_DIR = "chunks"
PART_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
DEPENDENCIES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "shapely", "optax", "pyarrow")


LOCK = ".lock"
SUITE = "suite.json"
CHUNK_NAME = re.compile(r"chunk-(\d{6})\.parquet")
# Parquet key/value metadata of chunk files and results.parquet: which study wrote them, so a
# file swapped in from another study is recognised even where no checksum says otherwise.
META_STUDY = b"evtjax.study_sha256"
META_CHUNK = b"evtjax.chunk"


def _os_problem(err: OSError) -> str:
    return err.strerror or type(err).__name__


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


# What a killed process leaves: `_tmp_name`s and `check_writable`'s probes, by their pid.
LEFTOVER = re.compile(r"\..+\.tmp-(\d+)|\.write-test-(\d+)")


def _tidy(out_dir: Path) -> None:
    """Removes the temporary files other processes left in DIR and DIR/chunks (a kill between
    writing one and renaming it). Called with the lock held: every writer of DIR holds it, so no
    one else is writing them now. What cannot be removed stays for the next try."""
    for folder in (out_dir, out_dir / CHUNK_DIR):
        try:
            names = [e.name for e in os.scandir(folder) if e.is_file(follow_symlinks=False)]
        except OSError:
            continue
        for name in names:
            match = LEFTOVER.fullmatch(name)
            if match and int(match[1] or match[2]) != os.getpid():
                with contextlib.suppress(OSError):
                    (folder / name).unlink()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Writes data to path through a temporary file and a rename, so no reader sees half a file."""
    tmp = _tmp_name(path)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise EvtjaxError(f"{path}: cannot write ({_os_problem(err)})") from None


def write_json(path: Path, payload: dict) -> None:
    """payload as indented, key-sorted JSON, written atomically (the manifest, the suite index)."""
    atomic_write_bytes(path, (json.dumps(payload, indent=2, sort_keys=True) + "\n").encode())


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_table(path: Path, table) -> dict:
    """Writes a pyarrow table atomically; returns its manifest record (file, rows, sha256)."""
    tmp = _tmp_name(path)
    try:
        pq.write_table(table, tmp)
        record = {"file": path.name, "rows": table.num_rows, "sha256": _sha256(tmp)}
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise EvtjaxError(f"{path}: cannot write ({_os_problem(err)})") from None
    return record


def chunk_table(study_hash: str, chunk: int, columns: Mapping) -> pa.Table:
    """A chunk's columns as the Arrow table of its file, with the study and chunk in its metadata
    (built where the chunk ran: in process, or on a Dask worker, which sends it as Arrow IPC)."""
    table = pa.table({k: np.asarray(v) for k, v in columns.items()})
    return table.replace_schema_metadata({META_STUDY: study_hash, META_CHUNK: str(chunk)})


def write_chunk(out_dir: Path, manifest: dict, chunk: int, table: pa.Table) -> dict:
    """A chunk's table into its file, atomically, once its columns are checked against the
    chunks already done; returns its manifest record."""
    done = manifest["chunks_done"]
    if done:
        first = pq.read_schema(chunk_file(out_dir, done[0]))
        _check_same_columns(out_dir, [done[0], chunk], [first, table.schema])
    return write_table(chunk_file(out_dir, chunk), table)


def _write_results(out_dir: Path, manifest: dict) -> dict | None:
    """results.parquet from the manifest's chunks (already verified), in chunk order, so its
    bytes do not depend on the order in which chunks finished. No chunk: no results file."""
    path = out_dir / RESULTS
    done = manifest["chunks_done"]
    if not done:
        path.unlink(missing_ok=True)
        return None
    tables = [pq.read_table(chunk_file(out_dir, c)).replace_schema_metadata(None) for c in done]
    _check_same_columns(out_dir, done, [t.schema for t in tables])
    table = pa.concat_tables(tables)
    table = table.replace_schema_metadata({META_STUDY: manifest["study_sha256"]})
    return write_table(path, table) | {"chunks": list(done)}


def _check_same_columns(out_dir: Path, chunks: list[int], schemas: list[pa.Schema]) -> None:
    """Every chunk's columns are the first's: chunks written by another version of evtjax
    (a column added or retyped since) are refused naming them, and every chunk stays."""
    first = schemas[0]
    for chunk, schema in zip(chunks, schemas, strict=True):
        if schema.equals(first):
            continue
        names, other = set(first.names), set(schema.names)
        diff = sorted(names ^ other) or [
            f"{f.name} ({f.type} against {schema.field(f.name).type})"
            for f in first
            if f.name in other and not f.type.equals(schema.field(f.name).type)
        ]
        raise EvtjaxError(
            f"{out_dir}: chunk {chunk} does not have the columns of chunk {chunks[0]} "
            f"({', '.join(diff[:6])}{' ...' if len(diff) > 6 else ''}): they were written by "
            "different versions of evtjax. Every chunk is kept; finish the study with the "
            "version that started it, or run it again into a new DIR."
        )


def read_results(out_dir: Path) -> dict[str, np.ndarray]:
    """results.parquet as columns of numpy arrays, after checking it against the manifest (a
    stale one is rebuilt when the directory can be written, refused otherwise)."""
    out_dir = Path(out_dir)
    manifest = verify_store(out_dir)
    path = out_dir / RESULTS
    if not manifest["chunks_done"]:
        raise EvtjaxError(f"{path}: no results yet (run the study first)")
    table = pq.read_table(path)
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def chunk_file(out_dir: Path, chunk: int) -> Path:
    return out_dir / CHUNK_DIR / f"chunk-{chunk:06d}.parquet"


def versions() -> dict[str, str]:
    found = {"evtjax": _version("evtjax"), "python": platform.python_version()}
    for name in DEPENDENCIES:
        found[name] = _version(name)
    return found


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


# ---------------------------------------------------------------------------------------------
# Directories and the lock


def ensure_dir(path: Path, what: str = "results directory") -> Path:
    """Creates `path` (and its parents); EvtjaxError naming it when it is a file or cannot be made."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise EvtjaxError(f"{path}: is a file, expected a {what}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot create the {what} ({_os_problem(err)})") from None
    return path


def check_writable(path: Path) -> None:
    """Creates and removes a file in the directory `path`: the one check that also holds where
    permission bits say nothing (root, read-only mounts, immutable directories)."""
    probe = path / f".write-test-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise EvtjaxError(f"{path}: not writable ({_os_problem(err)})") from None


_HELD: dict[str, list] = {}  # resolved directory -> [fd, depth]: the locks this process holds


@contextlib.contextmanager
def locked(out_dir: str | Path, create: bool = True):
    """An advisory lock (fcntl.flock on DIR/.lock, holder's pid written in it) for everything
    that writes into a results directory. Re-entrant within a process. The kernel releases it
    when the process ends, however it ends, so a killed run never leaves the directory locked.
    Also checks that the directory can be written, before any work is done."""
    out_dir = ensure_dir(out_dir) if create else check_existing_dir(out_dir)
    key = str(out_dir.resolve())
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield out_dir
        finally:
            _HELD[key][1] -= 1
        return
    path = out_dir / LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise EvtjaxError(
            f"{out_dir}: not writable (cannot create its lock file {LOCK}: {_os_problem(err)})"
        ) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
        os.close(fd)
        raise EvtjaxError(
            f"{out_dir}: in use by process {holder or '(pid not yet written)'}, which holds "
            f"{path}; wait for it to end or use another directory"
        ) from None
    try:
        check_writable(out_dir)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        _tidy(out_dir)
        _HELD[key] = [fd, 1]
        yield out_dir
    finally:
        _HELD.pop(key, None)
        os.close(fd)


# ---------------------------------------------------------------------------------------------
# The manifest


def read_manifest(out_dir: Path) -> dict:
    """DIR/manifest.json, checked field by field; EvtjaxError naming the file and the field."""
    out_dir = check_existing_dir(out_dir, "study directory")
    path = out_dir / MANIFEST
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise EvtjaxError(f"{out_dir}: not a study directory (no {MANIFEST})") from None
    except IsADirectoryError:
        raise EvtjaxError(f"{path}: is a directory, expected the JSON manifest") from None
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read ({_os_problem(err)})") from None
    try:
        manifest = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise EvtjaxError(f"{path}: not valid JSON (not UTF-8 text)") from None
    except json.JSONDecodeError as err:
        raise EvtjaxError(f"{path}: not valid JSON: {err}") from None
    validate_manifest(manifest, path)
    return manifest


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def validate_manifest(m, path: Path) -> None:
    """The manifest's fields have the types and ranges this module writes, and its chunk records
    agree with chunks_done (a hand-edited or foreign manifest is refused, never half-trusted)."""
    if not isinstance(m, dict):
        raise input_error(path, "top level", "a JSON object", type(m).__name__)
    for key in ("study_file", "study_name", "experiment"):
        if not isinstance(m.get(key), str):
            raise input_error(path, key, "a string", m.get(key))
    if not isinstance(m.get("study_file_from_dir", ""), str):
        raise input_error(path, "study_file_from_dir", "a string", m["study_file_from_dir"])
    sha = m.get("study_sha256")
    if not (isinstance(sha, str) and re.fullmatch(r"[0-9a-f]{64}", sha)):
        raise input_error(path, "study_sha256", "a sha256 in hex", sha)
    for key, lo in (("seed", 0), ("trials_per_object", 1), ("chunk_size", 1), ("n_chunks", 1)):
        if not (_is_int(m.get(key)) and m[key] >= lo):
            raise input_error(path, key, f"an integer >= {lo}", m.get(key))
    objects = m.get("objects")
    if not (isinstance(objects, list) and objects and all(isinstance(o, str) for o in objects)):
        raise input_error(path, "objects", "a non-empty list of object names", objects)
    n_chunks = math.ceil(m["trials_per_object"] / m["chunk_size"]) * len(objects)
    if m["n_chunks"] != n_chunks:
        raise input_error(
            path,
            "n_chunks",
            f"{n_chunks} (objects x trials_per_object / chunk_size)",
            m["n_chunks"],
        )
    _validate_object_files(m.get("object_files", {}), path)
    if not isinstance(m.get("versions"), dict):
        raise input_error(path, "versions", "an object of package versions", m.get("versions"))
    devices = m.get("devices")
    if not (isinstance(devices, list) and all(isinstance(d, str) for d in devices)):
        raise input_error(path, "devices", "a list of device names", devices)
    _validate_failed(m.get("chunks_failed", {}), path)
    done = m.get("chunks_done")
    if not isinstance(done, list):
        raise input_error(path, "chunks_done", "a list of chunk indices", done)
    for i, c in enumerate(done):
        if not (_is_int(c) and 0 <= c < m["n_chunks"]):
            raise input_error(
                path, f"chunks_done[{i}]", f"a chunk index in 0..{m['n_chunks'] - 1}", c
            )
    if done != sorted(set(done)):
        raise input_error(path, "chunks_done", "increasing chunk indices, each once", done)
    if "chunks" not in m:
        return  # written before chunk records existed: `run` recomputes those chunks
    _validate_chunk_records(m["chunks"], done, path)
    results = m.get("results")
    if results is not None and not (
        isinstance(results, dict)
        and _is_int(results.get("rows"))
        and isinstance(results.get("sha256"), str)
        and isinstance(results.get("chunks"), list)
    ):
        raise input_error(path, "results", '{"rows": N, "sha256": ..., "chunks": [...]}', results)


def _validate_chunk_records(records, done: list, path: Path) -> None:
    """chunks: one record (file, rows, sha256) for each chunk in chunks_done, and no other."""
    if not isinstance(records, dict):
        raise input_error(path, "chunks", "an object of chunk records", records)
    for key, record in records.items():
        where = f"chunks.{key}"
        if not (key.isdigit() and int(key) in done):
            raise input_error(path, where, "a record only for a chunk in chunks_done")
        if not (
            isinstance(record, dict)
            and record.get("file") == chunk_file(Path(), int(key)).name
            and _is_int(record.get("rows"))
            and record["rows"] >= 0
            and isinstance(record.get("sha256"), str)
        ):
            raise input_error(
                path,
                where,
                f'{{"file": "{chunk_file(Path(), int(key)).name}", "rows": N, "sha256": ...}}',
                record,
            )
    missing = [c for c in done if str(c) not in records]
    if missing:
        raise input_error(
            path, "chunks", f"a record for every chunk in chunks_done (none for {missing})"
        )


def _validate_object_files(files, path: Path) -> None:
    """object_files (absent in manifests written before it): object name -> file and sha256."""
    if not (
        isinstance(files, dict)
        and all(isinstance(r, dict) and isinstance(r.get("sha256"), str) for r in files.values())
    ):
        raise input_error(path, "object_files", '{"<object>": {"file": ..., "sha256": ...}}', files)


def _validate_failed(failed, path: Path) -> None:
    """chunks_failed (written by a run on a Dask cluster): chunk index -> the error of its last try."""
    if not (
        isinstance(failed, dict)
        and all(k.isdigit() and isinstance(v, str) for k, v in failed.items())
    ):
        raise input_error(path, "chunks_failed", '{"<chunk>": "<error>", ...}', failed)


def _new_manifest(study: Study, out_dir: Path) -> dict:
    study_file = Path(study.path).resolve()
    return {
        # Absolute, and relative to DIR (for a DIR moved with its study, or merged elsewhere),
        # so that `calibrate` finds it from any directory (study_file_of).
        "study_file": str(study_file),
        "study_file_from_dir": os.path.relpath(study_file, Path(out_dir).resolve()),
        "study_sha256": study.text_hash,
        "study_name": study.name,
        "experiment": study.experiment,
        "seed": study.seed,
        "objects": list(study.objects),
        "trials_per_object": study.trials,
        "chunk_size": study.chunk_size,
        "chunk_size_requested": study.chunk_size_requested,
        "n_chunks": study.n_chunks,
        "object_files": object_files(study.objects),
        "chunks_done": [],
        "chunks": {},
        "versions": versions(),
        "devices": [str(d) for d in jax.devices()],
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def open_run(study: Study, out_dir: Path) -> dict:
    """The run's manifest: new for a new directory, checked against the study for a resumed one."""
    ensure_dir(out_dir / CHUNK_DIR, "chunk directory")
    check_writable(out_dir / CHUNK_DIR)
    if not (out_dir / MANIFEST).exists() and not (out_dir / MANIFEST).is_symlink():
        return _new_manifest(study, out_dir)
    manifest = read_manifest(out_dir)
    if (manifest["study_name"], manifest["experiment"]) != (study.name, study.experiment):
        raise EvtjaxError(
            f"{out_dir}: holds another study ({manifest['study_name']!r}, a "
            f"{manifest['experiment']} study from {manifest['study_file']}), not "
            f"{study.name!r} of {study.path}; run into a new directory"
        )
    if manifest["study_sha256"] != study.text_hash:
        raise EvtjaxError(
            f"{out_dir}: was started from a different version of {study.path} "
            f"(sha256 {manifest['study_sha256'][:12]}…, the file now {study.text_hash[:12]}…); "
            "restore the file or run into a new directory"
        )
    for key, value in (
        ("n_chunks", study.n_chunks),
        ("chunk_size", study.chunk_size),
        ("seed", study.seed),
        ("experiment", study.experiment),
        ("objects", list(study.objects)),
    ):
        if manifest[key] != value:
            raise input_error(
                out_dir / MANIFEST, key, f"{value!r}, as in {study.path}", manifest[key]
            )
    _check_object_files(manifest, study, out_dir)
    manifest.setdefault("chunks", {})
    return manifest


def object_files(names) -> dict:
    """Each object's asset file and its sha256 (a user's own object may change under a run)."""
    from evtjax.objects import load_library

    library = load_library()
    return {
        n: {"file": str(library[n].source), "sha256": _sha256(library[n].source)} for n in names
    }


def _check_object_files(manifest: dict, study: Study, out_dir: Path) -> None:
    """A resumed run's objects are the files it started with (by sha256; a manifest written
    before object files were recorded has none to check)."""
    recorded = manifest.get("object_files")
    if recorded is None:
        return
    for name, now in object_files(study.objects).items():
        if recorded.get(name, {}).get("sha256") != now["sha256"]:
            raise EvtjaxError(
                f"{out_dir}: object {name!r} changed since the run started ({now['file']}, "
                f"sha256 now {now['sha256'][:12]}…, recorded "
                f"{str(recorded.get(name, {}).get('sha256'))[:12]}…); restore the object file "
                "or run into a new directory"
            )


def study_file_of(out_dir: Path, manifest: dict) -> Path:
    """The study file a run came from: its absolute path, else where it lies relative to DIR,
    else (a manifest written before either was recorded) the path as given, relative to the
    directory the run started in. The first that exists; the recorded path when none does."""
    recorded = Path(manifest["study_file"])
    candidates = [recorded] if recorded.is_absolute() else []
    if manifest.get("study_file_from_dir"):
        candidates.append(Path(out_dir) / manifest["study_file_from_dir"])
    if not recorded.is_absolute():
        candidates.append(recorded)
    return next((c for c in candidates if c.is_file()), recorded)


def write_suite_index(out_dir: Path, studies: list[Study]) -> None:
    """DIR/suite.json: the parts of a suite file in file order (their directories are DIR/<name>)."""
    out_dir = ensure_dir(out_dir)
    study_file = str(Path(studies[0].path).resolve())
    write_json(out_dir / SUITE, {"study_file": study_file, "parts": [s.name for s in studies]})


def read_suite_index(out_dir: Path) -> list[str]:
    """The part names of DIR/suite.json, each checked to be a plain name (a directory of DIR)."""
    path = Path(out_dir) / SUITE
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read ({_os_problem(err)})") from None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise EvtjaxError(f"{path}: not valid JSON") from None
    parts = data.get("parts") if isinstance(data, dict) else None
    if not (
        isinstance(parts, list)
        and parts
        and all(isinstance(p, str) and PART_NAME.fullmatch(p) for p in parts)
    ):
        raise input_error(path, "parts", "a list of part names", parts)
    return parts


# ---------------------------------------------------------------------------------------------
# Checking the files against the manifest


def _chunk_problem(path: Path, record: dict | None, manifest: dict, chunk: int):
    """None when the chunk file is the one the manifest records and says so of itself; else
    (kind, what is wrong) with kind "damaged" (missing, truncated, altered: ours to recompute),
    "foreign" (a readable chunk of another study, of another chunk index, or with other rows
    than the manifest lists: someone else's data, or a hand-edited manifest) or "blocked" (a
    directory or other non-file where the chunk should be)."""
    study_hash = manifest["study_sha256"]
    if record is None:
        return "damaged", f"no checksum in {MANIFEST} (written by an older evtjax)"
    if not path.exists() and not path.is_symlink():
        return "damaged", "missing"
    if path.is_symlink() and not path.exists():
        return "damaged", "a dangling symlink"
    if not path.is_file():
        return "blocked", "is a directory" if path.is_dir() else "not a regular file"
    try:
        same = _sha256(path) == record["sha256"]
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read ({_os_problem(err)})") from None
    owner = _chunk_owner(path)
    if not same:
        if owner is None:
            return "damaged", f"does not match its sha256 in {MANIFEST} (truncated or altered)"
        if owner != (study_hash, chunk):
            return "foreign", _foreign_text(owner, study_hash, chunk)
        return "damaged", f"does not match its sha256 in {MANIFEST} (altered)"
    # The checksum is the manifest's: what the file says of itself must agree too, or the
    # manifest was edited to pass someone else's file.
    if owner is None:
        return "foreign", "not a Parquet file evtjax can read, though its sha256 is the manifest's"
    if owner[0] is not None and owner != (study_hash, chunk):
        return "foreign", _foreign_text(owner, study_hash, chunk)
    wrong = _rows_problem(path, manifest, chunk, record["rows"])
    return None if wrong is None else ("foreign", wrong)


def chunk_rows(manifest: dict, chunk: int) -> tuple[str, np.ndarray]:
    """The object and trial indices (n,) that chunk `chunk` of the manifest's study holds
    (schema.Study.chunk_object and chunk_trials, from the manifest's own fields)."""
    per_object = math.ceil(manifest["trials_per_object"] / manifest["chunk_size"])
    start = (chunk % per_object) * manifest["chunk_size"]
    stop = min(start + manifest["chunk_size"], manifest["trials_per_object"])
    return manifest["objects"][chunk // per_object], np.arange(start, stop)


def _rows_problem(path: Path, manifest: dict, chunk: int, recorded_rows: int) -> str | None:
    """What is wrong with a chunk file's rows, None when they are exactly its chunk's: the row
    count the manifest records, every row's chunk id, object and trial, each trial once."""
    try:
        table = pq.read_table(path, columns=["chunk", "object", "trial"])
    except (pa.ArrowException, OSError, KeyError):
        return "has no chunk, object and trial columns (not a chunk of any study)"
    name, trials = chunk_rows(manifest, chunk)
    if table.num_rows != recorded_rows:
        return f"has {table.num_rows} rows, its record in {MANIFEST} {recorded_rows}"
    ids = table.column("chunk").to_numpy(zero_copy_only=False)
    if not np.all(ids == chunk):
        return f"holds rows of chunk(s) {_listed(np.setdiff1d(ids, [chunk]))}"
    objects = table.column("object").to_numpy(zero_copy_only=False)
    if not np.all(objects == name):
        return (
            f"holds rows of {_listed(np.setdiff1d(objects, [name]))} (chunk {chunk} is of {name})"
        )
    got = table.column("trial").to_numpy(zero_copy_only=False)
    values, counts = np.unique(got, return_counts=True)
    problems = [
        f"trials {_listed(found)} {what}"
        for found, what in (
            (values[counts > 1], "more than once"),
            (np.setdiff1d(trials, got), "missing"),
            (np.setdiff1d(got, trials), "not of this chunk"),
        )
        if found.size
    ]
    if problems:
        return (
            f"has {', '.join(problems)} (chunk {chunk}: trials {trials[0]}..{trials[-1]} of {name})"
        )
    return None


def _listed(values: np.ndarray, most: int = 6) -> str:
    values = np.asarray(values).tolist()
    head = ", ".join(map(str, values[:most]))
    return head if len(values) <= most else f"{head}, ... ({len(values)} in all)"


def _chunk_owner(path: Path) -> tuple[str | None, int | None] | None:
    """(study sha256, chunk index) from a chunk file's footer, (None, None) for a parquet file
    without them, None for a file that is not readable parquet."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (pa.ArrowException, OSError):
        return None
    study = meta.get(META_STUDY)
    chunk = meta.get(META_CHUNK)
    return (
        study.decode() if study is not None else None,
        int(chunk) if chunk is not None and chunk.isdigit() else None,
    )


def _foreign_text(owner: tuple, study_hash: str, chunk: int) -> str:
    if owner[0] is None:
        return "not written by this version of evtjax (no study sha256 in its metadata)"
    if owner[0] != study_hash:
        return f"a chunk of another study (sha256 {owner[0][:12]}…, this study {study_hash[:12]}…)"
    return f"chunk {owner[1]} of this study under the name of chunk {chunk}"


def check_chunks(out_dir: Path, manifest: dict, repair: bool, delete: bool = True) -> list[str]:
    """Checks every chunk the manifest lists. repair (run): a damaged chunk's file is removed and
    the chunk dropped from the manifest, to be recomputed; else (report, merge) any problem is
    refused. A foreign chunk is always refused: it is someone else's data, not ours to
    overwrite. Returns what was dropped."""
    dropped = []
    records = manifest.get("chunks", {})
    for chunk in list(manifest["chunks_done"]):
        path = chunk_file(out_dir, chunk)
        problem = _chunk_problem(path, records.get(str(chunk)), manifest, chunk)
        if problem is None:
            continue
        kind, text = problem
        if kind == "foreign":
            raise EvtjaxError(
                f"{path}: {text}, listed as chunk {chunk} in {out_dir / MANIFEST}; move it away "
                "(the next run recomputes it) or run into a new directory"
            )
        if kind == "blocked":
            raise EvtjaxError(
                f"{path}: {text}, where chunk {chunk} (listed in {out_dir / MANIFEST}) should be; "
                "move it away (the next run recomputes the chunk)"
            )
        if not repair:
            raise EvtjaxError(
                f"{path}: {text}; `evtjax run` on the study with --out {out_dir} recomputes it"
            )
        # Ours (the manifest lists it) and worthless: removed, so that whenever this run ends,
        # the next one finds a chunk that is missing, never one it cannot tell from a stranger's.
        if delete and (path.is_file() or path.is_symlink()):
            try:
                path.unlink()
            except OSError as err:
                raise EvtjaxError(f"{path}: cannot remove ({_os_problem(err)})") from None
        manifest["chunks_done"].remove(chunk)
        records.pop(str(chunk), None)
        dropped.append(f"{path.name} ({text})")
    return dropped


def check_unlisted(out_dir: Path, manifest: dict) -> None:
    """Chunk files the manifest does not list: left by a run killed between writing a chunk and
    the manifest (ours: recomputed and overwritten), or by another study, e.g. after manifest.json
    was deleted (refused, never mixed in). Stale temporary files are removed: this process holds
    the lock, so no one else is writing them."""
    chunk_dir = out_dir / CHUNK_DIR
    for path in sorted(chunk_dir.iterdir()):
        if path.name.startswith(".") and ".tmp-" in path.name:
            path.unlink(missing_ok=True)
            continue
        match = CHUNK_NAME.fullmatch(path.name)
        if match is None or int(match[1]) in manifest["chunks_done"]:
            continue
        chunk = int(match[1])
        owner = _chunk_owner(path) if path.is_file() else None
        if owner == (manifest["study_sha256"], chunk) and chunk < manifest["n_chunks"]:
            continue
        what = (
            "unreadable" if owner is None else _foreign_text(owner, manifest["study_sha256"], chunk)
        )
        raise EvtjaxError(
            f"{path}: not listed in {out_dir / MANIFEST} and not provably this study's ({what}); "
            "move it away or run into a new directory"
        )


def _results_current(out_dir: Path, manifest: dict) -> bool:
    record = manifest.get("results")
    path = out_dir / RESULTS
    if not manifest["chunks_done"]:
        return record is None and not path.exists()
    if record is None or record["chunks"] != manifest["chunks_done"] or not path.is_file():
        return False
    try:
        if _sha256(path) != record["sha256"]:
            return False
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read ({_os_problem(err)})") from None
    return _results_hold_chunks(path, manifest)


def _results_hold_chunks(path: Path, manifest: dict) -> bool:
    """results.parquet says it is this study's and holds exactly the listed chunks' rows, in
    chunk order (a checksum edited into the manifest must not pass another study's table)."""
    try:
        meta = pq.read_schema(path).metadata or {}
        table = pq.read_table(path, columns=["chunk", "trial"])
    except (pa.ArrowException, OSError, KeyError):
        return False
    if meta.get(META_STUDY, b"").decode(errors="replace") != manifest["study_sha256"]:
        return False
    done = manifest["chunks_done"]
    trials = [chunk_rows(manifest, c)[1] for c in done]
    rows = sum(manifest["chunks"][str(c)]["rows"] for c in done)
    if table.num_rows != rows or rows != sum(len(t) for t in trials):
        return False
    chunks = np.repeat(done, [len(t) for t in trials])
    return bool(
        np.array_equal(table.column("chunk").to_numpy(zero_copy_only=False), chunks)
        and np.array_equal(
            table.column("trial").to_numpy(zero_copy_only=False), np.concatenate(trials)
        )
    )


def finish_results(out_dir: Path, manifest: dict) -> None:
    """Rebuilds results.parquet when it is not the one the manifest records for its chunks, then
    records it. Kill-safe in either order: a new file with an old record is stale, and rebuilt."""
    if _results_current(out_dir, manifest):
        return
    record = _write_results(out_dir, manifest)
    if record is None:
        manifest.pop("results", None)
    else:
        manifest["results"] = record
    manifest["updated"] = datetime.now(UTC).isoformat(timespec="seconds")
    write_json(out_dir / MANIFEST, manifest)


def verify_store(out_dir: str | Path, results: bool = True) -> dict:
    """The manifest of a results directory, after checking every chunk it lists (any problem is
    refused, naming the file) and that results.parquet is the one built from them (a stale one
    is rebuilt, under the directory's lock). For `report` and `merge` (whose sources are
    only read: `results=False` leaves their results.parquet alone)."""
    out_dir = Path(out_dir)
    manifest = read_manifest(out_dir)
    chunk_dir = out_dir / CHUNK_DIR
    if manifest["chunks_done"] and not chunk_dir.is_dir():
        what = "is a file" if chunk_dir.exists() else "is missing"
        raise EvtjaxError(f"{chunk_dir}: {what}, expected the directory of the chunk files")
    if "chunks" not in manifest and manifest["chunks_done"]:
        raise EvtjaxError(
            f"{out_dir / MANIFEST}: has no chunk checksums (written by an older evtjax); "
            f"`evtjax run` on the study with --out {out_dir} checks and repairs it"
        )
    manifest.setdefault("chunks", {})
    check_chunks(out_dir, manifest, repair=False)
    if results and not _results_current(out_dir, manifest):
        with locked(out_dir, create=False):
            manifest = read_manifest(out_dir)  # as it is now that no one else writes
            manifest.setdefault("chunks", {})
            check_chunks(out_dir, manifest, repair=False)
            finish_results(out_dir, manifest)
    return manifest


def rebuild_results(out_dir: Path) -> int:
    """results.parquet from the manifest's checked chunks, in chunk order. Returns the row count."""
    out_dir = Path(out_dir)
    with locked(out_dir, create=False):
        manifest = verify_store(out_dir)
    return sum(manifest["chunks"][str(c)]["rows"] for c in manifest["chunks_done"])


def check_run_dir(study: Study, out_dir: str | Path) -> None:
    """Refuses, before any work or output, a directory `run_study` would refuse: not writable,
    a manifest of the wrong content or of another study, chunk files that are not this study's."""
    with locked(out_dir) as out_dir:
        manifest = open_run(study, out_dir)
        check_chunks(out_dir, copy.deepcopy(manifest), repair=True, delete=False)
        check_unlisted(out_dir, manifest)
        results = out_dir / RESULTS
        if results.exists() and not results.is_file():
            raise EvtjaxError(f"{results}: not a regular file, expected the results table")


def is_complete(manifest: dict) -> bool:
    return len(manifest["chunks_done"]) == manifest["n_chunks"]


def merge_runs(dirs: list[Path], out_dir: Path) -> dict:
    """Chunks of the same study run in several directories (e.g. on other machines, with
    --chunks) gathered into out_dir (which may be one of them).

    Every source is checked against its manifest before anything is written; each copied chunk
    is checked against its checksum again before it is recorded. Holds out_dir's lock."""
    manifests = [(Path(d), verify_store(Path(d), results=False)) for d in dirs]
    first_dir, first = manifests[0]
    for d, m in manifests[1:]:
        for key in ("study_sha256", "seed", "n_chunks", "chunk_size"):
            if m.get(key) != first.get(key):
                raise EvtjaxError(
                    f"{d}: {MANIFEST}: {key} differs from {first_dir} ({m.get(key)!r} vs {first.get(key)!r})"
                )
    with locked(out_dir) as out_dir:
        ensure_dir(out_dir / CHUNK_DIR, "chunk directory")
        check_writable(out_dir / CHUNK_DIR)
        if (out_dir / MANIFEST).exists():
            merged = verify_store(out_dir)
            if merged["study_sha256"] != first["study_sha256"]:
                raise EvtjaxError(f"{out_dir}: holds another study; merge into a new directory")
        else:
            merged = {k: v for k, v in first.items() if k != "results"}
            merged |= {"chunks_done": [], "chunks": {}}
            check_unlisted(out_dir, merged)
        for d, m in manifests:
            for chunk in m["chunks_done"]:
                if chunk in merged["chunks_done"]:
                    continue
                record = m["chunks"][str(chunk)]
                source, target = chunk_file(d, chunk), chunk_file(out_dir, chunk)
                if source.resolve() != target.resolve():
                    tmp = _tmp_name(target)
                    try:
                        shutil.copyfile(source, tmp)
                        if _sha256(tmp) != record["sha256"]:
                            raise EvtjaxError(f"{source}: changed while it was copied; merge again")
                        os.replace(tmp, target)
                    except OSError as err:
                        raise EvtjaxError(f"{target}: cannot write ({_os_problem(err)})") from None
                    finally:
                        tmp.unlink(missing_ok=True)
                merged["chunks"][str(chunk)] = record
                merged["chunks_done"] = sorted(set(merged["chunks_done"]) | {chunk})
        merged["merged_from"] = [str(d) for d, _ in manifests]
        merged["updated"] = datetime.now(UTC).isoformat(timespec="seconds")
        write_json(out_dir / MANIFEST, merged)
        finish_results(out_dir, merged)
    return merged
