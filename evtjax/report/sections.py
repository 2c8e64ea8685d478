"""Each experiment's part of a report, by experiment name: its section (Markdown lines and
figures) and its guarantees (the headline rows). The registry imports its plug-ins; they never
import it. tests/test_layout.py checks that every experiment has both."""

from __future__ import annotations

from evtjax.report import com_estimation, friction_condition, single_push, translation

_MODULES = {
    "single_push": single_push,
    "com_estimation": com_estimation,
    "translation": translation,
    "friction_condition": friction_condition,
}

# section(results, valid, figures: FigureDir) -> Markdown lines, figures written beside them.
REPORT_SECTIONS = {name: module.section for name, module in _MODULES.items()}
# guarantees(results of the valid trials) -> rows [guarantee, held, claimed when, verdict].
GUARANTEES = {name: module.guarantees for name, module in _MODULES.items()}
