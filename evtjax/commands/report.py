"""`evtjax report`: rewrite a results directory's report."""

from __future__ import annotations

import sys
from pathlib import Path


def add(sub) -> None:
    p = sub.add_parser(
        "report", help="write DIR/report.md and its figures from a results directory"
    )
    p.add_argument("dir", type=Path)
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.commands.flags import existing_dirs

    existing_dirs([args.dir])

    from evtjax.report import write_report

    print(f"wrote {write_report(args.dir)}", file=sys.stderr)
