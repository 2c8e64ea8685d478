"""The persistent XLA compilation cache of every command, study and Dask worker.

A push on the quasi-static engine spends most of its first run compiling; JAX can keep the
compiled executables on disk and load them the next time the same program is compiled. The
cache lives in the user's cache directory, `$XDG_CACHE_HOME/evtjax` (`~/.cache/evtjax`), under a
folder named by the versions that decide what an executable is (jax, jaxlib, mujoco-mjx,
evtjax, Python and the machine type), so an upgrade never loads an executable of another
version; `evtjax cache clear` removes the old ones.

Where it is (first that applies):
- `EVTJAX_CACHE_DIR=off` (or `--no-cache`): no persistent cache;
- `EVTJAX_CACHE_DIR=PATH`: PATH/<versions>;
- `JAX_COMPILATION_CACHE_DIR` set by the user: JAX's own setting, used as it is;
- otherwise `$XDG_CACHE_HOME/evtjax/xla/<versions>`.

Nothing here imports JAX at module level: the command line decides the cache before its work
imports JAX, and `enable` sets JAX's environment variables as well as its config, so processes
started later (subprocesses, local Dask workers) inherit it.
"""

from __future__ import annotations

import os
import platform
import shutil
import sys
import threading
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

ENV_DIR = "EVTJAX_CACHE_DIR"
OFF = ("off", "0", "no", "false", "none")
# Compiles below this are not worth a file (JAX's default is 1 s, which would leave out most of
# a push's many small programs: region updates, outcome reductions).
MIN_COMPILE_SECONDS = 0.0
# A compile that has not finished after this long gets its one-line notice (see slow_compile):
# above the tracing and lowering a cache hit still costs (the quasi-static engine's: 2-4 s on 2
# cores), below its compile (10-20 s).
NOTICE_AFTER_SECONDS = 6.0
_KEYED_PACKAGES = ("jax", "jaxlib", "mujoco-mjx", "evtjax")


@dataclass(frozen=True)
class CacheSettings:
    """Where the compiled executables go. directory: None when the cache is off. source: what
    decided it ('off', 'EVTJAX_CACHE_DIR', 'JAX_COMPILATION_CACHE_DIR' or 'default')."""

    directory: Path | None
    source: str


def version_key() -> str:
    """The folder name of this install's executables, e.g.
    'jax-0.10.2_jaxlib-0.10.2_mujoco-mjx-3.17.0_evtjax-0.1.0_py3.11_x86_64'."""
    parts = []
    for name in _KEYED_PACKAGES:
        try:
            parts.append(f"{name}-{metadata.version(name)}")
        except metadata.PackageNotFoundError:
            parts.append(f"{name}-none")
    parts.append(f"py{sys.version_info.major}.{sys.version_info.minor}")
    parts.append(platform.machine() or "unknown")
    return "_".join(parts)


def cache_root() -> Path:
    """The folder that holds one subfolder per version key (EVTJAX_CACHE_DIR or XDG's)."""
    chosen = os.environ.get(ENV_DIR, "").strip()
    if chosen and chosen.lower() not in OFF:
        return Path(chosen).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "evtjax" / "xla"


def settings(no_cache: bool = False) -> CacheSettings:
    """The cache this process should use (the order in the module docstring)."""
    chosen = os.environ.get(ENV_DIR, "").strip()
    if no_cache or (chosen and chosen.lower() in OFF):
        return CacheSettings(None, "off")
    if chosen:
        return CacheSettings(cache_root() / version_key(), ENV_DIR)
    jax_own = os.environ.get("JAX_COMPILATION_CACHE_DIR", "").strip()
    if jax_own:
        return CacheSettings(Path(jax_own), "JAX_COMPILATION_CACHE_DIR")
    return CacheSettings(cache_root() / version_key(), "default")


class _Counts:
    """Cache hits and misses of this process, from JAX's monitoring events."""

    def __init__(self):
        self.hits = 0
        self.misses = 0
        self.registered = False

    def listen(self, event: str, **_) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            self.hits += 1
        elif event == "/jax/compilation_cache/cache_misses":
            self.misses += 1


COUNTS = _Counts()


def enable(chosen: CacheSettings) -> CacheSettings:
    """Turns the persistent cache on (or leaves it off) for this process and the processes it
    starts; call it before the first compile. The folder is created here; one that cannot be
    created leaves the cache off (a read-only home must not stop a push)."""
    if chosen.directory is None:
        os.environ[ENV_DIR] = "off"
        return chosen
    try:
        chosen.directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return CacheSettings(None, "off")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(chosen.directory)
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(MIN_COMPILE_SECONDS)
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    if "jax" in sys.modules:  # already imported: its config read the variables before
        import jax

        jax.config.update("jax_compilation_cache_dir", str(chosen.directory))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return chosen


def count_hits() -> _Counts:
    """Starts counting this process's cache hits and misses (imports JAX); returns the counts."""
    if not COUNTS.registered:
        import jax.monitoring

        jax.monitoring.register_event_listener(COUNTS.listen)
        COUNTS.registered = True
    return COUNTS


@dataclass(frozen=True)
class FolderInfo:
    """One version folder of the cache: its path, file count and bytes, and whether it is this
    install's."""

    path: Path
    files: int
    bytes: int
    current: bool


def folders(root: Path | None = None) -> list[FolderInfo]:
    """The version folders under the cache root, this install's first."""
    root = cache_root() if root is None else root
    if not root.is_dir():
        return []
    key = version_key()
    found = []
    for path in sorted(p for p in root.iterdir() if p.is_dir()):
        files = [f for f in path.rglob("*") if f.is_file()]
        found.append(
            FolderInfo(path, len(files), sum(f.stat().st_size for f in files), path.name == key)
        )
    return sorted(found, key=lambda f: not f.current)


def clear(root: Path | None = None, stale_only: bool = False) -> list[FolderInfo]:
    """Removes the version folders (with stale_only, those of other versions only); returns what
    was removed."""
    removed = [f for f in folders(root) if not (stale_only and f.current)]
    for folder in removed:
        shutil.rmtree(folder.path, ignore_errors=True)
    return removed


# Set by the command line to print a one-line notice; the library itself never prints.
notice_fn = None


class slow_compile:
    """A context around one compile: if it runs longer than NOTICE_AFTER_SECONDS, `notice_fn`
    hears `what` once per process (e.g. "the quasi-static engine for this object"), so a long
    first compile is not silent. A cache hit is quick and says nothing."""

    _said: set = set()

    def __init__(self, what: str):
        self.what = what
        self.timer = None

    def _say(self) -> None:
        if notice_fn is not None and self.what not in slow_compile._said:
            slow_compile._said.add(self.what)
            notice_fn(self.what)

    def __enter__(self):
        if notice_fn is not None and self.what not in slow_compile._said:
            self.timer = threading.Timer(NOTICE_AFTER_SECONDS, self._say)
            self.timer.daemon = True
            self.timer.start()
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        if self.timer is not None:
            self.timer.cancel()
