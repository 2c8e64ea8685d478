"""The CoM region A_CoM as a conservative raster in the object frame O (Alg. 1, Sec. III-E).

A region is a bit-packed mask on an N x N grid of closed square cells (types.RegionGrid,
types.Region). It is an *outer* raster: a cell is set when the exact kept set touches the cell's
closed square, so the exact region always lies inside the raster region, and a containment failure
in a study is never a discretisation artefact.

Every set operation here builds its raster row by row from the row's kept interval, worked out
analytically: within row j (the strip j <= v <= j + 1 in cell units) the cells touched by a convex
set S are exactly those meeting the u-projection of S ∩ strip, one run of cells. That projection is
the hull of S's chords at the strip's two edges and of S's vertices inside the strip (for a
polygon: of its edges clipped to the strip). Each row's
uint32 words are then built from the run's two ends, with no per-cell arithmetic
(../shared/notes/region-bench.md says why that matters). Every kept set is widened by TOL_CELLS
before it is rasterised, so float32 rounding can only add cells, never drop a touching one.

Areas, centroids and second moments come from per-word popcounts summed per row; the fused
`area_in_half_plane`, `area_in_band` and `area_in_either_half_plane` score a cut without writing a
region.

All device functions are jit-compiled and take the grid as an argument (its n is static), so they
vmap over a batch of regions, of cuts, or of grids with the same n.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.errors import input_error
from evtjax.types import Region, RegionGrid

if TYPE_CHECKING:
    import shapely

# Every kept set is widened by this much (cell units, distance) before rasterising. float32
# rounding in O (|x| < 0.3 m, h > 0.1 mm) and in cell units (|u| < 2048) stays below 1e-4 cells.
TOL_CELLS = 1e-3
# A line with |a| below this (a, b its unit normal in cell units) is horizontal: the u term it
# drops is under FLAT_A * 2048 cells, well inside TOL_CELLS.
FLAT_A = 1e-7
# Two lines meeting at less than asin(PARALLEL_DET) (0.6 deg) have an ill-conditioned crossing;
# rows of their intersection fall back to the intersection of the two lines' own runs, which is
# conservative and at worst keeps a few extra cells in the rows next to the crossing.
PARALLEL_DET = 1e-2
# A computed crossing of two lines is trusted to this many cells (its rounding error is below
# 4e-3 cells when |det| >= PARALLEL_DET).
APEX_MARGIN_CELLS = 5e-2

_ALL_ONES = np.uint32(0xFFFFFFFF)
# Bit m of a bit's index within its word is set exactly for the bits selected by _INDEX_MASKS[m]:
# popcounts of masked words give sums of bit indices without unpacking.
_INDEX_MASKS = np.array([0xAAAAAAAA, 0xCCCCCCCC, 0xF0F0F0F0, 0xFF00FF00, 0xFFFF0000], np.uint32)


# ---------------------------------------------------------------------------------------------
# Grid


def make_grid(
    hulls: Sequence[np.ndarray], n: int = 256, margin_cells: int = 2
) -> tuple[RegionGrid, ...]:
    """One RegionGrid per hull, all with the same n and cell size h (host side).

    hulls: sequence of (H, 2) m arrays, each object's hull in its own frame O (a study may hold
        several objects). h follows from the largest bounding-box side among them, so that it
        spans n - 2 margin_cells cells; each grid is centred on its own hull's bounding box.
    n: cells per side, a positive multiple of 32.
    margin_cells: empty cells kept on each side of the largest box (>= 1), so that the cells
        that touch a hull's outline from outside are inside the grid.
    Returns a tuple of grids in the order of `hulls`; stack them with
    `jax.tree.map(lambda *a: jnp.stack(a), *grids)` to vmap over objects.
    """
    if not isinstance(n, int | np.integer) or n < 32 or n % 32:
        raise input_error("region grid", "n", "a positive multiple of 32", n)
    if not isinstance(margin_cells, int | np.integer) or not 1 <= margin_cells < n // 4:
        raise input_error(
            "region grid", "margin_cells", f"an integer in [1, {n // 4})", margin_cells
        )
    boxes = []
    for k, hull in enumerate(hulls):
        hull = np.asarray(hull, dtype=float)
        if hull.ndim != 2 or hull.shape[0] < 3 or hull.shape[1] != 2 or not np.isfinite(hull).all():
            raise input_error("region grid", f"hulls[{k}]", "an (H >= 3, 2) array of finite metres")
        lo, hi = hull.min(axis=0), hull.max(axis=0)
        if not (hi - lo > 0).all():
            raise input_error("region grid", f"hulls[{k}]", "a hull with positive width and height")
        boxes.append((lo, hi))
    if not boxes:
        raise input_error("region grid", "hulls", "at least one hull")
    side = max(float(np.max(hi - lo)) for lo, hi in boxes)
    h = side / (n - 2 * margin_cells)
    grids = []
    for lo, hi in boxes:
        origin = 0.5 * (lo + hi) - 0.5 * n * h
        grids.append(RegionGrid(jnp.asarray(origin, jnp.float32), jnp.asarray(h, jnp.float32), n))
    return tuple(grids)


@jax.jit
def cell_centres(grid: RegionGrid) -> jax.Array:
    """(N, N, 2) m, the centre of cell (j, i) at [j, i]."""
    c = (jnp.arange(grid.n, dtype=jnp.float32) + 0.5) * grid.h
    x, y = jnp.meshgrid(grid.origin[0] + c, grid.origin[1] + c, indexing="xy")
    return jnp.stack([x, y], axis=-1)


# ---------------------------------------------------------------------------------------------
# Rows: chords, runs, words (all in cell units: u = (x - x0) / h, v = (y - y0) / h)


def _big(n: int) -> float:
    """A cell coordinate far outside the grid, standing in for +-inf (no NaN from inf - inf)."""
    return 4.0 * n + 64.0


def _unit(direction: jax.Array) -> jax.Array:
    """(2,) unit vector along direction; zero stays zero (its half-plane then keeps everything)."""
    length = jnp.linalg.norm(direction)
    return jnp.where(length > 0, direction / jnp.where(length > 0, length, 1.0), 0.0)


def _line(p: jax.Array, d: jax.Array, side) -> tuple[jax.Array, ...]:
    """Coefficients of the widened half-plane a u + b v + c >= 0, (a, b) unit (or zero).

    p: (2,) cell units, a point of the line. d: (2,) unit direction. side: +1 keeps the left
    (counter-clockwise) side, d x (q - p) >= 0; -1 the right side.
    Returns (a, b, c, 1 / a, flat): flat marks a horizontal line (|a| < FLAT_A). They are
    materialised once per line (optimization_barrier), so that XLA does not recompute the
    reciprocal inside every row's loop.
    """
    a = -side * d[1]
    b = side * d[0]
    c = side * (d[1] * p[0] - d[0] * p[1]) + TOL_CELLS
    flat = jnp.abs(a) < FLAT_A
    inv_a = 1.0 / jnp.where(flat, 1.0, a)
    return jax.lax.optimization_barrier((a, b, c, inv_a, flat))


def _chords(line: tuple[jax.Array, ...], v: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """The interval [lo, hi] of u kept by the line's half-plane at heights v (any shape).

    Returns lo, hi (float, +-_big(n) for unbounded ends); an empty chord is (big, -big), which
    min/max of hulls ignore. The bound -(b v + c) / a is taken through the reciprocal: its
    relative error moves the bound by less than |b v + c| * 2^-23 / |a| cells, which is a
    residual error (distance from the line) of under 1e-4 cells, inside TOL_CELLS.
    """
    a, b, c, inv_a, flat = line
    big = _big(n)
    r = b * v + c
    bound = jnp.clip(-r * inv_a, -big, big)
    keep_all = r >= 0
    lo = jnp.where(flat, jnp.where(keep_all, -big, big), jnp.where(a > 0, bound, -big))
    hi = jnp.where(flat, jnp.where(keep_all, big, -big), jnp.where(a > 0, big, bound))
    return lo, hi


def _meet(lo1, hi1, lo2, hi2, n: int) -> tuple[jax.Array, jax.Array]:
    """Intersection of intervals, with empty results in the canonical (big, -big) form."""
    big = _big(n)
    lo, hi = jnp.maximum(lo1, lo2), jnp.minimum(hi1, hi2)
    empty = lo > hi
    return jnp.where(empty, big, lo), jnp.where(empty, -big, hi)


def _row_hull(lo_edges: jax.Array, hi_edges: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(N,) u-hull of each row's chords at its lower (v = j) and upper (v = j + 1) edges.

    lo_edges, hi_edges: (N + 1,) chords at the row edges v = 0..N.
    """
    return (
        jnp.minimum(lo_edges[:-1], lo_edges[1:]),
        jnp.maximum(hi_edges[:-1], hi_edges[1:]),
    )


def _runs(umin: jax.Array, umax: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """(N,) int32 run [first, end) of cells i whose closed square [i, i + 1] meets [umin, umax]."""
    umin = jnp.clip(umin, -2.0, n + 2.0)
    umax = jnp.clip(umax, -2.0, n + 2.0)
    first = jnp.clip(jnp.ceil(umin).astype(jnp.int32) - 1, 0, n)
    end = jnp.clip(jnp.floor(umax).astype(jnp.int32) + 1, 0, n)
    return first, end


def _run_words(first: jax.Array, end: jax.Array, n: int) -> jax.Array:
    """(N, N // 32) uint32 rows holding the runs [first, end) (an empty run when end <= first).

    Word k starting at bit s = 32 k keeps bits >= first - s (ones << max(first - s, 0)) and
    bits < end - s (ones >> max(s + 32 - end, 0)). XLA defines a shift by 32 or more as 0
    (lax.shift_left / shift_right_logical), which is what a word outside the run needs.
    """
    # The runs are materialised before the words are built: fused, XLA would recompute each
    # row's run once per word.
    first, end = jax.lax.optimization_barrier((first, end))
    word_start = jnp.arange(n // 32, dtype=jnp.int32) * 32
    keep_from = jnp.maximum(first[:, None] - word_start, 0).astype(jnp.uint32)
    drop_from = jnp.maximum(word_start + 32 - end[:, None], 0).astype(jnp.uint32)
    ones = jnp.uint32(_ALL_ONES)
    return jax.lax.shift_left(ones, keep_from) & jax.lax.shift_right_logical(ones, drop_from)


def _row_edges(n: int) -> jax.Array:
    return jnp.arange(n + 1, dtype=jnp.float32)


def _to_cells(grid: RegionGrid, point: jax.Array) -> jax.Array:
    return (point - grid.origin) / grid.h


def _half_plane_runs(grid: RegionGrid, point, direction, side) -> tuple[jax.Array, jax.Array]:
    """(N,) int32 runs [first, end) per row of the closed half-plane (exact: no vertices).

    The kept u at height v is bounded by U(v) = -(b v + c) / a, from below when a > 0 and from
    above when a < 0. U is linear, so a row's run reaches U at the row edge (v = j or j + 1)
    that keeps more: one bound per row, the hot path of every cut and push score.
    """
    n = grid.n
    a, b, c, inv_a, flat = _line(_to_cells(grid, point), _unit(direction), side)
    rows = jnp.arange(n, dtype=jnp.float32)
    falling = b * inv_a > 0  # U decreases with v
    at_upper_edge = jnp.where(falling == (a > 0), 1.0, 0.0)
    u = jnp.clip(-(b * (rows + at_upper_edge) + c) * inv_a, -2.0, n + 2.0)
    first = jnp.where(a > 0, jnp.ceil(u).astype(jnp.int32) - 1, 0)
    end = jnp.where(a > 0, n, jnp.floor(u).astype(jnp.int32) + 1)
    # A horizontal line keeps a whole row or none of it, by the row edge on its kept side.
    keep_row = b * (rows + jnp.where(b > 0, 1.0, 0.0)) + c >= 0
    first = jnp.where(flat, jnp.where(keep_row, 0, n), first)
    end = jnp.where(flat, jnp.where(keep_row, n, 0), end)
    return jnp.clip(first, 0, n), jnp.clip(end, 0, n)


def _half_plane_words(grid: RegionGrid, point, direction, side) -> jax.Array:
    return _run_words(*_half_plane_runs(grid, point, direction, side), grid.n)


def _two_line_rows(grid: RegionGrid, p1, d1, s1, p2, d2, s2) -> tuple[jax.Array, jax.Array]:
    """(N,) u-hull per row of the intersection of two closed half-planes.

    Exact: hull of the intersected chords at the row edges and the lines' crossing when it lies
    in the row. Near-parallel lines fall back to the intersection of each line's own row hull.
    """
    n = grid.n
    v = _row_edges(n)
    u1, u2 = _unit(d1), _unit(d2)
    lo1, hi1 = _chords(_line(_to_cells(grid, p1), u1, s1), v, n)
    lo2, hi2 = _chords(_line(_to_cells(grid, p2), u2, s2), v, n)
    umin, umax = _row_hull(*_meet(lo1, hi1, lo2, hi2, n))

    # The crossing p1 + t d1, from the base points' offset (small for bands and wedges) rather
    # than from the lines' offsets from the grid origin, which are large and lose digits.
    det = geometry.cross(u1, u2)
    conditioned = jnp.abs(det) >= PARALLEL_DET
    offset = (p2 - p1) / grid.h
    t = geometry.cross(offset, u2) / jnp.where(conditioned, det, 1.0)
    apex = _to_cells(grid, p1) + t * u1
    rows = jnp.arange(n, dtype=jnp.float32)
    in_row = (
        conditioned
        & (apex[1] >= rows - APEX_MARGIN_CELLS)
        & (apex[1] <= rows + 1 + APEX_MARGIN_CELLS)
    )
    umin = jnp.where(in_row, jnp.minimum(umin, apex[0] - APEX_MARGIN_CELLS), umin)
    umax = jnp.where(in_row, jnp.maximum(umax, apex[0] + APEX_MARGIN_CELLS), umax)

    fmin, fmax = _meet(*_row_hull(lo1, hi1), *_row_hull(lo2, hi2), n)
    return jnp.where(conditioned, umin, fmin), jnp.where(conditioned, umax, fmax)


def _rows_to_words(grid: RegionGrid, umin: jax.Array, umax: jax.Array) -> jax.Array:
    return _run_words(*_runs(umin, umax, grid.n), grid.n)


# ---------------------------------------------------------------------------------------------
# Constructors


@jax.jit
def full(grid: RegionGrid) -> Region:
    """Every cell set."""
    return Region(jnp.full((grid.n, grid.words), _ALL_ONES, jnp.uint32))


@jax.jit
def empty(grid: RegionGrid) -> Region:
    """No cell set."""
    return Region(jnp.zeros((grid.n, grid.words), jnp.uint32))


@jax.jit
def half_plane(grid: RegionGrid, point: jax.Array, direction: jax.Array, side) -> Region:
    """The closed half-plane on one side of the line through `point` along `direction`.

    point: (2,) m in O. direction: (2,) (any length; zero keeps everything).
    side: () +1 keeps the left (counter-clockwise) side, the points c with moment
        m = (point - c) x direction >= 0 (docs/theory.md); -1 keeps the right side.
    """
    return Region(_half_plane_words(grid, point, direction, side))


@jax.jit
def band(
    grid: RegionGrid,
    p_left: jax.Array,
    d_left: jax.Array,
    p_right: jax.Array,
    d_right: jax.Array,
) -> Region:
    """The band between two rays' lines: right of the left ray's line and left of the right
    ray's line, closed (C_p and +C_n of docs/theory.md, rays from two base points).

    p_left, p_right: (2,) m, base points. d_left, d_right: (2,) directions.
    """
    rows = _two_line_rows(grid, p_left, d_left, -1.0, p_right, d_right, 1.0)
    return Region(_rows_to_words(grid, *rows))


@jax.jit
def wedge(grid: RegionGrid, apex: jax.Array, d_right: jax.Array, d_left: jax.Array) -> Region:
    """The closed wedge swept counter-clockwise from the ray along d_right to the ray along
    d_left, both from `apex` (a friction cone, or the cone of normals [ñ_r, ñ_l]).

    apex: (2,) m. d_right, d_left: (2,) directions. A wedge wider than pi is the union of the two
    half-planes.
    """
    rows = _two_line_rows(grid, apex, d_right, 1.0, apex, d_left, -1.0)
    convex = geometry.cross(d_right, d_left) >= 0
    left_of_right = _half_plane_words(grid, apex, d_right, 1.0)
    right_of_left = _half_plane_words(grid, apex, d_left, -1.0)
    return Region(jnp.where(convex, _rows_to_words(grid, *rows), left_of_right | right_of_left))


@jax.jit
def from_convex_polygon(grid: RegionGrid, vertices: jax.Array) -> Region:
    """The closed polygon with these vertices (A_CoM's initial value: the hull).

    vertices: (V, 2) m in O, either orientation, not repeated at the end (repeated vertices are
    allowed, so hulls of different sizes can be padded to one V for vmap). Exact for a convex
    polygon; for any other simple polygon each row keeps the hull of its cells (conservative).

    Per row, the polygon's u-extent inside the strip is that of its edges clipped to the strip,
    so no edge direction is ever normalised (short or repeated edges cost nothing). The strip is
    widened by TOL_CELLS, which also absorbs the rounding of near-horizontal edges' crossings.
    """
    n = grid.n
    p = _to_cells(grid, vertices)
    q = jnp.roll(p, -1, axis=0)
    dv = q[:, 1] - p[:, 1]
    rows = jnp.arange(n, dtype=jnp.float32)[:, None]
    v0, v1 = rows - TOL_CELLS, rows + 1 + TOL_CELLS
    flat = jnp.abs(dv) < 1e-6
    safe = jnp.where(flat, 1.0, dv)
    t_a, t_b = (v0 - p[:, 1]) / safe, (v1 - p[:, 1]) / safe
    flat_in = (p[:, 1] >= v0) & (p[:, 1] <= v1)
    t_lo = jnp.where(flat, jnp.where(flat_in, 0.0, 1.0), jnp.maximum(jnp.minimum(t_a, t_b), 0.0))
    t_hi = jnp.where(flat, jnp.where(flat_in, 1.0, 0.0), jnp.minimum(jnp.maximum(t_a, t_b), 1.0))
    hit = t_lo <= t_hi
    du = q[:, 0] - p[:, 0]
    u_lo, u_hi = p[:, 0] + t_lo * du, p[:, 0] + t_hi * du
    big = _big(n)
    umin = jnp.where(hit, jnp.minimum(u_lo, u_hi), big).min(axis=1) - TOL_CELLS
    umax = jnp.where(hit, jnp.maximum(u_lo, u_hi), -big).max(axis=1) + TOL_CELLS
    return Region(_rows_to_words(grid, umin, umax))


@jax.jit
def from_mask(mask: jax.Array) -> Region:
    """Packs a bool (N, N) mask, [j, i] = cell (row j, column i), into a Region."""
    n = mask.shape[0]
    bits = mask.reshape(n, n // 32, 32).astype(jnp.uint32)
    return Region(jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32))


# ---------------------------------------------------------------------------------------------
# Set operations and queries


@jax.jit
def intersect(a: Region, b: Region) -> Region:
    """Cells set in both (the raster of an intersection stays conservative)."""
    return Region(a.bits & b.bits)


@jax.jit
def union(a: Region, b: Region) -> Region:
    """Cells set in either."""
    return Region(a.bits | b.bits)


def _popcount(words: jax.Array) -> jax.Array:
    return jax.lax.population_count(words).astype(jnp.int32)


@jax.jit
def area(grid: RegionGrid, region: Region) -> jax.Array:
    """() m^2, the area of the set cells."""
    return jnp.sum(_popcount(region.bits)).astype(jnp.float32) * grid.h**2


@jax.jit
def word_prefix(region: Region) -> jax.Array:
    """(N, N // 32 + 1) int32: set cells in each row before each word boundary. With it, the
    cells of a row in any run [first, end) cost two word lookups and two popcounts, so a push
    score never builds a mask (compute it once per region, share it across candidates)."""
    counts = _popcount(region.bits)
    return jnp.concatenate(
        [jnp.zeros((counts.shape[0], 1), jnp.int32), jnp.cumsum(counts, axis=1)], axis=1
    )


def _cells_before(bits: jax.Array, prefix: jax.Array, col: jax.Array) -> jax.Array:
    """(N,) int32: set cells of row j in columns < col[j] (0 <= col <= N)."""
    k = col // 32
    word = jnp.take_along_axis(bits, jnp.clip(k, 0, bits.shape[1] - 1)[:, None], axis=1)[:, 0]
    below = jax.lax.shift_left(jnp.uint32(1), (col % 32).astype(jnp.uint32)) - jnp.uint32(1)
    return jnp.take_along_axis(prefix, k[:, None], axis=1)[:, 0] + _popcount(word & below)


def _run_area(grid: RegionGrid, region: Region, prefix, first, end) -> jax.Array:
    if prefix is None:
        prefix = word_prefix(region)
    inside = _cells_before(region.bits, prefix, end) - _cells_before(region.bits, prefix, first)
    count = jnp.sum(jnp.where(end > first, inside, 0))
    return count.astype(jnp.float32) * grid.h**2


@jax.jit
def area_in_half_plane(
    grid: RegionGrid, region: Region, point: jax.Array, direction: jax.Array, side, prefix=None
) -> jax.Array:
    """() m^2, area(intersect(region, half_plane(grid, point, direction, side))), fused: the
    half-plane's run per row is counted against the region's `word_prefix` (computed here when
    not given) without building words (push scores)."""
    first, end = _half_plane_runs(grid, point, direction, side)
    return _run_area(grid, region, prefix, first, end)


@jax.jit
def area_in_band(
    grid: RegionGrid,
    region: Region,
    p_left: jax.Array,
    d_left: jax.Array,
    p_right: jax.Array,
    d_right: jax.Array,
    prefix=None,
) -> jax.Array:
    """() m^2, area(intersect(region, band(grid, p_left, d_left, p_right, d_right))), fused."""
    umin, umax = _two_line_rows(grid, p_left, d_left, -1.0, p_right, d_right, 1.0)
    first, end = _runs(umin, umax, grid.n)
    return _run_area(grid, region, prefix, first, end)


@jax.jit
def area_in_either_half_plane(
    grid: RegionGrid,
    region: Region,
    prefix: jax.Array,
    p1: jax.Array,
    d1: jax.Array,
    p2: jax.Array,
    d2: jax.Array,
    side,
) -> jax.Array:
    """() m^2, area(intersect(region, union(half_plane(grid, p1, d1, side), half_plane(grid,
    p2, d2, side)))), fused: the cells of the same two runs per row that `half_plane` sets,
    counted by inclusion and exclusion (each half-plane is one run per row, so is their
    intersection). prefix: the region's `word_prefix`, shared by all candidates of a round.
    This is what the update rules of evtjax.voting keep, so a push is scored on what it cuts."""

    def count(first, end):
        inside = _cells_before(region.bits, prefix, end) - _cells_before(region.bits, prefix, first)
        return jnp.sum(jnp.where(end > first, inside, 0))

    f1, e1 = _half_plane_runs(grid, p1, d1, side)
    f2, e2 = _half_plane_runs(grid, p2, d2, side)
    cells = count(f1, e1) + count(f2, e2) - count(jnp.maximum(f1, f2), jnp.minimum(e1, e2))
    return cells.astype(jnp.float32) * grid.h**2


def _row_moments(bits: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per row j: count n_j, sum of column indices s1_j, sum of their squares s2_j, all (N,)
    int32 and exact (s2_j < N^3 / 3). Bit-index sums come from popcounts of masked words:
    a bit's index r within its word is sum_m 2^m [bit m of r], so sum r = sum_m 2^m pc(w & M_m)
    and sum r^2 = sum_{m,l} 2^(m+l) pc(w & M_m & M_l)."""
    n_words = bits.shape[-1]
    masks = jnp.asarray(_INDEX_MASKS)
    weight = jnp.asarray(2 ** np.arange(5), jnp.int32)
    count = _popcount(bits)
    r1 = jnp.sum(_popcount(bits[..., None] & masks) * weight, axis=-1)
    pair_masks = masks[:, None] & masks[None, :]
    r2 = jnp.sum(
        _popcount(bits[..., None, None] & pair_masks) * (weight[:, None] * weight[None, :]),
        axis=(-2, -1),
    )
    k = jnp.arange(n_words, dtype=jnp.int32) * 32
    s1 = jnp.sum(k * count + r1, axis=-1)
    s2 = jnp.sum(k * k * count + 2 * k * r1 + r2, axis=-1)
    return jnp.sum(count, axis=-1), s1, s2


def _moments(region: Region) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Count, mean (2,) and central second moments (xx, yy, xy) of the set cells' index
    positions (cell units, cell (j, i) at (i, j); the caller adds the half-cell and h).

    Second moments are taken about an integer point next to the mean, in exact int32 per row, so
    there is no cancellation of large sums; NaN for an empty region.
    """
    rows_n, s1, s2 = _row_moments(region.bits)
    j = jnp.arange(rows_n.shape[0], dtype=jnp.int32)
    total = jnp.sum(rows_n)
    denom = jnp.maximum(total, 1).astype(jnp.float32)
    mean_x = jnp.sum(s1).astype(jnp.float32) / denom
    mean_y = jnp.sum(j * rows_n).astype(jnp.float32) / denom
    ref_x = jnp.round(mean_x).astype(jnp.int32)
    ref_y = jnp.round(mean_y).astype(jnp.int32)
    dy = j - ref_y
    xx_rows = s2 - 2 * ref_x * s1 + ref_x * ref_x * rows_n
    yy_rows = dy * dy * rows_n
    xy_rows = dy * (s1 - ref_x * rows_n)
    off_x = mean_x - ref_x.astype(jnp.float32)
    off_y = mean_y - ref_y.astype(jnp.float32)
    xx = jnp.sum(xx_rows.astype(jnp.float32)) / denom - off_x**2
    yy = jnp.sum(yy_rows.astype(jnp.float32)) / denom - off_y**2
    xy = jnp.sum(xy_rows.astype(jnp.float32)) / denom - off_x * off_y
    nan_if_empty = jnp.where(total > 0, 1.0, jnp.nan)
    return total, jnp.stack([mean_x, mean_y]) * nan_if_empty, jnp.stack([xx, yy, xy]) * nan_if_empty


@jax.jit
def centroid(grid: RegionGrid, region: Region) -> jax.Array:
    """(2,) m, the area centroid of the set cells; NaN for an empty region."""
    _, mean, _ = _moments(region)
    return grid.origin + (mean + 0.5) * grid.h


@jax.jit
def covariance(grid: RegionGrid, region: Region) -> jax.Array:
    """(2, 2) m^2, covariance of a uniform point in the union of set cells (the cell centres'
    covariance plus h^2 / 12 per axis for the spread within a cell); NaN for an empty region."""
    _, _, (xx, yy, xy) = _moments(region)
    within = 1.0 / 12.0
    cov = jnp.array([[xx + within, xy], [xy, yy + within]])
    return cov * grid.h**2


@jax.jit
def principal_axes(grid: RegionGrid, region: Region) -> tuple[jax.Array, jax.Array]:
    """Eigen-decomposition of `covariance` (the PCA of Alg. 1, Eq. 4), in closed form.

    Returns eigenvalues (2,) m^2, ascending, and axes (2, 2): column 0 is the minor axis (the
    eigenvector of the smaller eigenvalue), column 1 the major axis, at angle phi in (-pi/2,
    pi/2] from +x (phi = 0 for an isotropic region). The minor axis has a non-negative y.
    """
    cov = covariance(grid, region)
    xx, yy, xy = cov[0, 0], cov[1, 1], cov[0, 1]
    mid = 0.5 * (xx + yy)
    radius = jnp.sqrt((0.5 * (xx - yy)) ** 2 + xy**2)
    phi = 0.5 * jnp.arctan2(2.0 * xy, xx - yy)
    c, s = jnp.cos(phi), jnp.sin(phi)
    axes = jnp.array([[-s, c], [c, s]])
    return jnp.stack([mid - radius, mid + radius]), axes


@jax.jit
def contains(grid: RegionGrid, region: Region, point: jax.Array) -> jax.Array:
    """() bool: the cell holding `point` ((2,) m) is set; False outside the grid."""
    idx = jnp.floor(_to_cells(grid, point)).astype(jnp.int32)
    inside = jnp.all((idx >= 0) & (idx < grid.n))
    i, j = jnp.clip(idx, 0, grid.n - 1)
    word = region.bits[j, i // 32]
    bit = jnp.right_shift(word, (i % 32).astype(jnp.uint32)) & jnp.uint32(1)
    return inside & (bit == 1)


@jax.jit
def to_mask(region: Region) -> jax.Array:
    """(N, N) bool, [j, i] = cell (row j = y index, column i = x index)."""
    bits = region.bits
    n = bits.shape[0]
    unpacked = jnp.right_shift(bits[..., None], jnp.arange(32, dtype=jnp.uint32)) & jnp.uint32(1)
    return unpacked.reshape(n, n).astype(bool)


# ---------------------------------------------------------------------------------------------
# Host side


def to_polygon(grid: RegionGrid, region: Region) -> shapely.Polygon | shapely.MultiPolygon:
    """Shapely geometry (m, in O) of the union of set cells, for reports (host side).

    Returns a Polygon or MultiPolygon, empty when no cell is set. One region, no batch axis.
    """
    import shapely

    mask = np.asarray(to_mask(region))
    if mask.ndim != 2:
        raise input_error("to_polygon", "region", "one region, bits (N, N // 32)", mask.shape)
    x0, y0 = (float(v) for v in np.asarray(grid.origin))
    h = float(grid.h)
    padded = np.pad(mask.astype(np.int8), ((0, 0), (1, 1)))
    step = np.diff(padded, axis=1)
    rows, starts = np.nonzero(step == 1)
    _, ends = np.nonzero(step == -1)
    boxes = shapely.box(x0 + starts * h, y0 + rows * h, x0 + ends * h, y0 + (rows + 1) * h)
    if len(boxes) == 0:
        return shapely.Polygon()
    return shapely.union_all(boxes)
