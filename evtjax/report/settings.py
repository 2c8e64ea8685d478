"""The study settings a report reads besides the results: from the study file the manifest
names, else the schema's defaults (the file moved or changed since the run)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from evtjax.errors import EvtjaxError
from evtjax.schema import REPORT_FIELDS
from evtjax.study.store import read_manifest

# An error the loader raises about a [report] field ("FILE: parts[0].report.format: expected").
_REPORT_FIELD_ERROR = re.compile(r": (parts\[\d+\]\.)?report\.\w+: expected")


def study_value(out_dir: Path, field: str) -> Any:
    """A field's value in the study a directory ran (from the study file the manifest names),
    else that field's default in the experiment's schema (the file moved or changed).

    A bad value of a [report] field is refused (the error names the file and the field): the
    report is what it sets, so falling back would hide the typo."""
    from evtjax.experiments.registry import EXPERIMENTS
    from evtjax.study.loading import load_studies

    manifest = read_manifest(out_dir)
    try:
        for study in load_studies(manifest["study_file"]):
            if study.name == manifest["study_name"] and field in study.values:
                return study.values[field]
    except EvtjaxError as err:
        if _REPORT_FIELD_ERROR.search(str(err)):
            raise
    except (OSError, KeyError):
        pass
    if field in REPORT_FIELDS:
        return REPORT_FIELDS[field].default
    return EXPERIMENTS[manifest["experiment"]].fields[field].default


def figure_formats(out_dir: Path) -> tuple[str, ...]:
    """The formats the study's [report] format asks its figures in ("png", "svg", "pdf")."""
    value = study_value(out_dir, "report.format")
    return (value,) if isinstance(value, str) else tuple(value)
