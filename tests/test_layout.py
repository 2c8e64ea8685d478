"""The house itself: imports point down a list of layers and never circle (imports inside
functions count), each geometric operation is defined once (in evtjax/geometry.py), functions are
short enough to read at once, and a plain `pip install .` (a wheel, not the source tree) finds
its assets, lists the objects and runs a study from another directory."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "evtjax"
ROOT = PACKAGE.parent

# Bottom to top: a module may import its own layer (without a circle) and the layers below.
LAYERS = (
    (
        "errors",
        "types",
        "geometry",
        "schema",
        "quantities",
        "compile_cache",
        "user_files",
        "progress",
    ),
    ("objects", "stats", "procedural"),
    ("region", "perception", "scene", "object_import"),
    ("voting", "sim"),
    ("estimate",),
    ("zmtep", "replay"),
    ("calibrated",),
    ("pipeline",),
    ("experiments",),
    ("study",),
    ("calibration",),
    ("report", "study_fields_doc", "animation"),
    ("api",),
    ("commands",),
    ("cli",),
)
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}
# Inside a stage package the modules read top-down, like MJX's _src: each imports only the ones
# listed before it (the package's __init__ imports none of them).
STAGES = {
    "sim": (
        "compiled",
        "config",
        "scene",
        "engines",
        "outcome",
        "quasistatic",
        "push",
        "solver_study",
        "engine_study",
    ),
    "experiments": (
        "base",
        "single_push",
        "com_estimation",
        "zmtep",
        "translation",
        "friction_condition",
        "registry",
    ),
    "study": ("store", "loading", "runner", "cluster", "throughput"),
    "estimate": (
        "contacts",
        "algorithm1",
        "push_sources",
        "output",
        "baselines",
        "pushnet",
        "pushnet_train",
    ),
    "sim.quasistatic": (
        "supports",
        "limit_surface",
        "twists",
        "contact",
        "motion",
        "batching",
        "history",
        "finger_solve",
        "finger",
        "jaw",
    ),
    "zmtep": ("planner", "execute"),
    "replay": (
        "dataset",
        "analysis",
        "report",
        "sim_to_real",
        "metrics",
        "pushset",
        "fit",
        "learned",
        "heldout",
        "plots",
    ),
    "report": (
        "markdown",
        "settings",
        "figures",
        "causes",
        "single_push",
        "com_estimation",
        "translation",
        "friction_condition",
        "sections",
        "study",
        "suite",
    ),
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(path: Path, modules: dict[str, Path]) -> list[tuple[int, str]]:
    """(line, module) of every evtjax import in the file, at any depth (inside functions too)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            if name in modules:
                found.append((node.lineno, name))
    return found


def _layer(module: str) -> int:
    parts = module.split(".")
    return LAYER[parts[1]] if len(parts) > 1 else -1


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: {n for _, n in _imports(p, modules) if n != m} for m, p in modules.items()}


def test_every_module_has_a_layer():
    missing = sorted({m.split(".")[1] for m in _modules() if "." in m} - set(LAYER))
    assert not missing, f"modules without a layer in LAYERS: {missing}"


def test_no_upward_imports():
    modules = _modules()
    upward = []
    for module, path in modules.items():
        if module == "evtjax":
            continue
        for line, target in _imports(path, modules):
            if target != "evtjax" and _layer(target) > _layer(module):
                upward.append(f"{path.relative_to(ROOT)}:{line} {module} -> {target}")
    assert not upward, "\n".join(upward)


def test_stage_packages_read_top_down():
    modules = _modules()
    for stage, order in STAGES.items():
        prefix = ["evtjax", *stage.split(".")]
        depth = len(prefix)
        found = {m.split(".")[depth] for m in modules if m.startswith(".".join(prefix) + ".")}
        assert found == set(order), f"{stage}: modules {sorted(found)}, listed {order}"
        rank = {name: i for i, name in enumerate(order)}
        # A nested package's __init__ gathers its modules' names for its callers: it reads last.
        top = len(order) if depth > 2 else -1
        upward = []
        for module, path in modules.items():
            parts = module.split(".")
            if parts[:depth] != prefix:
                continue
            for line, target in _imports(path, modules):
                t = target.split(".")
                if t[:depth] != prefix or (len(t) == depth and len(parts) > depth):
                    continue  # `from evtjax.<stage> import <module>` names the package too
                own = rank[parts[depth]] if len(parts) > depth else top
                nested = len(parts) > depth and max(len(t), len(parts)) > depth + 1
                if nested and t[depth] == parts[depth]:
                    continue  # inside a nested package, which its own entry checks
                if own == -1 or rank[t[depth]] >= own:
                    upward.append(f"{path.relative_to(ROOT)}:{line} {module} -> {target}")
        assert not upward, "\n".join(upward)


def test_no_import_cycles():
    graph = _graph()
    # A package imports its own __init__ when a submodule is imported: not an edge back.
    for m in graph:
        graph[m] = {n for n in graph[m] if not m.startswith(n + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n) :] + [n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_every_experiment_has_a_report_section_and_its_guarantees():
    """A study of any experiment gets its own section and headline rows: the report registry
    names exactly the experiments the study registry does."""
    from evtjax.experiments.registry import EXPERIMENTS
    from evtjax.report.sections import GUARANTEES, REPORT_SECTIONS

    assert list(REPORT_SECTIONS) == list(EXPERIMENTS), "evtjax/report/sections.py: REPORT_SECTIONS"
    assert list(GUARANTEES) == list(EXPERIMENTS), "evtjax/report/sections.py: GUARANTEES"


# Names the copies of each operation had (and the one definition has) across the package.
GEOMETRY = {
    "rotate": {"rotate", "_rotate"},
    "cross": {"cross", "cross2", "_cross"},
    "signed area": {"signed_area", "_signed_area", "_polygon_area", "polygon_area"},
    "point in polygon": {"point_in_polygon", "_inside_polygon", "inside_polygon"},
    "projection onto the outline": {"nearest_segment", "project_to_outline", "project"},
    "turning angle": {"turning_angles"},
    "corner test": {"corners", "outline_corners", "_strict_corners"},
    "arc-length parametrisation": {"Outline", "Boundary", "boundary_at", "arc_starts"},
}
# Thin methods that hand the work to geometry (a name, not a second definition).
DELEGATES = {("evtjax/objects.py", "corners"), ("evtjax/geometry.py", "project")}


def _is_cross_product(node: ast.AST) -> bool:
    """`a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]` written out."""

    def index(sub) -> int | None:
        s = sub.slice
        if isinstance(s, ast.Tuple):
            s = s.elts[-1]
        return s.value if isinstance(s, ast.Constant) else None

    if not (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Sub)):
        return False
    terms = (node.left, node.right)
    if not all(isinstance(t, ast.BinOp) and isinstance(t.op, ast.Mult) for t in terms):
        return False
    factors = [f for t in terms for f in (t.left, t.right)]
    if not all(isinstance(f, ast.Subscript) for f in factors):
        return False
    return [index(f) for f in factors] == [0, 1, 1, 0]


def test_each_geometric_operation_is_defined_once():
    where: dict[str, list[str]] = {op: [] for op in GEOMETRY}
    inline = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.ClassDef):
                for op, names in GEOMETRY.items():
                    if node.name in names and (rel, node.name) not in DELEGATES:
                        where[op].append(f"{rel}:{node.lineno} {node.name}")
            if rel != "evtjax/geometry.py" and _is_cross_product(node):
                inline.append(f"{rel}:{node.lineno}")
    twice = {op: places for op, places in where.items() if len(places) != 1}
    assert not twice, twice
    assert all(p[0].startswith("evtjax/geometry.py") for p in where.values()), where
    assert not inline, f"cross products written out instead of geometry.cross: {inline}"


# A function should read at once: at most this many lines from `def` to its last line.
MAX_FUNCTION_LINES = 80
# Longer ones allowed, "path:name" -> why it reads better long. None at present.
LONG_FUNCTIONS: dict[str, str] = {}


def test_functions_are_short_enough_to_read_at_once():
    long = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long[f"{rel}:{node.name}"] = lines
    unlisted = {name: n for name, n in long.items() if name not in LONG_FUNCTIONS}
    assert not unlisted, (
        f"functions over {MAX_FUNCTION_LINES} lines (split them, or list them in LONG_FUNCTIONS "
        f"with the reason): {unlisted}"
    )
    stale = sorted(set(LONG_FUNCTIONS) - set(long))
    assert not stale, f"listed in LONG_FUNCTIONS but no longer over the limit: {stale}"


MAX_PARAMETERS = 8
# More allowed, "path:name" -> why. Settings that travel together belong in a dataclass.
MANY_PARAMETERS: dict[str, str] = {
    "evtjax/api.py:push_batch": "the public API: keyword options, each with a default and documented, so that one call sets up a batch (as numpy's and scipy's functions do)",
    "evtjax/api.py:estimate_com": "the public API: keyword options, each with a default and documented, so that one call runs an estimate as `evtjax estimate` does",
    "evtjax/api.py:translate": "the public API: keyword options, each with a default and documented, so that one call runs a translation as `evtjax translate` does",
    "evtjax/estimate/algorithm1.py:apply_updates": "jitted: every per-trial array is a traced argument of its own (one compile per shape)",
    "evtjax/experiments/single_push.py:_votes_and_rules": "jitted: every per-trial array is a traced argument of its own (one compile per shape)",
    "evtjax/zmtep/planner.py:_configuration": "vmapped over contact pairs: each per-pair array is an axis of the vmap",
    "evtjax/sim/outcome.py:reduce_finger": "compiled by compiled_call: the trials' arrays positional (each padded to the batch group), the settings keyword-only static arguments",
    "evtjax/sim/outcome.py:reduce_jaw": "compiled by compiled_call: the trials' arrays positional (each padded to the batch group), the settings keyword-only static arguments",
    "evtjax/perception.py:_starts": "one Eq. 1 window's search state (pixels, tangent, normal, sense, box) and the search's settings, inside a vmapped solve",
    "evtjax/perception.py:_solve_window": "one Eq. 1 window's search state (pixels, normal, sense, box) and the search's settings, inside a vmapped solve",
    "evtjax/sim/scene.py:_scene": "fills the Scene dataclass from the compiled model and its nine parts",
    "evtjax/study/cluster.py:run_study_on_cluster": "run_study's own callbacks (progress, chunk, repair, failure) and chunk function, passed on as run_study takes them",
    "evtjax/estimate/pushnet.py:run_pushnet": "Algorithm 1's push source and error bounds beside the checkpoint, as the other estimators take them (estimate.baselines)",
    "evtjax/experiments/com_estimation.py:_calibrated_columns": "a chunk's draws (key, contacts, grid, CoMs, push function, friction) shared with the uncalibrated run it is compared with",
    "evtjax/experiments/translation.py:_executed": "a chunk's draws (study, object, true parameters, CoMs, scene, plans) shared by the planned and the calibrated executions",
    "evtjax/experiments/translation.py:_calibrated_columns": "a chunk's draws (study, object, true parameters, CoMs, scene, plans) shared by the planned and the calibrated executions",
    "evtjax/experiments/zmtep.py:execute_planned": "a chunk's draws (study, object, true parameters, CoMs, scene, plans) and which trials to run",
}


def _parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = node.args
    names = [*a.posonlyargs, *a.args, *a.kwonlyargs, *filter(None, (a.vararg, a.kwarg))]
    return len([n for n in names if n.arg not in ("self", "cls")])


def test_functions_take_few_parameters():
    many = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if _parameters(node) > MAX_PARAMETERS:
                    many[f"{rel}:{node.name}"] = _parameters(node)
    unlisted = {name: n for name, n in many.items() if name not in MANY_PARAMETERS}
    assert not unlisted, (
        f"functions with over {MAX_PARAMETERS} parameters (bundle them, or list them in "
        f"MANY_PARAMETERS with the reason): {unlisted}"
    )
    stale = sorted(set(MANY_PARAMETERS) - set(many))
    assert not stale, f"listed in MANY_PARAMETERS but no longer over the limit: {stale}"


MAX_COMMAND_LINES = 200


def test_commands_hold_flags_and_printing_only():
    """No module of the command layer is long enough to hold a pipeline: the work is the
    library's (evtjax.pipeline, evtjax.api), a command turns flags into its calls and prints."""
    long = {
        str(path.relative_to(ROOT)): n
        for path in sorted((PACKAGE / "commands").rglob("*.py"))
        if (n := len(path.read_text().splitlines())) > MAX_COMMAND_LINES
    }
    assert not long, f"command modules over {MAX_COMMAND_LINES} lines: {long}"


def test_engines_come_from_one_registry():
    """sim.config.ENGINES names every engine: the push layer's dispatch tables, every --engine
    and every physics.engine field take their choices from it, and no other module spells a
    list of engine names."""
    from evtjax.cli import build_parser
    from evtjax.experiments.registry import EXPERIMENTS
    from evtjax.sim.config import ENGINES, PUSH_SOURCES, SIMULATORS
    from evtjax.sim.push import FINGER_PUSHES, JAW_PUSHES

    assert set(FINGER_PUSHES) == set(JAW_PUSHES) == set(SIMULATORS)
    assert set(SIMULATORS) < set(PUSH_SOURCES) == set(ENGINES)
    lists = (tuple(SIMULATORS), tuple(PUSH_SOURCES))
    commands = [build_parser()]
    while commands:
        parser = commands.pop()
        for action in parser._actions:
            if action.choices and isinstance(action.choices, dict):
                commands.extend(action.choices.values())  # subcommands
            elif "--engine" in action.option_strings:
                assert tuple(action.choices) in lists, (parser.prog, action.choices)
    for name, experiment in EXPERIMENTS.items():
        field = experiment.fields["physics.engine"]
        assert field.choices in lists and field.default == field.choices[0], name
    spelled = []
    for module, path in _modules().items():
        if module == "evtjax.sim.config":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Tuple | ast.List | ast.Set) and len(node.elts) > 1:
                words = [e.value for e in node.elts if isinstance(e, ast.Constant)]
                if len(words) == len(node.elts) and set(words) <= set(ENGINES):
                    spelled.append(f"{path.relative_to(ROOT)}:{node.lineno} {words}")
    assert not spelled, f"engine names listed outside sim.config.ENGINES: {spelled}"


TINY_STUDY = """
name = "tiny"
experiment = "single_push"
objects = ["rectangle"]
trials = 4
chunk_size = 4
[physics]
engine = "mvt"
"""


def test_every_package_travels_in_the_wheel():
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PACKAGE.rglob("__init__.py")}
    assert found <= listed, f"packages missing from pyproject's [tool.setuptools]: {found - listed}"


def test_wheel_installs_and_runs_from_elsewhere(tmp_path):
    """A wheel of the tree (not the source) installed into a folder of its own, run from another
    folder with only that on the path (the venv's interpreter brings the dependencies): it finds
    the assets, lists the objects and runs a study."""
    wheels, target, work = tmp_path / "wheels", tmp_path / "site", tmp_path / "work"
    work.mkdir()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", str(ROOT), "-w", str(wheels)], check=True)
    (wheel,) = wheels.glob("evtjax-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(target), str(wheel)], check=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(target)}

    def evtjax(*argv):
        return subprocess.Popen(
            [sys.executable, "-m", "evtjax.cli", *argv],
            cwd=work,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    def finish(proc):
        try:
            out, err = proc.communicate(timeout=240)
        finally:
            proc.kill()
        return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)

    where = subprocess.run(
        [sys.executable, "-c", "import evtjax; print(evtjax.__file__)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert where.stdout.strip().startswith(str(target)), where.stdout
    # The two commands do not depend on each other: they run side by side (each spends most of
    # its time importing and compiling, on one core).
    (work / "tiny.toml").write_text(TINY_STUDY)
    listing = evtjax("objects", "--json")
    running = evtjax("run", "tiny.toml", "--out", "out", "--quiet")
    listed, ran = finish(listing), finish(running)
    assert listed.returncode == 0, listed.stderr
    assert '"rectangle"' in listed.stdout and '"mit-hex"' in listed.stdout
    assert ran.returncode == 0, ran.stderr
    assert (work / "out" / "results.parquet").is_file() and (work / "out" / "report.md").is_file()
