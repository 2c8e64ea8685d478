"""Pushes finished inside a long call, for progress bars that move more often than once per
chunk.

The study runner listens around each chunk (`counting_pushes`); the push layer reports every
batch of pushes it finishes and the seconds its engine spent on them (`pushes_done`: native
MuJoCo in sub-batches, MJX and the quasi-static engine per call; `evtjax bench study` sets the
engine's time against the study's). A context variable rather than a callback argument: every
experiment reaches the physics through its own helpers, and none of them needs to know that
anyone is counting. Nothing here prints, and nothing changes what a push computes.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from contextvars import ContextVar

_LISTENER: ContextVar[Callable[[int, float], None] | None] = ContextVar(
    "evtjax_pushes_done", default=None
)


@contextlib.contextmanager
def counting_pushes(listener: Callable[[int, float], None]) -> Iterator[None]:
    """Within the block, listener(n, seconds) hears each batch of n pushes the push layer
    finishes and the engine's wall time for them (compiles included)."""
    token = _LISTENER.set(listener)
    try:
        yield
    finally:
        _LISTENER.reset(token)


def listening() -> bool:
    """Whether anyone counts (the native engine then simulates in smaller sub-batches)."""
    return _LISTENER.get() is not None


def pushes_done(n: int, seconds: float) -> None:
    """Reports n finished pushes and their engine seconds to the listener, if there is one."""
    listener = _LISTENER.get()
    if listener is not None:
        listener(n, seconds)
