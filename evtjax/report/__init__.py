"""Reports and figures. Everything drawn is in the object frame O, in millimetres.

    markdown            tables, rate cells, the paper's method names, writing report files
    settings            the study's settings a report reads ([report] format)
    figures             the command-line figures, and the formats a report's figures take
    causes              why trials failed, and the commands that rerun them
    single_push, com_estimation, translation, friction_condition
                        each experiment's section and guarantees
    sections            the registry of those, by experiment name
    study               one study's report.md
    suite               `write_report`: a study's or a suite's report

Each module imports only the ones listed before it. The names below are looked up in their
module on first use, so this file imports none of them (and `import evtjax.report` stays cheap).
"""

from __future__ import annotations

import importlib
import sys

import matplotlib

# Reports are written to files, never shown; a script that has chosen its backend keeps it.
if "matplotlib.pyplot" not in sys.modules:
    matplotlib.use("Agg")

# Public name -> (module of this package, its name there).
_EXPORTS = {
    "write_report": ("suite", "write_report"),
    "REPORT_SECTIONS": ("sections", "REPORT_SECTIONS"),
    "GUARANTEES": ("sections", "GUARANTEES"),
    "guarantee_rows": ("study", "guarantee_rows"),
    "headline_lines": ("study", "headline_lines"),
    "per_object_lines": ("study", "per_object_lines"),
    "GUARANTEE_HEADER": ("study", "GUARANTEE_HEADER"),
    "single_push_section": ("single_push", "section"),
    "com_estimation_section": ("com_estimation", "section"),
    "translation_section": ("translation", "section"),
    "friction_condition_section": ("friction_condition", "section"),
    "why_it_failed_lines": ("single_push", "why_it_failed_lines"),
    "evt2_lines": ("single_push", "evt2_lines"),
    "translation_joint": ("translation", "translation_joint"),
    "zmtep_why_lines": ("causes", "zmtep_why_lines"),
    "jaw_push_command": ("causes", "jaw_push_command"),
    "cause_rows": ("causes", "cause_rows"),
    "markdown_table": ("markdown", "markdown_table"),
    "rate_cell": ("markdown", "rate_cell"),
    "method_name": ("markdown", "method_name"),
    "METHOD_NAMES": ("markdown", "METHOD_NAMES"),
    "FigureDir": ("figures", "FigureDir"),
    "PNG_DPI": ("figures", "PNG_DPI"),
    "savefig": ("figures", "savefig"),
    "draw_outline": ("figures", "draw_outline"),
    "plot_object": ("figures", "plot_object"),
    "draw_estimate": ("figures", "draw_estimate"),
    "plot_estimate": ("figures", "plot_estimate"),
    "draw_translation": ("figures", "draw_translation"),
    "plot_translation": ("figures", "plot_translation"),
    "plot_training_curve": ("figures", "plot_training_curve"),
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module, attribute = _EXPORTS[name]
    return getattr(importlib.import_module(f"{__name__}.{module}"), attribute)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
