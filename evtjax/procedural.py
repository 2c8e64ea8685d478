"""Procedural objects: random outlines of the library's four categories and sizes, built as
ObjectSpecs through the asset parser (so they pass the same validation as a TOML file). They are
the training objects of the learned estimator (estimate.pushnet_train) and never the library's.

Each draw is a pure function of its key: the key seeds numpy's generator, because shapely does
the geometry on the host (and a JAX draw per outline size would compile anew).
"""

from __future__ import annotations

import math
from pathlib import Path

import jax
import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Point, Polygon, box

from evtjax import geometry
from evtjax.errors import EvtjaxError
from evtjax.objects import CATEGORIES, ObjectSpec, parse_object

# Half the library's hull diameters span 55-100 mm (hexagon and c-ring to triangle): the
# outlines' mean radius is drawn over about that range.
RADIUS_MM = (40.0, 80.0)
# Samples per full turn of a curved outline: a 3 deg step, as the asset loader samples arcs.
CURVE_SAMPLES = 120
_TRIES = 20


def _rng(key: jax.Array) -> np.random.Generator:
    return np.random.default_rng(np.asarray(jax.random.bits(key, (4,), np.uint32)))


def _convex_polygon(rng, radius) -> Polygon:
    # 3-8 vertices at sorted angles U(0, 2 pi), radii U(0.7, 1.2) x radius: their hull.
    n = int(rng.integers(3, 9))
    angle = np.sort(rng.uniform(0, 2 * math.pi, n))
    r = radius * rng.uniform(0.7, 1.2, n)
    return Polygon(np.stack([r * np.cos(angle), r * np.sin(angle)], 1)).convex_hull


def _convex_curved(rng, radius) -> Polygon:
    # A superellipse |x/a|^p + |y/b|^p = 1, p ~ U(2, 4) (ellipse to rounded box), b/a ~ U(0.5, 1).
    p = rng.uniform(2.0, 4.0)
    a, b = radius, radius * rng.uniform(0.5, 1.0)
    t = 2 * math.pi * np.arange(CURVE_SAMPLES) / CURVE_SAMPLES
    c, s = np.cos(t), np.sin(t)
    x = a * np.sign(c) * np.abs(c) ** (2 / p)
    y = b * np.sign(s) * np.abs(s) ** (2 / p)
    return Polygon(np.stack([x, y], 1))


def _concave_polygon(rng, radius) -> Polygon:
    # L, T or U-like: a bar plus one or two legs, widths U(0.3, 0.5) x radius.
    w = radius * rng.uniform(0.3, 0.5)
    bar = box(-radius, -w / 2, radius, w / 2)
    shape = bar
    for _ in range(int(rng.integers(1, 3))):
        x = rng.uniform(-radius + w / 2, radius - w / 2)
        length = radius * rng.uniform(0.6, 1.2) * rng.choice([-1.0, 1.0])
        leg = box(x - w / 2, min(0.0, length), x + w / 2, max(0.0, length))
        shape = shape.union(leg)
    return shape


def _concave_curved(rng, radius) -> Polygon:
    # A crescent (a disk less an offset disk) or a C ring (an annulus less a wedge).
    disk = Point(0, 0).buffer(radius, quad_segs=CURVE_SAMPLES // 4)
    if rng.uniform() < 0.5:
        r2 = radius * rng.uniform(0.7, 0.95)
        offset = radius * rng.uniform(0.35, 0.6)
        return disk.difference(Point(offset, 0).buffer(r2, quad_segs=CURVE_SAMPLES // 4))
    inner = Point(0, 0).buffer(radius * rng.uniform(0.45, 0.65), quad_segs=CURVE_SAMPLES // 4)
    half = math.radians(rng.uniform(25, 50))
    spread = 2 * radius * math.tan(half)
    wedge = Polygon([(0, 0), (2 * radius, -spread), (2 * radius, spread)])
    return disk.difference(inner).difference(wedge)


_SHAPES = {
    "convex_polygonal": _convex_polygon,
    "convex_curved": _convex_curved,
    "concave_polygonal": _concave_polygon,
    "concave_curved": _concave_curved,
}


def _raw(name: str, category: str, shape: Polygon) -> dict:
    """The asset table of an outline (mm): line edges for polygons, one polyline when curved."""
    ring = np.asarray(shapely.set_precision(shape, 0.01).exterior.coords)[:-1]
    ring = geometry.counter_clockwise(ring)
    if category.endswith("polygonal"):
        edges = [{"kind": "line", "from_mm": p.tolist()} for p in ring]
    else:
        edges = [{"kind": "polyline", "from_mm": ring[0].tolist(), "points_mm": ring[1:].tolist()}]
    return {
        "name": name,
        "category": category,
        "thickness_mm": 15.0,
        "shell_mass_g": 100.0,
        "edges": edges,
    }


def random_object(key: jax.Array, category: str, name: str = "procedural") -> ObjectSpec:
    """One outline of `category`: mean radius U(RADIUS_MM) mm, a random rotation, no lead
    blocks. Draws that the parser refuses (too thin, not one piece) are drawn again."""
    if category not in CATEGORIES:
        raise EvtjaxError(f"category: expected one of {', '.join(CATEGORIES)}, got {category!r}")
    rng = _rng(key)
    for _ in range(_TRIES):
        radius = rng.uniform(*RADIUS_MM)
        shape = _SHAPES[category](rng, radius)
        shape = affinity.rotate(shape, rng.uniform(0, 360), origin=(0, 0))
        if not isinstance(shape, Polygon) or not shape.is_valid or shape.area < 1e3:
            continue
        if category.startswith("concave") and shape.area > 0.95 * shape.convex_hull.area:
            continue
        try:
            return parse_object(_raw(name, category, shape), Path(f"<procedural {name}>"))
        except EvtjaxError:
            continue
    raise EvtjaxError(f"procedural {category}: no valid outline in {_TRIES} draws")


def random_objects(key: jax.Array, n: int) -> list[ObjectSpec]:
    """n objects, the categories in turn, each from its own key (folded with its index)."""
    return [
        random_object(jax.random.fold_in(key, i), CATEGORIES[i % len(CATEGORIES)], f"proc-{i}")
        for i in range(n)
    ]
