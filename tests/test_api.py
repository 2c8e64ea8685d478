"""The Python API (evtjax.api): its docstring examples run as doctests, `import evtjax` stays
free of JAX, MuJoCo and matplotlib until a call needs them, the results' to_dict() is plain JSON
and plot() draws, and the API gives what the command line gives for the same trial."""

from __future__ import annotations

import doctest
import json
import subprocess
import sys

import matplotlib
import pytest

matplotlib.use("Agg")

import evtjax  # noqa: E402
from evtjax import api  # noqa: E402
from evtjax.errors import EvtjaxError  # noqa: E402

HEAVY = ("jax", "mujoco", "matplotlib", "pyarrow", "scipy")


def test_import_evtjax_is_light_and_lists_the_api():
    probe = (
        "import json, sys, evtjax; names = dir(evtjax); evtjax.load_object('rectangle'); "
        f"print(json.dumps([sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})), names]))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    heavy, names = json.loads(done.stdout)
    assert heavy == []
    assert set(api.__all__) <= set(names) and set(evtjax.__all__) - {"__version__"} == set(
        api.__all__
    )
    # Every name the package exports is defined in evtjax.api, with its documentation.
    assert all(getattr(api, name).__doc__ for name in api.__all__)


def test_the_docstring_examples_run(tmp_path):
    """Every example in evtjax.api (quasi-static and MVT pushes, a tiny study in tmp)."""
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    # In source order: the study's examples read the run the first one makes.
    tests = sorted(
        finder.find(api, globs={"evtjax": evtjax, "tmp": tmp_path}), key=lambda t: t.lineno or 0
    )
    for test in tests:
        runner.run(test)
    assert sum(len(t.examples) for t in tests) >= 20
    result = runner.summarize(verbose=False)
    assert result.failed == 0, result


def test_estimate_is_the_command_lines_and_plots(capsys):
    from evtjax.cli import main

    argv = ["estimate", "--object", "l-shape", "--blocks", "B", "--engine", "mvt", "--json"]
    assert main(argv) == 0
    cli = json.loads(capsys.readouterr().out)
    out = evtjax.estimate_com("l-shape", blocks="B", engine="mvt")
    assert json.loads(json.dumps(out.to_dict())) == cli
    assert out.error == cli["error_mm"] * 1e-3 and len(out.regions) == out.n_pushes + 1
    ax = out.plot()
    assert ax.get_title().startswith("l-shape: evt")


def test_push_results_are_plain_and_plot():
    out = evtjax.push_batch(
        "rectangle", [[0.06, 0.01], [0.06, -0.01]], engine="quasistatic", coms=(0.005, 0.0)
    )
    row = out[1]
    assert isinstance(row, evtjax.Push) and isinstance(row.dtheta, float)
    assert json.loads(json.dumps(out.to_dict()))["com"] == [[0.005, 0.0], [0.005, 0.0]]
    assert out.plot() is not None and row.plot() is not None
    one = evtjax.push("rectangle", (0.06, -0.01), engine="quasistatic", com=(0.005, 0.0))
    assert one.dtheta == row.dtheta and one.com.tolist() == [0.005, 0.0]


def test_a_suite_runs_from_a_dict(tmp_path):
    suite = {
        "name": "pair",
        "objects": ["rectangle"],
        "trials": 2,
        "parts": [
            {"name": "a", "experiment": "single_push", "physics": {"engine": "mvt"}},
            {"name": "b", "experiment": "single_push", "physics": {"engine": "mvt"}, "seed": 1},
        ],
    }
    run = evtjax.run_study(suite, tmp_path / "pair")
    assert run.suite and run.parts == ("a", "b") and run.complete
    assert run.results("b").num_rows == 2
    with pytest.raises(EvtjaxError, match="one of the suite's parts a, b"):
        evtjax.load_results(tmp_path / "pair")
