"""Jitted calls compiled ahead of time once per input signature, with the counts the tests and the
bench read: how many times each function was traced, and the seconds spent compiling it."""

from __future__ import annotations

import collections
import functools
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from evtjax.compile_cache import slow_compile

# How many times each jitted sim function was traced (tests guard against recompiles), and
# the seconds spent compiling each (the bench reports them apart from run time).
TRACE_COUNTS: collections.Counter = collections.Counter()
COMPILE_SECONDS: collections.Counter = collections.Counter()
# What a long compile of each program is, for its one-line notice (compile_cache.slow_compile).
_WHAT = {
    "quasistatic": "the quasi-static engine",
    "mjx": "the MJX rollout",
    "reduce": "the push outcome reduction",
}


def _what(name: str) -> str:
    kind = next((what for prefix, what in _WHAT.items() if name.startswith(prefix)), name)
    return f"{kind} for this object"


def compiled_call(cache: dict, name: str, fn, static: dict, args: tuple) -> Any:
    """fn(*args, **static) through jax.jit, compiled ahead of time once per input signature
    (shapes, dtypes, shardings) and kept in `cache`, so compile time is measured on its own."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    signature = tuple(
        (np.shape(x), str(jnp.result_type(x)), getattr(x, "sharding", None)) for x in leaves
    )
    key = (name, tuple(sorted(static.items())), tree, signature)
    executable = cache.get(key)
    if executable is None:
        t0 = time.perf_counter()
        with slow_compile(_what(name)):
            executable = jax.jit(functools.partial(fn, **static)).lower(*args).compile()
        COMPILE_SECONDS[name] += time.perf_counter() - t0
        cache[key] = executable
    return executable(*args)
