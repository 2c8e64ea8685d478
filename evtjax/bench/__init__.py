"""Benchmarks: `evtjax bench TARGET`, one module per target. Each module has `add_arguments(parser)`
and `run(args)`, keeps its heavy imports inside `run`, and prints rates beside a reference measured
in the same run, with their ratio."""

import pkgutil


def targets() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))
