"""`evtjax merge`: gather chunks run apart into one results directory."""

from __future__ import annotations

import sys
from pathlib import Path


def add(sub) -> None:
    p = sub.add_parser("merge", help="gather chunks of one study run in several directories")
    p.add_argument("dirs", type=Path, nargs="+", metavar="DIR")
    p.add_argument("--out", type=Path, help="target directory (default: the first DIR)")
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.commands.flags import existing_dirs

    existing_dirs(args.dirs)

    from evtjax.study.store import merge_runs

    out = args.out or args.dirs[0]
    manifest = merge_runs(args.dirs, out)
    rows = sum(manifest["chunks"][str(c)]["rows"] for c in manifest["chunks_done"])
    print(
        f"{out}: {len(manifest['chunks_done'])}/{manifest['n_chunks']} chunks, {rows} trials",
        file=sys.stderr,
    )
