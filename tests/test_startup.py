"""Start-up and the persistent compilation cache.

`--help`, every subcommand's `--help`, `--version` and the one-line input errors run without
importing JAX, MuJoCo or matplotlib (each case in a fresh interpreter, reading sys.modules); a
second run of a push loads its compiled programs from the cache (no miss), and a cache folder
of another version is never read.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from evtjax import compile_cache

HEAVY = ("jax", "jaxlib", "mujoco", "matplotlib", "cv2", "optax", "pyarrow", "scipy")

# Runs evtjax.cli.main on each argv of a JSON list in this one interpreter and prints, per case,
# main's exit status, its stderr and the heavy top-level modules imported so far (a case that
# imports one is the first whose list is not empty), as JSON on stdout's last line.
PROBE = """
import contextlib, io, json, sys
from evtjax.cli import main
heavy_names = set(json.loads(sys.argv[2]))
report = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as done:  # --help and --version exit through argparse
            rc = done.code
    heavy = sorted({m.split('.')[0] for m in sys.modules} & heavy_names)
    report.append({"argv": argv, "rc": rc, "heavy": heavy, "stderr": err.getvalue()})
print(json.dumps(report))
"""


def _probe(cases: list[list[str]]) -> list[dict]:
    """Every case in one fresh interpreter (one start-up, not one per case)."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(cases), json.dumps(HEAVY)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _leaf_commands() -> list[list[str]]:
    """Every subcommand path of the parser (['push'], ['bench', 'physics'], ['cache', 'info'])."""
    import argparse

    from evtjax.cli import build_parser

    def walk(parser, prefix):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            yield prefix
        for action in subs:
            for name, child in action.choices.items():
                yield from walk(child, [*prefix, name])

    return list(walk(build_parser(), []))


def test_every_help_runs_without_jax(tmp_path):
    cases = [["--help"], ["--version"]] + [[*leaf, "--help"] for leaf in _leaf_commands()]
    assert len(cases) > 12  # every command, the benches and cache's actions
    for got in _probe(cases):
        assert got["rc"] == 0, (got["argv"], got["stderr"])
        assert got["heavy"] == [], (got["argv"], got["heavy"])


BAD_INPUT = [
    ["push", "--object", "rectangle", "--contact-mm", "1"],  # argparse: X,Y expected
    ["push", "--object", "nosuch", "--contact-mm", "1,2"],
    ["push", "--object", "rectangle", "--contact-mm", "1,2", "--com-mm", "500,0"],
    ["push", "--object", "rectangle", "--contact-mm", "1,2", "--asynchrony-mm", "3"],
    ["estimate", "--object", "nosuch"],
    ["translate", "--object", "nosuch", "--target-mm", "10,0"],
    ["run", "no-such-study.toml", "--out", "OUT"],
    ["report", "no-such-dir"],
    ["merge", "no-such-dir"],
    ["calibrate", "no-such-dir", "--out", "c.json"],
    ["replay", "no-such-file.json"],
    ["bench", "physics", "--trials", "0"],
    ["frobnicate"],
]


def test_input_errors_answer_without_jax(tmp_path):
    cases = [[str(tmp_path / a) if a == "OUT" else a for a in argv] for argv in BAD_INPUT]
    for got in _probe(cases):
        assert got["rc"] == 2, got
        assert got["heavy"] == [], (got["argv"], got["heavy"])
        lines = got["stderr"].strip().splitlines()
        assert len(lines) == 1 and "error" in lines[0], got


def _cached_push(cache_root: Path, *extra: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["EVTJAX_CACHE_DIR"] = str(cache_root)
    cmd = [sys.executable, "-m", "evtjax.cli", "push", "--object", "rectangle"]
    cmd += ["--contact-mm=-60,10", "--engine", "mujoco", "--distance-mm", "5", "--cache-stats"]
    done = subprocess.run([*cmd, *extra], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr
    return done


def _hits_misses(done: subprocess.CompletedProcess) -> tuple[int, int]:
    line = [x for x in done.stderr.splitlines() if "compilation cache" in x][-1]
    hits, misses = (int(w) for w in line.replace(",", " ").split() if w.isdigit())
    return hits, misses


def test_second_run_compiles_nothing_and_a_version_change_misses(tmp_path):
    root = tmp_path / "cache"
    first = _cached_push(root)
    hits, misses = _hits_misses(first)
    assert misses > 0
    (folder,) = root.iterdir()
    assert folder.name == compile_cache.version_key() and any(folder.iterdir())

    second = _cached_push(root)
    hits, misses_again = _hits_misses(second)
    assert misses_again == 0 and hits > 0  # every program is loaded, none compiled
    assert second.stdout == first.stdout

    # The same programs under another version's folder are never read: a fresh compile.
    folder.rename(root / "jax-0.0.1_jaxlib-0.0.1_other")
    assert _hits_misses(_cached_push(root))[1] == misses

    env = {**os.environ, "EVTJAX_CACHE_DIR": str(root)}
    cmd = [sys.executable, "-m", "evtjax.cli", "cache"]
    info = json.loads(subprocess.check_output([*cmd, "info", "--json"], env=env, text=True))
    assert [f["current"] for f in info["folders"]] == [True, False]
    subprocess.run([*cmd, "clear", "--stale"], env=env, check=True, capture_output=True)
    assert [p.name for p in root.iterdir()] == [compile_cache.version_key()]


def test_settings_order(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("EVTJAX_CACHE_DIR", raising=False)
    default = compile_cache.settings()
    assert default.source == "default"
    assert default.directory == tmp_path / "xdg" / "evtjax" / "xla" / compile_cache.version_key()
    assert compile_cache.settings(no_cache=True).directory is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))
    assert compile_cache.settings().directory == tmp_path / "jax"
    monkeypatch.setenv("EVTJAX_CACHE_DIR", str(tmp_path / "mine"))
    assert compile_cache.settings().directory.parent == tmp_path / "mine"
    monkeypatch.setenv("EVTJAX_CACHE_DIR", "off")
    assert compile_cache.settings().directory is None


def test_version_key_names_every_version(monkeypatch):
    from importlib import metadata

    key = compile_cache.version_key()
    for name in ("jax", "jaxlib", "mujoco-mjx", "evtjax"):
        assert f"{name}-{metadata.version(name)}" in key
    real = metadata.version
    monkeypatch.setattr(metadata, "version", lambda n: "9.9.9" if n == "jaxlib" else real(n))
    assert compile_cache.version_key() != key


def test_a_long_compile_says_so_once(monkeypatch):
    import time

    heard = []
    monkeypatch.setattr(compile_cache, "notice_fn", heard.append)
    monkeypatch.setattr(compile_cache, "NOTICE_AFTER_SECONDS", 0.05)
    monkeypatch.setattr(compile_cache.slow_compile, "_said", set())
    with compile_cache.slow_compile("a quick thing"):
        pass
    for _ in range(2):
        with compile_cache.slow_compile("a slow thing"):
            time.sleep(0.3)
    time.sleep(0.1)
    assert heard == ["a slow thing"]


def test_ctrl_c_during_exit_handlers_is_quiet():
    """A Ctrl-C after the work, while exit handlers run (JAX's take a moment), ends the process
    with status 130 and no traceback."""
    import signal
    import time

    script = (
        "import atexit, sys, time\n"
        "from evtjax import cli\n"
        "atexit.register(time.sleep, 30)  # a slow exit handler, like JAX's backend teardown\n"
        "sys.argv = ['evtjax', 'cache', 'info']\n"
        "cli.entry()\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().startswith("compilation cache")  # the work is done
    # Time to finish printing and reach the exit handlers, also on a loaded machine (the 30 s
    # handler leaves a wide window).
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert "version key" in out  # what was printed before the exit survives
