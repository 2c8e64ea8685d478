"""`evtjax cache info|clear`: the persistent compilation cache (evtjax.compile_cache)."""

from __future__ import annotations

from evtjax.commands.flags import print_json


def add(sub) -> None:
    p = sub.add_parser(
        "cache",
        help="the compilation cache: where it is, its size; clear it",
        description="Compiled JAX programs are kept in $XDG_CACHE_HOME/evtjax/xla (~/.cache/evtjax/"
        "xla), one folder per version of jax, jaxlib, mujoco-mjx and evtjax, so later runs "
        "skip the compile. EVTJAX_CACHE_DIR=PATH moves it, EVTJAX_CACHE_DIR=off or --no-cache "
        "turns it off.",
    )
    action = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    info = action.add_parser("info", help="the cache's folder, state, files and size")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(run=run_info)
    clear = action.add_parser("clear", help="remove the cached programs")
    clear.add_argument(
        "--stale",
        action="store_true",
        help="remove only the folders of other versions (those this install can never load)",
    )
    clear.set_defaults(run=run_clear)


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB"


def run_info(args) -> None:
    from evtjax import compile_cache

    chosen = compile_cache.settings(args.no_cache)
    root = compile_cache.cache_root()
    found = compile_cache.folders(root)
    if args.json:
        print_json(
            {
                "enabled": chosen.directory is not None,
                "source": chosen.source,
                "directory": None if chosen.directory is None else str(chosen.directory),
                "root": str(root),
                "version_key": compile_cache.version_key(),
                "folders": [
                    {"path": str(f.path), "files": f.files, "bytes": f.bytes, "current": f.current}
                    for f in found
                ],
            }
        )
        return
    if chosen.directory is None:
        print("compilation cache: off (--no-cache or EVTJAX_CACHE_DIR=off)")
    else:
        print(f"compilation cache: {chosen.directory} (from {chosen.source})")
    print(f"version key: {compile_cache.version_key()}")
    if not found:
        print(f"{root}: empty")
    for f in found:
        which = "this version" if f.current else "another version (evtjax cache clear --stale)"
        print(f"  {f.path.name}: {f.files} files, {_mib(f.bytes)}, {which}")


def run_clear(args) -> None:
    from evtjax import compile_cache

    root = compile_cache.cache_root()
    removed = compile_cache.clear(root, stale_only=args.stale)
    freed = sum(f.bytes for f in removed)
    print(f"removed {len(removed)} folders under {root}, {_mib(freed)}")
