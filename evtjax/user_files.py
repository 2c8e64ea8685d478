"""Reading the files a user hands over (study TOML, calibration, region and replay JSON): a
regular file only (a FIFO or device would block the read forever), at most a given size, and
for JSON at most a given nesting depth; EvtjaxError naming the file otherwise. No JAX here:
the command line checks its files with it before anything heavy is imported."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

from evtjax.errors import EvtjaxError

MAX_BYTES = 64 << 20  # what any of the files this project writes stays far below
MAX_DEPTH = 32  # nesting of arrays and objects (the deepest file written has 4)


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def regular_file(path: str | Path, what: str = "file") -> Path:
    """`path` if it names a regular file (after symlinks), checked without opening it."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise EvtjaxError(f"{path}: no such {what}") from None
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read the {what} ({err.strerror or err})") from None
    if stat.S_ISDIR(mode):
        raise EvtjaxError(f"{path}: is a directory, expected a {what}")
    if not stat.S_ISREG(mode):
        raise EvtjaxError(f"{path}: {_kind(mode)}, expected a {what} (a regular file)")
    return path


def read_bytes(path: str | Path, what: str = "file", max_bytes: int = MAX_BYTES) -> bytes:
    """The bytes of a regular file of at most `max_bytes`."""
    path = regular_file(path, what)
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read the {what} ({err.strerror or err})") from None
    if len(data) > max_bytes:
        raise EvtjaxError(f"{path}: larger than {max_bytes >> 20} MiB, expected a {what}")
    return data


def nesting_depth(value, limit: int = MAX_DEPTH) -> int:
    """How deep lists, tuples and dicts nest in `value` (a scalar: 0), counted without
    recursion and stopping once past `limit`."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children = item.values()
        elif isinstance(item, list | tuple):
            children = item
        else:
            continue
        deepest = max(deepest, depth)
        if deepest > limit:
            return deepest
        stack.extend((c, depth + 1) for c in children)
    return deepest


def check_depth(value, path: Path, what: str, limit: int = MAX_DEPTH) -> None:
    if nesting_depth(value, limit) > limit:
        raise EvtjaxError(f"{path}: nested deeper than {limit} levels, expected a {what}")


def load_json(
    path: str | Path,
    what: str = "JSON file",
    max_bytes: int = MAX_BYTES,
    max_depth: int = MAX_DEPTH,
) -> Any:
    """A JSON file parsed, refused (naming the file) when it is not a regular file, too large,
    not UTF-8 JSON, or nested deeper than `max_depth`. NaN and Infinity, which Python's json
    reads, are left to the caller's field checks, which name the field."""
    path = Path(path)
    data = read_bytes(path, what, max_bytes)
    try:
        value = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise EvtjaxError(f"{path}: not valid JSON (not UTF-8 text), expected a {what}") from None
    except json.JSONDecodeError as err:
        raise EvtjaxError(f"{path}: not valid JSON: {err}") from None
    except RecursionError:  # the C parser's own guard, far past max_depth
        raise EvtjaxError(
            f"{path}: nested deeper than {max_depth} levels, expected a {what}"
        ) from None
    check_depth(value, path, what, max_depth)
    return value


def check_existing_dir(path: str | Path, what: str = "results directory") -> Path:
    """`path` if it names an existing directory; EvtjaxError naming it otherwise."""
    path = Path(path)
    if not path.exists():
        raise EvtjaxError(f"{path}: not a {what} (no such directory)")
    if not path.is_dir():
        raise EvtjaxError(f"{path}: not a {what} (it is a file)")
    return path
