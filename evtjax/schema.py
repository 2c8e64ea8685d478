"""The schema of a study: its settable fields, the validated study, and the PRNG keys of its
chunks and drawn quantities. Experiments declare their fields with it; `evtjax.study.loading`
parses files into it and `evtjax.study.runner` runs them."""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import jax


@dataclasses.dataclass(frozen=True)
class Field:
    """One settable key of a study file.

    kind: "dist" (a number, {uniform = [lo, hi]} or {grid = [v, ...]}, drawn per trial),
    "number", "int", "choice" (one of `choices`), "choices" (a list of them), "bool", "path" (a
    file, relative to the study file or absolute; parsed to the absolute path as a string).
    lo/hi bound every number the field can take (inclusive; lo exclusive with lo_open). A default
    of None makes the field optional: left out, its value is None.
    """

    kind: str
    default: Any
    help: str
    lo: float = -math.inf
    hi: float = math.inf
    choices: tuple = ()
    lo_open: bool = False

    def contains(self, value: float) -> bool:
        return (self.lo < value if self.lo_open else self.lo <= value) and value <= self.hi

    @property
    def range_text(self) -> str:
        """'[0, 50]', '(0, 1000]'."""
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]"


@dataclasses.dataclass(frozen=True)
class Study:
    """A validated study. `values` maps "section.key" to the parsed value of every field (defaults
    filled in); distributions are ("const", v), ("uniform", lo, hi) or ("grid", (v, ...))."""

    path: Path
    text_hash: str
    name: str
    experiment: str
    objects: tuple[str, ...]
    trials: int
    chunk_size: int
    seed: int
    values: Mapping[str, Any]
    part: bool = False  # one part of a suite file: it runs into DIR/<name>/
    chunk_size_requested: int | None = None  # the file's chunk_size, before clipping to trials

    @property
    def chunks_per_object(self) -> int:
        return math.ceil(self.trials / self.chunk_size)

    @property
    def n_chunks(self) -> int:
        return self.chunks_per_object * len(self.objects)

    def chunk_object(self, chunk: int) -> str:
        return self.objects[chunk // self.chunks_per_object]

    def chunk_trials(self, chunk: int) -> np.ndarray:
        """Indices, within the chunk's object, of the chunk's real (not padding) trials."""
        start = (chunk % self.chunks_per_object) * self.chunk_size
        return np.arange(start, min(start + self.chunk_size, self.trials))

    def grid_params(self) -> list[str]:
        return [k for k, v in self.values.items() if isinstance(v, tuple) and v[0] == "grid"]


def column_name(field: str) -> str:
    """The results column of a study field, also its key among a chunk's sampled parameters:
    "true.mu_p" → "true_mu_p". The one rule that ties the two names."""
    return field.replace(".", "_")


def param_key(chunk_key: jax.Array, name: str) -> jax.Array:
    """A key of its own for every drawn quantity, stable across runs and Python versions."""
    import jax  # here, not above: the command line reads the fields without JAX

    return jax.random.fold_in(chunk_key, zlib.crc32(name.encode()))


def chunk_key(study: Study, chunk: int) -> jax.Array:
    import jax

    return jax.random.fold_in(jax.random.key(study.seed), chunk)


# The formats a figure can be written in, named by its file's suffix.
FIGURE_FORMATS = ("png", "svg", "pdf")

# The [report] section, which every experiment takes: how the study's report is written, not
# what it runs (so it changes no result).
REPORT_FIELDS = {
    "report.format": Field(
        "choices",
        "png",
        "the format(s) of the report's figures, each written as NAME.<format>: png (raster), "
        "svg (vector, for web pages) or pdf (vector, for print); report.md links the first",
        choices=FIGURE_FORMATS,
    ),
}
