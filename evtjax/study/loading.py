"""Studies from TOML: a file (one study, or a suite of parts) → validated `Study` objects, each
field checked against its experiment's declaration (evtjax.schema)."""

from __future__ import annotations

import hashlib
import math
import tomllib
from pathlib import Path
from typing import Any

from evtjax.errors import EvtjaxError, input_error
from evtjax.experiments.registry import EXPERIMENTS
from evtjax.objects import load_library, user_objects_dir
from evtjax.schema import REPORT_FIELDS, Field, Study
from evtjax.study.store import PART_NAME
from evtjax.user_files import MAX_DEPTH, check_depth, read_bytes

MAX_STUDY_BYTES = 1 << 20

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
    text = read_bytes(path, "study file", MAX_STUDY_BYTES)
    try:
        # utf-8-sig: editors on Windows start files with a byte-order mark, which TOML forbids.
        raw = tomllib.loads(text.decode("utf-8-sig"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise EvtjaxError(f"{path}: not valid TOML: {err}") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise EvtjaxError(f"{path}: nested deeper than {MAX_DEPTH} levels") from None
    check_depth(raw, path, "study file")
    text_hash = hashlib.sha256(text).hexdigest()
    if "parts" not in raw:
        return [_parse_study(raw, path, text_hash, "")]
    parts = raw["parts"]
    if not isinstance(parts, list) or not parts or not all(isinstance(p, dict) for p in parts):
        raise input_error(path, "parts", "an array of tables [[parts]]")
    inherited = ("objects", "trials", "chunk_size", "seed", "report")
    for key in raw:
        if key not in ("name", "description", "parts", *inherited):
            raise input_error(
                path, key, f"one of the keys name, description, parts, {', '.join(inherited)}"
            )
    studies = []
    for i, part in enumerate(parts):
        table = {k: raw[k] for k in inherited if k in raw} | part
        study = _parse_study(table, path, text_hash, f"parts[{i}].")
        # A part's name is the directory DIR/<name>: nothing that leaves DIR or lands in it.
        if not PART_NAME.fullmatch(study.name):
            raise input_error(
                path,
                f"parts[{i}].name",
                "a plain name (letters, digits, _ and -, at most 64; it names the directory DIR/<name>)",
                study.name,
            )
        studies.append(study)
    names = [s.name.casefold() for s in studies]
    if len(set(names)) != len(names):
        raise input_error(path, "parts", "parts with different names", [s.name for s in studies])
    return studies


def _parse_study(raw: dict, path: Path, text_hash: str, prefix: str) -> Study:
    top = {}
    for key, field in TOP_LEVEL.items():
        if key not in raw:
            if field.default is None:
                raise input_error(path, prefix + key, f"a value ({field.help})")
            top[key] = field.default
    sections = {k: v for k, v in raw.items() if isinstance(v, dict) and k not in TOP_LEVEL}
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
    library = load_library()
    objects = _objects(top["objects"], path, prefix, library)

    fields = {**experiment.fields, **REPORT_FIELDS}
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
        # A chunk larger than the trials would only be padding (and memory).
        chunk_size=min(top["chunk_size"], top["trials"]),
        seed=top["seed"],
        values=values,
        part=prefix != "",
        chunk_size_requested=top["chunk_size"],
    )
    experiment.validate(study, library)
    return study


def _objects(objects, path: Path, prefix: str, library: dict) -> list[str]:
    """A study's `objects` (a name or a list of names), each once and each in the library."""
    if isinstance(objects, str):
        objects = [objects]
    if not (isinstance(objects, list) and objects and all(isinstance(o, str) for o in objects)):
        raise input_error(path, prefix + "objects", "a non-empty list of object names", objects)
    for i, name in enumerate(objects):
        if name not in library:
            # A study names its objects (the manifest records each one's file and sha256); an
            # object of one's own joins them once, by `evtjax objects add` or its asset file.
            hint = ""
            if name.endswith(".toml") or "/" in name:
                hint = (
                    f" (a study takes objects by name: add this one once with `evtjax objects "
                    f"add NAME`, or put its asset file in {user_objects_dir()}, and name it)"
                )
            raise input_error(
                path,
                f"{prefix}objects[{i}]",
                f"an object of the library ({', '.join(library)}){hint}",
                name,
            )
    if len(set(objects)) != len(objects):
        raise input_error(path, prefix + "objects", "each object once", objects)
    return objects


def _parse_value(field: Field, value, path: Path, name: str):
    if value is None and field.default is None:  # an optional field left out (TOML has no null)
        return None

    def number(v, where=name):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise input_error(path, where, "a number", v)
        if isinstance(v, int) and abs(v) > 1e300 or isinstance(v, float) and not math.isfinite(v):
            raise input_error(path, where, "a finite number", v)  # TOML ints are unbounded
        if not field.contains(v):
            raise input_error(path, where, f"a number in {field.range_text}", v)
        return float(v)

    if field.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise input_error(path, name, "an integer", value)
        if not field.contains(value):
            raise input_error(path, name, f"an integer in {field.range_text}", value)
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
    if field.kind == "path":
        if not isinstance(value, str) or not value.strip():
            raise input_error(path, name, "a file path (relative to the study file)", value)
        return str((path.parent / value).resolve())
    raise AssertionError(f"unknown field kind {field.kind}")
