"""Plane geometry in the object frame O: the one place that rotates vectors, takes 2-D cross
products, signed areas and turning angles, finds corners, tests points against a polygon,
projects points onto an outline and parametrises an outline by arc length.

Every function takes numpy or JAX arrays and answers in kind: numpy (float64, on the host) when
all its array arguments are numpy, `jax.numpy` (traceable under jit and vmap) when any is a
`jax.Array`. A caller that wants the JAX answer for host data passes `jnp.asarray(...)`.

Outlines are closed polylines (V, 2), counter-clockwise, the first vertex not repeated at the
end; "inward" is the left of the direction of travel.
"""

from __future__ import annotations

import dataclasses
import sys
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import shapely

if TYPE_CHECKING:
    import jax

# A point within this fraction of its segment's length from the segment's start is at the
# vertex (see Outline.at).
AT_VERTEX = 1e-9
# Outline samples for counting a finger's separate contacts (Outline.samples): a 5 mm finger
# within 0.2 mm of a straight edge covers about 2.8 mm of it, several samples, so a touching
# stretch is never missed.
CONTACT_SAMPLE_SPACING = 0.5e-3


def _xp(*arrays):
    # No jax.Array exists before JAX is imported, so numpy-only callers (the command line's
    # validation, the object library) never pay for importing it.
    jax = sys.modules.get("jax")
    if jax is not None and any(isinstance(a, jax.Array) for a in arrays):
        return jax.numpy
    return np


def rotate(v, angle) -> np.ndarray | jax.Array:
    """(..., 2) vectors rotated counter-clockwise by `angle` (rad, broadcast against v[..., 0])."""
    xp = _xp(v, angle)
    c, s = xp.cos(angle), xp.sin(angle)
    return xp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def left_normal(v) -> np.ndarray | jax.Array:
    """(..., 2) `v` turned 90 deg counter-clockwise: the direction 'to the left' of a ray along v."""
    return _xp(v).stack([-v[..., 1], v[..., 0]], axis=-1)


def cross(a, b) -> np.ndarray | jax.Array:
    """(...) z of the cross product of (..., 2) vectors: positive when b lies left of a."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def angle_of(v) -> np.ndarray | jax.Array:
    """(...) rad, the direction of (..., 2) vectors from +x, counter-clockwise."""
    return _xp(v).arctan2(v[..., 1], v[..., 0])


def signed_area(vertices: np.ndarray) -> float:
    """m^2 of a closed polygon (V, 2) (shoelace), positive when counter-clockwise."""
    x, y = np.asarray(vertices).T
    return float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) / 2)


def counter_clockwise(vertices: np.ndarray) -> np.ndarray:
    """The polygon (V, 2) in counter-clockwise order (reversed when it is clockwise)."""
    return vertices if signed_area(vertices) > 0 else vertices[::-1].copy()


def turning_angles(vertices, chord: int = 1) -> np.ndarray | jax.Array:
    """(V,) rad, the signed angle between the chords v[i-chord]→v[i] and v[i]→v[i+chord] of a
    closed polyline; positive turns left, which is convex for a counter-clockwise outline."""
    xp = _xp(vertices)
    into = vertices - xp.roll(vertices, chord, axis=0)
    out = xp.roll(vertices, -chord, axis=0) - vertices
    return xp.arctan2(cross(into, out), xp.sum(into * out, axis=1))


def corners(vertices, min_turn: float) -> np.ndarray | jax.Array:
    """(V,) bool: the vertices of a closed polyline where it turns by more than `min_turn` rad
    (either way). The one corner test; each caller names its threshold."""
    return _xp(vertices).abs(turning_angles(vertices)) > min_turn


def repeat_last(x, quantum: int) -> np.ndarray:
    """x (N, ...) (host) padded to the next multiple of `quantum` rows by repeating its last row:
    the shared shapes that let several objects or batch sizes run one compiled program."""
    x = np.asarray(x)
    return x[np.minimum(np.arange(quantum * -(-len(x) // quantum)), len(x) - 1)]


def point_in_polygon(points, vertices) -> np.ndarray | jax.Array:
    """(P,) bool: crossing-number (even-odd) test of points (P, 2) against a closed polygon
    (V, 2). Points exactly on an edge may fall either way."""
    xp = _xp(points, vertices)
    a, b = vertices, xp.roll(vertices, -1, axis=0)
    px, py = points[:, None, 0], points[:, None, 1]
    straddles = (a[None, :, 1] > py) != (b[None, :, 1] > py)
    dy = xp.where(b[:, 1] == a[:, 1], 1.0, b[:, 1] - a[:, 1])
    x_cross = a[None, :, 0] + (py - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / dy[None]
    return (xp.sum(straddles & (px < x_cross), axis=1) % 2) == 1


def nearest_segment(
    vertices, points
) -> tuple[np.ndarray | jax.Array, np.ndarray | jax.Array, np.ndarray | jax.Array]:
    """The outline segment nearest each point: its index k (N,), the position t (N,) in [0, 1]
    of the nearest point along it (from vertex k to k + 1) and the distance (N,) to it.
    vertices: (V, 2) closed polyline; points: (N, 2)."""
    xp = _xp(vertices, points)
    ab = xp.roll(vertices, -1, axis=0) - vertices
    rel = points[:, None, :] - vertices[None]
    # A segment of zero length (padding, sim.outcome) is its start point, not NaN.
    t = xp.clip(xp.sum(rel * ab, -1) / xp.maximum(xp.sum(ab * ab, -1), 1e-30), 0.0, 1.0)
    dist = xp.linalg.norm(rel - t[..., None] * ab, axis=-1)
    k = xp.argmin(dist, axis=1)
    rows = xp.arange(points.shape[0])
    return k, t[rows, k], dist[rows, k]


@dataclasses.dataclass(frozen=True, eq=False)
class Outline:
    """Arc-length parametrisation of a closed counter-clockwise polyline (V, 2) m (host side).

    The normal rule: on a segment the inward normal is the segment's (its direction turned
    left); at a vertex (within AT_VERTEX of its segment's length) it is the bisector of the two
    segments' normals, the middle of the vertex's normal cone. Arc lengths wrap.
    """

    vertices: np.ndarray

    @cached_property
    def lengths(self) -> np.ndarray:
        """(V,) m, the length of segment v → v + 1."""
        return np.linalg.norm(np.roll(self.vertices, -1, axis=0) - self.vertices, axis=1)

    @cached_property
    def starts(self) -> np.ndarray:
        """(V,) m, arc length at each vertex (vertex 0 at 0)."""
        return np.concatenate([[0.0], np.cumsum(self.lengths)[:-1]])

    @property
    def perimeter(self) -> float:
        return float(self.lengths.sum())

    @cached_property
    def _ring(self) -> shapely.LinearRing:
        """The outline as a shapely ring (vertex 0 first, so its arc lengths are this class's)."""
        return shapely.LinearRing(self.vertices)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest outline point of each of (N, 2) points: its arc length (N,) m, in [0,
        perimeter], and distance (N,) m; shapely's line_locate_point and distance. Vertex 0 may
        come back as 0 or as the perimeter, one point: `at` takes arc lengths modulo the
        perimeter."""
        g = shapely.points(np.asarray(points, dtype=float))
        return shapely.line_locate_point(self._ring, g), shapely.distance(self._ring, g)

    def segment_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment index k (N,) and position t (N,) in [0, 1) along it at arc lengths s (N,)."""
        s = np.mod(np.asarray(s, dtype=float), self.perimeter)
        k = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, len(self.vertices) - 1)
        return k, (s - self.starts[k]) / self.lengths[k]

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points (N, 2) m, inward unit normals (N, 2) (the rule in the class docstring) and
        segment indices (N,) at arc lengths s (N,) m."""
        k, t = self.segment_at(s)
        a = self.vertices
        ab = np.roll(a, -1, axis=0) - a
        p = a[k] + t[:, None] * ab[k]
        tangent = ab / self.lengths[:, None]
        inward = left_normal(tangent)
        at_vertex = np.isclose(t, 0.0, atol=AT_VERTEX)
        n = np.where(at_vertex[:, None], inward[k] + inward[k - 1], inward[k])
        return p, n / np.linalg.norm(n, axis=1, keepdims=True), k

    def samples(self, spacing: float = CONTACT_SAMPLE_SPACING) -> np.ndarray:
        """(K, 2) m points along the outline, `spacing` apart in arc length, in order."""
        point, _, _ = self.at(np.arange(0.0, self.perimeter, spacing))
        return point


def touching_stretches(centres, samples, radius: float, tol) -> np.ndarray | jax.Array:
    """(...) int32: how many separate stretches of an outline (samples (K, 2) in order around
    it) a disk of `radius` at each of centres (..., 2) comes within `tol` of. Stretches are
    separate when an untouched one lies between them, so a finger in a concave corner touches
    two (both walls, not the corner) and one near a convex corner or a curve touches one."""
    # Squared distances against (radius + tol)^2: a norm over a last axis of 2 cost most of a
    # single_push chunk's contact sampling.
    diff = samples - centres[..., None, :]
    return count_runs(diff[..., 0] ** 2 + diff[..., 1] ** 2 <= (radius + tol) ** 2)


def count_runs(near, cyclic: bool = True) -> np.ndarray | jax.Array:
    """(...) int32: how many separate runs of True the sequences near (..., K) hold; a cyclic
    one that is all True holds one."""
    xp = _xp(near)
    if cyclic:
        before = xp.roll(near, 1, axis=-1)
    else:
        before = xp.concatenate([xp.zeros_like(near[..., :1]), near[..., :-1]], axis=-1)
    starts = xp.sum(near & ~before, axis=-1)
    if cyclic:
        starts = xp.where(xp.all(near, axis=-1), 1, starts)
    return starts.astype(xp.int32)
