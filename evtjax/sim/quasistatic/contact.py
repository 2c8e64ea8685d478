"""Contact search: the physics outline on the device (padded, all of it data, so that one compile
serves every object) and a round finger's two nearest walls on it, searched around the last
contact's segment (nearest segment points, so vertices and curved polylines need no special
case; a finger in a concave corner has a second wall)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.sim.quasistatic.twists import WarmStart
from evtjax.sim.scene import Scene


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DeviceOutline:
    """The physics outline for contact search (device side, all of it data, so that one compile
    serves every object).

    vertices, edges: (V, 2) m, each segment's start and its vector to the next vertex, padded to
    a multiple of _OUTLINE_ROWS rows (never searched). inv_length2: (V,) 1/m^2. starts, lengths:
    (V,) m, arc length at each vertex, segment lengths. perimeter: () m. count: () int32, the
    segments that are the outline's.
    """

    vertices: jax.Array
    edges: jax.Array
    inv_length2: jax.Array
    starts: jax.Array
    lengths: jax.Array
    perimeter: jax.Array
    count: jax.Array


# Segments searched on each side of the last contact's: a step moves the finger at most 1-2 mm
# along the outline, under one curved segment. An outline of up to 2 _WINDOW + 1 segments is
# searched whole.
_WINDOW = 4
# The library's outlines have 3-91 vertices: one padded shape for all of them.
_OUTLINE_ROWS = 128


def device_outline(scene: Scene) -> DeviceOutline:
    """The scene's physics outline for `find_contact`, padded to _OUTLINE_ROWS rows."""
    b = geometry.Outline(scene.outline)
    edges = np.roll(scene.outline, -1, axis=0) - scene.outline
    f32 = lambda x: jnp.asarray(geometry.repeat_last(x, _OUTLINE_ROWS), jnp.float32)  # noqa: E731
    return DeviceOutline(
        f32(scene.outline),
        f32(edges),
        f32(1.0 / np.sum(edges**2, axis=1)),
        f32(b.starts),
        f32(b.lengths),
        jnp.asarray(b.perimeter, jnp.float32),
        jnp.asarray(len(scene.outline), jnp.int32),
    )


def find_contact(
    outline: DeviceOutline, finger: jax.Array, k_prev: jax.Array, radius: float, tol: float
):
    """A round finger (centre (2,) in O, outside the outline) against the outline, searched
    around segment k_prev. Its two nearest walls: the nearest outline point and the nearest
    one at least half a radius from it (a second wall in a concave corner): points (2, 2), the
    inward normals there (2, 2) (from the finger centre to them, so vertices need no special
    case), the overlaps radius - distance (2,) m (> 0 when pushing; -inf where there is no
    second wall). Then the first point's arc length, how many separate stretches of the
    searched segments lie within tol, and the nearest segment's index."""
    n_seg = outline.count
    offsets = jnp.arange(-_WINDOW, _WINDOW + 1)
    # A short outline is searched whole, each segment once and in its cyclic order.
    lo = jnp.minimum(_WINDOW, (n_seg - 1) // 2)
    hi = jnp.minimum(_WINDOW, n_seg - 1 - lo)
    searched = (offsets >= -lo) & (offsets <= hi)
    idx = jnp.mod(k_prev + offsets, n_seg)
    a, ab = outline.vertices[idx], outline.edges[idx]
    rel = finger - a
    t = jnp.clip(jnp.sum(rel * ab, -1) * outline.inv_length2[idx], 0.0, 1.0)
    nearest = a + t[:, None] * ab  # (W, 2) each segment's nearest point
    off = finger - nearest
    d2 = jnp.where(searched, jnp.sum(off * off, -1), jnp.inf)
    j = jnp.argmin(d2)
    k = idx[j]
    far = searched & (jnp.sum((nearest - nearest[j]) ** 2, -1) > (0.5 * radius) ** 2)
    j2 = jnp.argmin(jnp.where(far, d2, jnp.inf))
    points = jnp.stack([nearest[j], nearest[j2]])
    dist = jnp.sqrt(jnp.stack([d2[j], d2[j2]]))
    normals = (points - finger) / jnp.maximum(dist, 1e-12)[:, None]
    overlaps = jnp.stack([radius - dist[0], jnp.where(jnp.any(far), radius - dist[1], -jnp.inf)])
    arc = outline.starts[k] + t[j] * outline.lengths[k]
    near = searched & (d2 <= (radius + tol) ** 2)
    runs = geometry.count_runs(near, cyclic=False)
    # On a whole outline the last searched segment is next to the first: a run over that join
    # is one stretch, counted twice above (all segments near is a single run already).
    whole = n_seg <= 2 * _WINDOW + 1
    joined = whole & near[_WINDOW - lo] & near[_WINDOW + hi] & (runs > 1)
    return points, normals, overlaps, arc, runs - joined.astype(jnp.int32), k


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Warm:
    """What a contact keeps from one step to the next: k (...) int32, the segment its search
    starts at; solved, its last twist solves (NaN while out of contact)."""

    k: jax.Array
    solved: WarmStart


def cold(k: jax.Array) -> Warm:
    """A finger's warm state before its first solve, its search starting at segment k ()."""
    t, slide = jnp.full((), jnp.nan), jnp.full(3, jnp.nan)
    return Warm(k=k, solved=WarmStart(slide=slide, t=t))


def kept_while_touching(solved: WarmStart, k: jax.Array, keep: jax.Array) -> Warm:
    """The warm state after a step: the solves carry over only where `keep` (...) (the contact
    overlapped at the step's first stage), the search starts at segment k."""
    t = jnp.where(keep, solved.t, jnp.nan)
    slide = jnp.where(keep[..., None], solved.slide, jnp.nan)
    return Warm(k=k, solved=WarmStart(slide=slide, t=t))
