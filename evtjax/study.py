"""Studies: a TOML file → validated study → chunks of trials → results.parquet + manifest.json.

A study names an experiment (evtjax.experiments), the objects, the parameter distributions and
the trial count. Trials run in chunks of a fixed size per object (the last chunk of an object is
padded, so every chunk has the same static shapes and compiles once). Each chunk's randomness is
`fold_in(key(seed), chunk_index)`, so any chunk can run alone, in any order, on any machine, and
give the same rows. Finished chunks are written atomically under DIR/chunks/; results.parquet is
rebuilt from them (in chunk order) after each chunk, and the manifest records which are done.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import sys
import time
import tomllib
import zlib
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import jax
import numpy as np

from evtjax.errors import EvtjaxError, input_error

MANIFEST = "manifest.json"
RESULTS = "results.parquet"
CHUNK_DIR = "chunks"
DEPENDENCIES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "shapely", "optax", "pyarrow")


# ---------------------------------------------------------------------------------------------
# Fields a study file may set


@dataclasses.dataclass(frozen=True)
class Field:
    """One settable key of a study file.

    kind: "dist" (a number, {uniform = [lo, hi]} or {grid = [v, ...]}, drawn per trial),
    "number", "int", "choice" (one of `choices`), "choices" (a list of them), "bool".
    lo/hi bound every number the field can take (inclusive).
    """

    kind: str
    default: Any
    help: str
    lo: float = -math.inf
    hi: float = math.inf
    choices: tuple = ()


@dataclasses.dataclass(frozen=True)
class Study:
    """A validated study. `values` maps "section.key" to the parsed value of every field (defaults
    filled in); distributions are ("const", v), ("uniform", lo, hi) or ("grid", (v, ...))."""

    path: Path
    text_hash: str
    name: str
    experiment: str
    objects: tuple[str, ...]
    trials: int
    chunk_size: int
    seed: int
    values: Mapping[str, Any]
    part: bool = False  # one part of a suite file: it runs into DIR/<name>/

    @property
    def chunks_per_object(self) -> int:
        return math.ceil(self.trials / self.chunk_size)

    @property
    def n_chunks(self) -> int:
        return self.chunks_per_object * len(self.objects)

    def chunk_object(self, chunk: int) -> str:
        return self.objects[chunk // self.chunks_per_object]

    def chunk_trials(self, chunk: int) -> np.ndarray:
        """Indices, within the chunk's object, of the chunk's real (not padding) trials."""
        start = (chunk % self.chunks_per_object) * self.chunk_size
        return np.arange(start, min(start + self.chunk_size, self.trials))

    def grid_params(self) -> list[str]:
        return [k for k, v in self.values.items() if isinstance(v, tuple) and v[0] == "grid"]


TOP_LEVEL = {
    "name": Field("str", None, "study name"),
    "description": Field("str", "", "what the study measures"),
    "experiment": Field("str", None, "which experiment (see evtjax.experiments)"),
    "objects": Field("objects", None, "object names from the library"),
    "trials": Field("int", None, "trials per object", lo=1, hi=10_000_000),
    "chunk_size": Field("int", 256, "trials per chunk", lo=1, hi=1_000_000),
    "seed": Field("int", 0, "the study's one PRNG seed", lo=0, hi=2**31 - 1),
}


def load_studies(path: str | Path) -> list[Study]:
    """Reads and validates a whole study file before any work starts; raises EvtjaxError naming
    the file and the field.

    A file is one study, or a suite: top-level `name`/`description`, defaults for the parts
    (objects, trials, chunk_size, seed) and `[[parts]]`, each a study table of its own that
    runs into DIR/<part name>/.
    """
    path = Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise EvtjaxError(f"{path}: no such study file") from None
    try:
        raw = tomllib.loads(text.decode())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise EvtjaxError(f"{path}: not valid TOML: {err}") from None
    text_hash = hashlib.sha256(text).hexdigest()
    if "parts" not in raw:
        return [_parse_study(raw, path, text_hash, "")]
    parts = raw["parts"]
    if not isinstance(parts, list) or not parts or not all(isinstance(p, dict) for p in parts):
        raise input_error(path, "parts", "an array of tables [[parts]]")
    inherited = ("objects", "trials", "chunk_size", "seed")
    for key in raw:
        if key not in ("name", "description", "parts", *inherited):
            raise input_error(
                path, key, f"one of the keys name, description, parts, {', '.join(inherited)}"
            )
    studies = []
    for i, part in enumerate(parts):
        table = {k: raw[k] for k in inherited if k in raw} | part
        studies.append(_parse_study(table, path, text_hash, f"parts[{i}]."))
    names = [s.name for s in studies]
    if len(set(names)) != len(names):
        raise input_error(path, "parts", "parts with different names", names)
    return studies


def load_study(path: str | Path) -> Study:
    """The one study of a file that is not a suite."""
    studies = load_studies(path)
    if len(studies) != 1:
        raise EvtjaxError(f"{path}: holds {len(studies)} parts; run it with `evtjax run`")
    return studies[0]


def _parse_study(raw: dict, path: Path, text_hash: str, prefix: str) -> Study:
    from evtjax.experiments import EXPERIMENTS
    from evtjax.objects import load_library

    top = {}
    for key, field in TOP_LEVEL.items():
        if key not in raw:
            if field.default is None:
                raise input_error(path, prefix + key, f"a value ({field.help})")
            top[key] = field.default
    sections = {k: v for k, v in raw.items() if isinstance(v, dict)}
    for key, value in raw.items():
        if key in sections:
            continue
        if key not in TOP_LEVEL:
            raise input_error(
                path, prefix + key, f"one of the keys {', '.join(TOP_LEVEL)} or a [section]"
            )
        top[key] = value

    for key in ("name", "experiment", "description"):
        if not isinstance(top[key], str):
            raise input_error(path, prefix + key, "a string", top[key])
    experiment = EXPERIMENTS.get(top["experiment"])
    if experiment is None:
        raise input_error(
            path, prefix + "experiment", f"one of {', '.join(EXPERIMENTS)}", top["experiment"]
        )
    for key in ("trials", "chunk_size", "seed"):
        top[key] = _parse_value(TOP_LEVEL[key], top[key], path, prefix + key)
    objects = top["objects"]
    if isinstance(objects, str):
        objects = [objects]
    if not (isinstance(objects, list) and objects and all(isinstance(o, str) for o in objects)):
        raise input_error(path, prefix + "objects", "a non-empty list of object names", objects)
    library = load_library()
    for i, name in enumerate(objects):
        if name not in library:
            raise input_error(
                path,
                f"{prefix}objects[{i}]",
                f"an object of the library ({', '.join(library)})",
                name,
            )
    if len(set(objects)) != len(objects):
        raise input_error(path, prefix + "objects", "each object once", objects)

    fields = experiment.fields
    known_sections = {name.split(".")[0] for name in fields}
    values: dict[str, Any] = {}
    for section, table in sections.items():
        if section not in known_sections:
            raise input_error(
                path,
                prefix + section,
                f"a section the experiment {top['experiment']!r} takes ({', '.join(sorted(known_sections))})",
            )
        for key, value in table.items():
            name = f"{section}.{key}"
            if name not in fields:
                allowed = sorted(n.split(".", 1)[1] for n in fields if n.startswith(section + "."))
                raise input_error(path, prefix + name, f"one of the keys {', '.join(allowed)}")
            values[name] = _parse_value(fields[name], value, path, prefix + name)
    for name, field in fields.items():
        if name not in values:
            values[name] = _parse_value(field, field.default, path, prefix + name)
    study = Study(
        path=path,
        text_hash=text_hash,
        name=top["name"],
        experiment=top["experiment"],
        objects=tuple(objects),
        trials=top["trials"],
        chunk_size=top["chunk_size"],
        seed=top["seed"],
        values=values,
        part=prefix != "",
    )
    experiment.validate(study, library)
    return study


def _parse_value(field: Field, value, path: Path, name: str):
    def number(v, where=name):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise input_error(path, where, "a number", v)
        if not field.lo <= v <= field.hi:
            raise input_error(path, where, f"a number in [{field.lo:g}, {field.hi:g}]", v)
        return float(v)

    if field.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise input_error(path, name, "an integer", value)
        if not field.lo <= value <= field.hi:
            raise input_error(path, name, f"an integer in [{field.lo:g}, {field.hi:g}]", value)
        return value
    if field.kind == "number":
        return number(value)
    if field.kind == "bool":
        if not isinstance(value, bool):
            raise input_error(path, name, "true or false", value)
        return value
    if field.kind == "choice":
        if value not in field.choices:
            raise input_error(path, name, f"one of {', '.join(map(str, field.choices))}", value)
        return value
    if field.kind == "choices":
        values = value if isinstance(value, list) else [value]
        if not values or any(v not in field.choices for v in values):
            raise input_error(path, name, f"a list of {', '.join(map(str, field.choices))}", value)
        return tuple(values)
    if field.kind == "dist":
        if not isinstance(value, dict):
            return ("const", number(value))
        if len(value) != 1 or next(iter(value)) not in ("uniform", "grid"):
            raise input_error(
                path, name, "a number, {uniform = [lo, hi]} or {grid = [v, ...]}", value
            )
        ((form, args),) = value.items()
        if not isinstance(args, list) or not args:
            raise input_error(path, f"{name}.{form}", "a non-empty list of numbers", args)
        numbers = tuple(number(a, f"{name}.{form}") for a in args)
        if form == "uniform":
            if len(numbers) != 2:
                raise input_error(path, f"{name}.uniform", "[lo, hi]", args)
            if numbers[0] > numbers[1]:
                raise input_error(path, f"{name}.uniform", "lo <= hi", args)
            return ("uniform", *numbers)
        return ("grid", numbers)
    raise AssertionError(f"unknown field kind {field.kind}")


# ---------------------------------------------------------------------------------------------
# Sampling


def param_key(chunk_key: jax.Array, name: str) -> jax.Array:
    """A key of its own for every drawn quantity, stable across runs and Python versions."""
    return jax.random.fold_in(chunk_key, zlib.crc32(name.encode()))


def chunk_key(study: Study, chunk: int) -> jax.Array:
    return jax.random.fold_in(jax.random.key(study.seed), chunk)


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
        column = name.replace(".", "_")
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
# Files


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _write_json(path: Path, payload: dict) -> None:
    _atomic_write_bytes(path, (json.dumps(payload, indent=2, sort_keys=True) + "\n").encode())


def _write_table(path: Path, columns: Mapping[str, np.ndarray]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(pa.table({k: np.asarray(v) for k, v in columns.items()}), tmp)
    os.replace(tmp, path)


def read_results(out_dir: Path) -> dict[str, np.ndarray]:
    """results.parquet as columns of numpy arrays."""
    import pyarrow.parquet as pq

    path = Path(out_dir) / RESULTS
    if not path.exists():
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


def read_manifest(out_dir: Path) -> dict:
    path = out_dir / MANIFEST
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise EvtjaxError(f"{out_dir}: not a study directory (no {MANIFEST})") from None
    except json.JSONDecodeError as err:
        raise EvtjaxError(f"{path}: not valid JSON: {err}") from None


def _new_manifest(study: Study) -> dict:
    return {
        "study_file": str(study.path),
        "study_sha256": study.text_hash,
        "study_name": study.name,
        "experiment": study.experiment,
        "seed": study.seed,
        "objects": list(study.objects),
        "trials_per_object": study.trials,
        "chunk_size": study.chunk_size,
        "n_chunks": study.n_chunks,
        "chunks_done": [],
        "versions": versions(),
        "devices": [str(d) for d in jax.devices()],
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def _open_run(study: Study, out_dir: Path) -> dict:
    """The run's manifest: new for a new directory, checked against the study for a resumed one."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / CHUNK_DIR).mkdir(exist_ok=True)
    if not (out_dir / MANIFEST).exists():
        manifest = _new_manifest(study)
        _write_json(out_dir / MANIFEST, manifest)
        return manifest
    manifest = read_manifest(out_dir)
    if manifest.get("study_sha256") != study.text_hash:
        raise EvtjaxError(
            f"{out_dir}: was started from a different version of {study.path} "
            f"(sha256 {str(manifest.get('study_sha256'))[:12]}…, the file now {study.text_hash[:12]}…); "
            "restore the file or run into a new directory"
        )
    return manifest


SUITE = "suite.json"


def write_suite_index(out_dir: Path, studies: list[Study]) -> None:
    """DIR/suite.json: the parts of a suite file in file order (their directories are DIR/<name>)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_json(
        out_dir / SUITE, {"study_file": str(studies[0].path), "parts": [s.name for s in studies]}
    )


def rebuild_results(out_dir: Path) -> int:
    """results.parquet from every finished chunk file, in chunk order. Returns the row count."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((out_dir / CHUNK_DIR).glob("chunk-*.parquet"))
    if not files:
        return 0
    table = pa.concat_tables([pq.read_table(f) for f in files])
    tmp = out_dir / f".{RESULTS}.tmp-{os.getpid()}"
    pq.write_table(table, tmp)
    os.replace(tmp, out_dir / RESULTS)
    return table.num_rows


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
            source, "chunks", "A:B, a half-open range of chunk indices", text
        ) from None
    if not 0 <= start <= stop <= n_chunks:
        raise input_error(
            source, "chunks", f"0 <= A <= B <= {n_chunks} (the study has {n_chunks} chunks)", text
        )
    return range(start, stop)


class Progress:
    """One stderr line: chunks, trials, trials per second and ETA."""

    def __init__(self, total_trials: int, enabled: bool = True):
        self.total, self.done, self.start = total_trials, 0, time.perf_counter()
        self.enabled = enabled

    def update(self, trials: int, label: str) -> None:
        self.done += trials
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        speed = self.done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / speed if speed > 0 else math.inf
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        bar = "#" * filled + "-" * (width - filled)
        eta_text = f"{eta:5.0f}s" if math.isfinite(eta) else "    ?"
        print(
            f"\r[{bar}] {self.done}/{self.total} trials  {speed:7.1f}/s  ETA {eta_text}  {label:<28}",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


def run_study(
    study: Study,
    out_dir: str | Path,
    chunks: range | None = None,
    progress: bool = True,
    stop_after: int | None = None,
    on_chunk: Callable[[int], None] | None = None,
) -> dict:
    """Runs the study's chunks that are not done yet (all, or those in `chunks`) into out_dir.

    An interrupt loses at most the chunk in flight: every finished chunk is on disk and in the
    manifest. `stop_after` ends the run after that many new chunks (tests use it to interrupt).
    Returns the manifest.
    """
    from evtjax.experiments import EXPERIMENTS
    from evtjax.objects import load_library

    out_dir = Path(out_dir)
    manifest = _open_run(study, out_dir)
    experiment = EXPERIMENTS[study.experiment]
    library = load_library()
    selected = chunks if chunks is not None else range(study.n_chunks)
    done = set(manifest["chunks_done"])
    todo = [c for c in selected if c not in done]
    bar = Progress(sum(len(study.chunk_trials(c)) for c in todo), enabled=progress)
    try:
        for count, chunk in enumerate(todo):
            if stop_after is not None and count >= stop_after:
                break
            spec = library[study.chunk_object(chunk)]
            params = sample_params(study, chunk)
            key = param_key(chunk_key(study, chunk), "experiment")
            local = (chunk % study.chunks_per_object) * study.chunk_size + np.arange(
                study.chunk_size
            )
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
                    raise AssertionError(
                        f"{study.experiment}: column {name} has {column.shape[0]} rows"
                    )
                columns[name] = column[:keep]
            _write_table(chunk_file(out_dir, chunk), columns)
            manifest["chunks_done"] = sorted(set(manifest["chunks_done"]) | {chunk})
            manifest["updated"] = datetime.now(UTC).isoformat(timespec="seconds")
            _write_json(out_dir / MANIFEST, manifest)
            rebuild_results(out_dir)
            bar.update(keep, f"chunk {chunk + 1}/{study.n_chunks} {spec.name}")
            if on_chunk is not None:
                on_chunk(chunk)
    finally:
        bar.close()
    return manifest


def is_complete(manifest: dict) -> bool:
    return len(manifest["chunks_done"]) == manifest["n_chunks"]


def merge_runs(dirs: list[Path], out_dir: Path) -> dict:
    """Chunks of the same study run in several directories (e.g. on other machines, with
    --chunks) gathered into out_dir (which may be one of them)."""
    import shutil

    manifests = [(Path(d), read_manifest(Path(d))) for d in dirs]
    first_dir, first = manifests[0]
    for d, m in manifests[1:]:
        for key in ("study_sha256", "seed", "n_chunks", "chunk_size"):
            if m.get(key) != first.get(key):
                raise EvtjaxError(
                    f"{d}: {MANIFEST}: {key} differs from {first_dir} ({m.get(key)!r} vs {first.get(key)!r})"
                )
    out_dir = Path(out_dir)
    (out_dir / CHUNK_DIR).mkdir(parents=True, exist_ok=True)
    if (out_dir / MANIFEST).exists():
        merged = read_manifest(out_dir)
        if merged.get("study_sha256") != first["study_sha256"]:
            raise EvtjaxError(f"{out_dir}: holds another study; merge into a new directory")
    else:
        merged = dict(first, chunks_done=[])
    done = set(merged["chunks_done"])
    for d, m in manifests:
        for chunk in m["chunks_done"]:
            source = chunk_file(d, chunk)
            target = chunk_file(out_dir, chunk)
            if chunk not in done and source.resolve() != target.resolve():
                tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
                shutil.copyfile(source, tmp)
                os.replace(tmp, target)
            done.add(chunk)
    merged["chunks_done"] = sorted(done)
    merged["merged_from"] = [str(d) for d, _ in manifests]
    _write_json(out_dir / MANIFEST, merged)
    rebuild_results(out_dir)
    return merged
