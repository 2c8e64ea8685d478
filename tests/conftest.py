"""Suite-wide setup: one persistent JAX compilation cache per test session.

Many tests build the same compiled rollouts and reductions again: under other closures in this
process, and in the `evtjax` subprocesses of the CLI, study and wheel tests. XLA keys its cache
on the program with debug info stripped, so each of them compiles once per session. The cache
lives in a fresh temporary folder (set before JAX is imported, so subprocesses inherit it) and
never outlives the run: no test sees another run's compiles. The README's command runs the
suite on two pytest-xdist workers (`-n 2`), which share the folder.
"""

import os
import shutil
import tempfile

# Under pytest-xdist the controller makes the folder and its workers inherit it through the
# environment, so that a program one worker compiled is a cache hit for the other.
_WORKER = "PYTEST_XDIST_WORKER" in os.environ
_CACHE = os.environ.get("EVTJAX_TEST_JAX_CACHE") if _WORKER else None
_CACHE = _CACHE or tempfile.mkdtemp(prefix="evtjax-test-jax-cache-")
os.environ["EVTJAX_TEST_JAX_CACHE"] = _CACHE
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
# Cache every compile: most of the suite's are well under JAX's default threshold of 1 s.
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import jax  # noqa: E402 - after the environment it reads

jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def pytest_sessionfinish(session, exitstatus):
    if not _WORKER:  # the controller, after every worker has finished
        shutil.rmtree(_CACHE, ignore_errors=True)
