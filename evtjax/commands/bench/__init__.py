"""Benchmarks: `evtjax bench TARGET`, one module per target. Each module has `add_arguments(parser)`
and `run(args)`, keeps its heavy imports inside `run`, and prints rates beside a reference measured
in the same run, with their ratio."""

import importlib
import pkgutil


def targets() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))


def add(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks against a reference in the same run")
    by_target = p.add_subparsers(dest="target", required=True, metavar="TARGET")
    for target in targets():
        module = importlib.import_module(f"evtjax.commands.bench.{target}")
        t = by_target.add_parser(target, help=module.__doc__.splitlines()[0])
        t.add_argument("--json", action="store_true", help="print one JSON object")
        module.add_arguments(t)
        t.set_defaults(run=module.run)
