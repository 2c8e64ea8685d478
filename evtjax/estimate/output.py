"""Estimates as JSON: points in mm, directions in degrees, a region's outline."""

from __future__ import annotations

import math

import numpy as np

from evtjax import region
from evtjax.types import Region, RegionGrid


def json_mm(value) -> list:
    """m (a point (2,) or points (N, 2)) as nested lists in mm, rounded to 1 um, for JSON."""
    return np.round(np.asarray(value, dtype=float) * 1e3, 3).tolist()


def json_deg(direction) -> float:
    """A direction (2,) as degrees from +x, counter-clockwise, for JSON."""
    return round(math.degrees(math.atan2(float(direction[1]), float(direction[0]))), 3)


def region_outline_mm(grid: RegionGrid, a_com: Region) -> list[list[float]]:
    """The outer boundary of a region's set cells (the largest piece) as [x, y] mm points."""
    geometry = region.to_polygon(grid, a_com)
    if geometry.is_empty:
        return []
    piece = max(getattr(geometry, "geoms", [geometry]), key=lambda g: g.area)
    ring = np.asarray(piece.simplify(0.0).exterior.coords)[:-1]
    return [[round(x * 1e3, 3), round(y * 1e3, 3)] for x, y in ring]
