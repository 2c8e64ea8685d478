"""`evtjax report`: rewrite a results directory's report (and, with --animate, draw its
failures)."""

from __future__ import annotations

import sys
from pathlib import Path

from evtjax.commands.flags import count


def add(sub) -> None:
    p = sub.add_parser(
        "report", help="write DIR/report.md and its figures from a results directory"
    )
    p.add_argument("dir", type=Path)
    p.add_argument(
        "--animate",
        type=count("animations per study", 0, 100),
        default=0,
        metavar="N",
        help="first draw up to N of each single_push study's unexplained failures as GIFs "
        "(DIR/animations/, or DIR/<part>/animations/ in a suite; each push rerun on its "
        "engine) and link them beside their commands, 0-100 (default 0)",
    )
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.commands.flags import existing_dirs

    existing_dirs([args.dir])
    if args.animate:
        _animate(args.dir, args.animate)

    from evtjax.report import write_report

    print(f"wrote {write_report(args.dir)}", file=sys.stderr)


def _animate(out_dir: Path, most: int) -> None:
    """The failure animations of every single_push study in DIR (DIR itself or a suite's parts)."""
    from evtjax.animation import failure_animations
    from evtjax.study.store import MANIFEST, SUITE, read_manifest, read_suite_index

    dirs = [out_dir]
    if not (out_dir / MANIFEST).exists() and (out_dir / SUITE).exists():
        dirs = [out_dir / name for name in read_suite_index(out_dir)]
    for study_dir in dirs:
        if not (study_dir / MANIFEST).exists():
            continue
        manifest = read_manifest(study_dir)
        if manifest["experiment"] != "single_push" or not manifest["chunks_done"]:
            continue
        print(f"animating up to {most} failures of {study_dir}", file=sys.stderr)
        for path in failure_animations(study_dir, most):
            print(f"  wrote {path}", file=sys.stderr)
