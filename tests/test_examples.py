"""docs/examples/: each script runs in a subprocess of its own (the Agg backend, small sizes, a
temporary working directory; the session's compilation cache through the environment) and
writes its figure."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"
# Each script with the flags that keep it small; the quasi-static and native engines, not MJX.
CASES = {
    "push_two_engines.py": [],
    "algorithm1_regions.py": ["--pushes", "3"],
    "small_study.py": ["--trials", "8", "--dir", "run"],
}


def test_every_example_has_a_case():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(CASES)


@pytest.mark.parametrize("script", sorted(CASES))
def test_example_runs(script, tmp_path):
    env = os.environ | {"MPLBACKEND": "Agg"}
    figure = tmp_path / "figure.png"
    argv = [sys.executable, str(EXAMPLES / script), *CASES[script], "--out", str(figure)]
    done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert f"wrote {figure}" in done.stdout
    assert figure.stat().st_size > 10_000
