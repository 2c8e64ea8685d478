"""`write_report`: a study directory's report.md, or a suite's (its parts' reports one after
the other, the guarantees of every part first)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from evtjax.report.markdown import markdown_table, write_text
from evtjax.report.study import GUARANTEE_HEADER, guarantee_rows, write_study_report
from evtjax.study.store import (
    MANIFEST,
    SUITE,
    check_existing_dir,
    locked,
    read_manifest,
    read_results,
    read_suite_index,
)


def write_report(out_dir: Path, fresh_parts: tuple[Path, ...] = ()) -> Path:
    """DIR/report.md with PNG figures beside it, from DIR/results.parquet and the manifest; for
    a suite (DIR/<part>/ study directories) the parts' reports one after the other.

    Holds the directory's lock, and reads only what the manifest lists after checking it (a
    damaged chunk is refused, naming the file), so the trial count is never wrong. For a suite,
    each part's report is rewritten unless it is in `fresh_parts` (just written by the caller).
    """
    out_dir = check_existing_dir(Path(out_dir), "study directory")
    with locked(out_dir, create=False):
        if not (out_dir / MANIFEST).exists() and (out_dir / SUITE).exists():
            return _write_suite_report(out_dir, fresh_parts)
        return write_study_report(out_dir)


def _write_suite_report(out_dir: Path, fresh_parts: tuple[Path, ...] = ()) -> Path:
    """The parts in the order of DIR/suite.json; a part not started yet, or without a finished
    chunk, gets a line saying so instead of refusing the whole report."""
    names = read_suite_index(out_dir)
    parts = [out_dir / n for n in names]
    lines = [f"# Suite `{out_dir.name}`: {len(parts)} studies", ""]
    lines += [f"- [{p.name}](#{p.name}) (`{p.name}/report.md`)" for p in parts] + [""]
    fresh = {Path(p).resolve() for p in fresh_parts}
    headline: list[list[str]] = []
    for part in parts:
        if not (part / MANIFEST).exists():
            lines += [f'<a id="{part.name}"></a>', f"## Study `{part.name}`: not started", ""]
            continue
        manifest = read_manifest(part)
        if not manifest["chunks_done"]:
            lines += [
                f'<a id="{part.name}"></a>',
                f"## Study `{part.name}`: {manifest['experiment']}",
                "",
                f"- trials: 0; chunks done: 0 of {manifest['n_chunks']} (**not started**)",
                "",
            ]
            continue
        report = part / "report.md"
        if part.resolve() not in fresh or not report.exists():
            write_report(part)
        headline += _part_headline_rows(part)
        text = report.read_text()
        text = re.sub(
            r"\]\(([^)#:/][^):]*\.(?:png|svg|pdf))\)",
            lambda m, d=part.name: f"]({d}/{m.group(1)})",
            text,
        )
        text = text.replace("\n## ", "\n### ").replace(
            "# Study", f'<a id="{part.name}"></a>\n## Study', 1
        )
        lines += [text, ""]
    if headline:  # the guarantees of every part first, as a study's report opens
        top = ["## Guarantees measured (every part)", ""]
        top += markdown_table(["part", *GUARANTEE_HEADER], headline)
        lines[2:2] = top
    return write_text(out_dir / "report.md", "\n".join(lines) + "\n")


def _part_headline_rows(part: Path) -> list[list[str]]:
    """A suite part's guarantee rows, each led by the part's name (linked to its section)."""
    manifest = read_manifest(part)
    results = read_results(part)
    broken = np.asarray(results.get("broken", np.zeros(len(results["trial"]), bool)), bool)
    rows = guarantee_rows(manifest["experiment"], results, ~broken)
    return [[f"[{part.name}](#{part.name})", *row] for row in rows]
