"""evtjax.region against an exact polygon reference (shapely, float64).

Random cases (fixed seeds) build the same set both ways: a random convex polygon, then a random
sequence of half-plane cuts, bands, wedges (convex and reflex) and unions with other polygons.
Checks: (1) every cell the exact set touches is set (shapely `intersects` on every cell box, and
points sampled in the exact set); (2) the raster lies inside the same expression evaluated on
operands dilated by a cell diagonal, so its area is bounded (Steiner: for one convex set of area
A and perimeter P, A + sqrt(2) h P + 2 pi h^2), and for single convex sets each row holds no more
than the cells its exact row projection touches; (3) moments equal those of the union of set
cells, centroids agree within a cell for compact regions, minor axes for elongated ones; (4) vmap
equals per-element calls; (5) no recompiles.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from evtjax import region as R
from evtjax.errors import EvtjaxError
from evtjax.objects import load_library
from evtjax.types import Region, RegionGrid

N_SMALL = 64  # most random cases: 4096 cells, so the shapely reference stays quick
N_LARGE = 256  # the study default, for a smaller number of cases
BOX_MM = 100.0  # the test grids span about 100 mm
FAR_M = 20.0  # exact half-planes are quadrilaterals this far out: exact over the grid
# Round buffers are polygons inscribed in the circle; growing the radius by 1/cos(pi / (4 * 16))
# makes the polygon contain the disc of the nominal radius.
BUFFER_QUAD_SEGS = 16
BUFFER_GROWTH = 1.0 / math.cos(math.pi / (4 * BUFFER_QUAD_SEGS))
# (2) per row, the raster may exceed the cells the exact projection touches only by the margins
# the implementation adds (region.APEX_MARGIN_CELLS for crossings, region.TOL_CELLS elsewhere).
ROW_SLACK_CELLS = R.APEX_MARGIN_CELLS + 1e-3
# (3) centroids within one cell for compact regions (4 pi A / P^2 >= COMPACT) of at least this
# many cells' area; minor axes within AXIS_TOL_DEG where the larger eigenvalue is at least
# ELONGATED times the smaller and the minor standard deviation spans AXIS_MIN_SD_CELLS cells.
CENTROID_MIN_AREA_CELLS = 50.0
COMPACT = 0.5
ELONGATED = 3.0
AXIS_TOL_DEG = 2.0
AXIS_MIN_SD_CELLS = 3.0
# Cases at N_LARGE checked cell by cell against shapely (the rest only for moments).
LARGE_CELL_CHECKS = 30
# (4) regions per vmap-versus-loop comparison.
VMAP_BATCH = 8
# (1) points sampled per case inside the exact set.
SAMPLES_PER_CASE = 400


# ---------------------------------------------------------------------------------------------
# Fixtures and the exact reference


def _square_hull(side_m: float, centre=(0.0, 0.0)) -> np.ndarray:
    s = side_m / 2
    cx, cy = centre
    return np.array([[cx - s, cy - s], [cx + s, cy - s], [cx + s, cy + s], [cx - s, cy + s]])


@pytest.fixture(scope="module")
def grid_small() -> RegionGrid:
    return R.make_grid([_square_hull(BOX_MM * 1e-3)], n=N_SMALL)[0]


@pytest.fixture(scope="module")
def grid_large() -> RegionGrid:
    return R.make_grid([_square_hull(BOX_MM * 1e-3)], n=N_LARGE)[0]


def _grid_numbers(grid: RegionGrid) -> tuple[float, float, float]:
    x0, y0 = (float(v) for v in np.asarray(grid.origin))
    return x0, y0, float(grid.h)


def _cell_boxes(grid: RegionGrid) -> np.ndarray:
    """(N * N,) shapely boxes of the closed cells, row-major ([j, i] flattened)."""
    x0, y0, h = _grid_numbers(grid)
    j, i = np.divmod(np.arange(grid.n * grid.n), grid.n)
    return shapely.box(x0 + i * h, y0 + j * h, x0 + (i + 1) * h, y0 + (j + 1) * h)


_BOXES: dict[tuple, np.ndarray] = {}


def _touched(grid: RegionGrid, geom) -> np.ndarray:
    """(N, N) bool: cells whose closed square the exact geometry touches."""
    key = (grid.n, *_grid_numbers(grid))
    if key not in _BOXES:
        _BOXES[key] = _cell_boxes(grid)
    shapely.prepare(geom)
    return shapely.intersects(geom, _BOXES[key]).reshape(grid.n, grid.n)


def _exact_half_plane(point, direction, side: float):
    p = np.asarray(point, float)
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    normal = side * np.array([-d[1], d[0]])
    quad = [
        p - FAR_M * d,
        p + FAR_M * d,
        p + FAR_M * d + FAR_M * normal,
        p - FAR_M * d + FAR_M * normal,
    ]
    return Polygon(quad)


def _exact_band(p_left, d_left, p_right, d_right):
    return _exact_half_plane(p_left, d_left, -1.0).intersection(
        _exact_half_plane(p_right, d_right, 1.0)
    )


def _exact_wedge(apex, d_right, d_left):
    a = _exact_half_plane(apex, d_right, 1.0)
    b = _exact_half_plane(apex, d_left, -1.0)
    convex = d_right[0] * d_left[1] - d_right[1] * d_left[0] >= 0
    return a.intersection(b) if convex else a.union(b)


def _moments(geom) -> tuple[float, np.ndarray, np.ndarray]:
    """Exact area, centroid (2,) and covariance (2, 2) of a polygonal geometry (Green's theorem
    over every ring, exteriors counter-clockwise and holes clockwise)."""
    polys = getattr(geom, "geoms", [geom])
    a = sx = sy = sxx = syy = sxy = 0.0
    for poly in polys:
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        poly = orient(poly, 1.0)
        for ring in [poly.exterior, *poly.interiors]:
            xy = np.asarray(ring.coords)[:-1]
            x0, y0 = xy.T
            x1, y1 = np.roll(xy, -1, axis=0).T
            cross = x0 * y1 - x1 * y0
            a += cross.sum() / 2
            sx += ((x0 + x1) * cross).sum() / 6
            sy += ((y0 + y1) * cross).sum() / 6
            sxx += ((x0**2 + x0 * x1 + x1**2) * cross).sum() / 12
            syy += ((y0**2 + y0 * y1 + y1**2) * cross).sum() / 12
            sxy += ((x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0) * cross).sum() / 24
    c = np.array([sx / a, sy / a])
    cov = np.array([[sxx / a - c[0] ** 2, sxy / a - c[0] * c[1]], [0.0, syy / a - c[1] ** 2]])
    cov[1, 0] = cov[0, 1]
    return a, c, cov


# ---------------------------------------------------------------------------------------------
# Random cases: the same expression built exactly and as a raster


def _random_convex(rng, grid: RegionGrid, radius_frac=(0.15, 0.45)) -> np.ndarray:
    x0, y0, h = _grid_numbers(grid)
    span = grid.n * h
    centre = np.array([x0, y0]) + span * rng.uniform(0.3, 0.7, 2)
    radius = span * rng.uniform(*radius_frac)
    k = rng.integers(3, 13)
    pts = centre + radius * rng.uniform(-1, 1, (k, 2)) * rng.uniform(0.2, 1.0, 2)
    # Keep it a cell inside the grid, so that every cell it touches is a grid cell.
    inner = shapely.box(x0 + h, y0 + h, x0 + span - h, y0 + span - h)
    hull = Polygon(pts).convex_hull.intersection(inner)
    if hull.geom_type != "Polygon" or hull.area < (4 * h) ** 2:
        return _random_convex(rng, grid, radius_frac)
    return np.asarray(hull.exterior.coords)[:-1]


def _random_direction(rng) -> np.ndarray:
    # A quarter of the lines run along the grid axes, where rounding decides touching cells.
    if rng.uniform() < 0.25:
        angle = rng.integers(0, 4) * math.pi / 2
    else:
        angle = rng.uniform(-math.pi, math.pi)
    return np.array([math.cos(angle), math.sin(angle)])


def _random_point(rng, grid: RegionGrid, around: np.ndarray) -> np.ndarray:
    x0, y0, h = _grid_numbers(grid)
    if rng.uniform() < 0.25:  # exactly on cell corners
        lo, hi = around.min(axis=0), around.max(axis=0)
        ij = np.round((rng.uniform(lo, hi) - [x0, y0]) / h)
        return np.array([x0, y0]) + ij * h
    return around.mean(axis=0) + rng.normal(0, 0.4, 2) * np.ptp(around, axis=0)


def _band_rays(rng, grid, around):
    """Two base points about 2 d_e apart and diverging directions, as for C_p and +C_n; a few
    exactly parallel."""
    _, _, h = _grid_numbers(grid)
    p = _random_point(rng, grid, around)
    d = _random_direction(rng)
    nrm = np.array([-d[1], d[0]])
    half_width = h * rng.uniform(0.2, 12.0)
    if rng.uniform() < 0.2:
        spread = 0.0
    else:
        spread = rng.uniform(0.02, 0.6)  # rad: |det| = sin(2 spread) stays above PARALLEL_DET

    def rot(v, a):
        c, s = math.cos(a), math.sin(a)
        return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])

    return p + half_width * nrm, rot(d, spread), p - half_width * nrm, rot(d, -spread)


def _wedge_rays(rng, grid, around):
    apex = _random_point(rng, grid, around)
    d_right = _random_direction(rng)
    opening = rng.uniform(0.03, 2 * math.pi - 0.03)
    if rng.uniform() < 0.1:
        opening = math.pi  # a half-plane
    c, s = math.cos(opening), math.sin(opening)
    d_left = np.array([c * d_right[0] - s * d_right[1], s * d_right[0] + c * d_right[1]])
    return apex, d_right, d_left


def _dilate(geom, r):
    return geom.buffer(r * BUFFER_GROWTH, quad_segs=BUFFER_QUAD_SEGS)


def _random_case(rng, grid: RegionGrid, steps: int):
    """Returns (raster Region, exact geometry, dilated geometry, list of op names)."""
    _, _, h = _grid_numbers(grid)
    r = math.sqrt(2) * h * (1 + R.APEX_MARGIN_CELLS)
    poly = _random_convex(rng, grid)
    raster = R.from_convex_polygon(grid, jnp.asarray(poly))
    exact = Polygon(poly)
    dilated = _dilate(exact, r)
    ops = []
    for _ in range(steps):
        kind = rng.choice(["half_plane", "band", "wedge", "union"], p=[0.4, 0.25, 0.25, 0.1])
        ops.append(str(kind))
        if kind == "half_plane":
            p, d = _random_point(rng, grid, poly), _random_direction(rng)
            side = float(rng.choice([-1.0, 1.0]))
            cut = R.half_plane(grid, jnp.asarray(p), jnp.asarray(d), side)
            e = _exact_half_plane(p, d, side)
        elif kind == "band":
            rays = _band_rays(rng, grid, poly)
            cut = R.band(grid, *(jnp.asarray(v) for v in rays))
            e = _exact_band(*rays)
        elif kind == "wedge":
            rays = _wedge_rays(rng, grid, poly)
            cut = R.wedge(grid, *(jnp.asarray(v) for v in rays))
            e = _exact_wedge(*rays)
        else:
            other = _random_convex(rng, grid, (0.05, 0.2))
            raster = R.union(raster, R.from_convex_polygon(grid, jnp.asarray(other)))
            exact = exact.union(Polygon(other))
            dilated = dilated.union(_dilate(Polygon(other), r))
            continue
        raster = R.intersect(raster, cut)
        exact = exact.intersection(e)
        dilated = dilated.intersection(_dilate(e, r))
    return raster, exact, dilated, ops


def _cases(grid, seed, count, max_steps):
    rng = np.random.default_rng(seed)
    return [_random_case(rng, grid, int(rng.integers(0, max_steps + 1))) for _ in range(count)]


@pytest.fixture(scope="module")
def cases_small(grid_small):
    return _cases(grid_small, seed=20261213, count=300, max_steps=4)


@pytest.fixture(scope="module")
def cases_large(grid_large):
    return _cases(grid_large, seed=7, count=150, max_steps=3)


# ---------------------------------------------------------------------------------------------
# (1) the exact region lies inside the raster region


@pytest.mark.parametrize("which", ["cases_small", "cases_large"])
def test_exact_region_inside_raster(request, which):
    grid = request.getfixturevalue("grid_small" if which == "cases_small" else "grid_large")
    cases = request.getfixturevalue(which)
    if which == "cases_large":
        cases = cases[:LARGE_CELL_CHECKS]
    nonempty = 0
    for k, (raster, exact, _, ops) in enumerate(cases):
        mask = np.asarray(R.to_mask(raster))
        touched = _touched(grid, exact)
        missing = touched & ~mask
        assert not missing.any(), f"case {k} {ops}: {missing.sum()} touched cells not set"
        nonempty += bool(touched.any())
    assert nonempty > 0.5 * len(cases)  # the cases are not all empty


def test_points_of_exact_region_are_contained(grid_small, cases_small):
    rng = np.random.default_rng(11)
    contains = jax.jit(jax.vmap(R.contains, in_axes=(None, None, 0)))
    checked = 0
    for k, (raster, exact, _, ops) in enumerate(cases_small):
        if exact.is_empty or exact.area == 0:
            continue
        lo_x, lo_y, hi_x, hi_y = exact.bounds
        pts = rng.uniform([lo_x, lo_y], [hi_x, hi_y], (SAMPLES_PER_CASE, 2))
        # Also the exact set's own vertices, which lie on its boundary.
        boundary = shapely.get_coordinates(exact.boundary)
        pts = np.concatenate([boundary, pts[shapely.contains_xy(exact, pts[:, 0], pts[:, 1])]])
        # One static size for the jitted query: pad by repeating the first point.
        pts = np.concatenate([pts, np.repeat(pts[:1], SAMPLES_PER_CASE, axis=0)])
        pts = pts[:SAMPLES_PER_CASE]
        inside = np.asarray(contains(grid_small, raster, jnp.asarray(pts, jnp.float32)))
        assert inside.all(), f"case {k} {ops}: {np.sum(~inside)} points of the exact set outside"
        checked += len(pts)
    assert checked > 10_000


# ---------------------------------------------------------------------------------------------
# (2) the raster exceeds the exact region by no more than its boundary cells allow


def test_raster_inside_dilated_expression(grid_small, cases_small):
    _, _, h = _grid_numbers(grid_small)
    for k, (raster, exact, dilated, ops) in enumerate(cases_small):
        got = float(R.area(grid_small, raster))
        bound = dilated.area
        assert got <= bound * (1 + 1e-6) + 1e-12, f"case {k} {ops}: {got} > {bound}"
        if not ops and exact.area > 0:
            # One convex polygon: Steiner's bound A + sqrt(2) h P + 2 pi h^2.
            steiner = exact.area + math.sqrt(2) * h * exact.length + 2 * math.pi * h * h
            assert got <= steiner * (1 + 1e-6), f"case {k}: {got} > Steiner bound {steiner}"


def _row_projection_cells(grid: RegionGrid, geom) -> tuple[np.ndarray, np.ndarray]:
    """Per row, [first, end) of the cells touched by the projection of `geom` on the row's strip,
    strip and projection both widened by ROW_SLACK_CELLS; empty rows give first >= end."""
    x0, y0, h = _grid_numbers(grid)
    first = np.full(grid.n, grid.n)
    end = np.zeros(grid.n, int)
    rows = np.arange(grid.n)
    slack = ROW_SLACK_CELLS * h
    strips = shapely.box(x0 - 1, y0 + rows * h - slack, x0 + 1, y0 + (rows + 1) * h + slack)
    for j, piece in enumerate(shapely.intersection(geom, strips)):
        if piece.is_empty:
            continue
        lo, _, hi, _ = piece.bounds
        umin, umax = (lo - x0) / h - ROW_SLACK_CELLS, (hi - x0) / h + ROW_SLACK_CELLS
        first[j] = max(math.ceil(umin) - 1, 0)
        end[j] = min(math.floor(umax) + 1, grid.n)
    return first, end


def test_single_convex_sets_are_exact_per_row(grid_small):
    """Single half-planes, bands, wedges (convex) and polygons: each row holds exactly the cells
    the exact row projection touches, up to the margins (no over-reach near crossings)."""
    rng = np.random.default_rng(3)
    box = Polygon(_square_hull(3 * BOX_MM * 1e-3))
    around = _square_hull(0.6 * BOX_MM * 1e-3)
    for k in range(120):
        kind = ("half_plane", "band", "wedge", "polygon")[k % 4]
        if kind == "half_plane":
            p, d, side = _random_point(rng, grid_small, around), _random_direction(rng), 1.0
            raster = R.half_plane(grid_small, jnp.asarray(p), jnp.asarray(d), side)
            exact = _exact_half_plane(p, d, side)
        elif kind == "band":
            rays = _band_rays(rng, grid_small, around)
            raster = R.band(grid_small, *(jnp.asarray(v) for v in rays))
            exact = _exact_band(*rays)
        elif kind == "wedge":
            apex, d_right, d_left = _wedge_rays(rng, grid_small, around)
            if d_right[0] * d_left[1] - d_right[1] * d_left[0] < 0:
                d_left = -d_left  # keep it convex
            raster = R.wedge(
                grid_small, jnp.asarray(apex), jnp.asarray(d_right), jnp.asarray(d_left)
            )
            exact = _exact_wedge(apex, d_right, d_left)
        else:
            poly = _random_convex(rng, grid_small)
            raster = R.from_convex_polygon(grid_small, jnp.asarray(poly))
            exact = Polygon(poly)
        exact = exact.intersection(box)
        mask = np.asarray(R.to_mask(raster))
        first, end = _row_projection_cells(grid_small, exact)
        cols = np.arange(grid_small.n)
        allowed = (cols[None] >= first[:, None]) & (cols[None] < end[:, None])
        extra = mask & ~allowed
        assert not extra.any(), f"{kind} {k}: {extra.sum()} cells beyond the row projections"
        # Each row is one run.
        assert (np.abs(np.diff(mask.astype(int), axis=1)).sum(axis=1) <= 2).all()


def test_near_parallel_band_falls_back_conservatively(grid_small):
    """Rays meeting at under PARALLEL_DET (0.6 deg) inside the grid: still no touched cell lost."""
    _, _, h = _grid_numbers(grid_small)
    rng = np.random.default_rng(5)
    for _ in range(40):
        p = rng.uniform(-0.02, 0.02, 2)
        d = _random_direction(rng)
        nrm = np.array([-d[1], d[0]])
        spread = rng.uniform(-4e-3, 4e-3)
        c, s = math.cos(spread), math.sin(spread)
        d_left = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        c, s = math.cos(-spread), math.sin(-spread)
        d_right = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        w = h * rng.uniform(0.0, 0.5)
        rays = (p + w * nrm, d_left, p - w * nrm, d_right)
        raster = R.band(grid_small, *(jnp.asarray(v) for v in rays))
        touched = _touched(grid_small, _exact_band(*rays))
        assert not (touched & ~np.asarray(R.to_mask(raster))).any()


# ---------------------------------------------------------------------------------------------
# (3) centroids within a cell; principal axes of elongated regions


def test_moments_match_the_raster_outline(grid_small, cases_small):
    """Area, centroid and covariance from popcounts equal shapely's on the union of set cells."""
    _, _, h = _grid_numbers(grid_small)
    for k, (raster, _, _, ops) in enumerate(cases_small):
        outline = R.to_polygon(grid_small, raster)
        if outline.is_empty:
            continue
        a, c, cov = _moments(outline)
        assert float(R.area(grid_small, raster)) == pytest.approx(a, rel=1e-5), f"case {k} {ops}"
        np.testing.assert_allclose(R.centroid(grid_small, raster), c, atol=1e-3 * h)
        np.testing.assert_allclose(R.covariance(grid_small, raster), cov, atol=1e-3 * h * h)


@pytest.mark.parametrize("which", ["cases_small", "cases_large"])
def test_centroid_agrees_with_exact(request, which):
    """Always within the convex-combination bound: the raster is the exact set plus an excess of
    area dA, so |c_raster - c_exact| <= dA / A_raster * (farthest raster point from c_exact).
    Within one cell for compact regions (4 pi A / P^2 >= COMPACT) of MIN_AREA cells or more; thin
    regions are not: their excess cells sit where the boundary is, not where the area is."""
    grid = request.getfixturevalue("grid_small" if which == "cases_small" else "grid_large")
    _, _, h = _grid_numbers(grid)
    within_a_cell = 0
    for k, (raster, exact, _, ops) in enumerate(request.getfixturevalue(which)):
        if exact.is_empty or exact.area == 0:
            continue
        a, c_exact, _ = _moments(exact)
        c = np.asarray(R.centroid(grid, raster))
        a_raster = float(R.area(grid, raster))
        far = shapely.hausdorff_distance(shapely.Point(c_exact), R.to_polygon(grid, raster))
        far = max(far, np.max(np.linalg.norm(shapely.get_coordinates(exact) - c_exact, axis=1)))
        bound = (a_raster - a) / a_raster * (far + h)
        err = float(np.linalg.norm(c - c_exact))
        assert err <= bound + 1e-3 * h, f"case {k} {ops}: centroid off by {err / h:.2f} cells"
        if a >= CENTROID_MIN_AREA_CELLS * h * h and 4 * math.pi * a / exact.length**2 >= COMPACT:
            assert err <= h, f"case {k} {ops}: centroid off by {err / h:.2f} cells"
            within_a_cell += 1
    assert within_a_cell >= 40


def test_minor_axes_agree_for_elongated_regions(grid_large, cases_large):
    _, _, h = _grid_numbers(grid_large)
    compared = 0
    for k, (raster, exact, _, ops) in enumerate(cases_large):
        if exact.is_empty or exact.area == 0:
            continue
        _, _, cov_exact = _moments(exact)
        w, v = np.linalg.eigh(cov_exact)
        if w[1] < ELONGATED * w[0] or math.sqrt(w[0]) < AXIS_MIN_SD_CELLS * h:
            continue
        eig, axes = (np.asarray(x) for x in R.principal_axes(grid_large, raster))
        assert eig[0] <= eig[1]
        cos = abs(float(np.dot(axes[:, 0], v[:, 0])))
        angle = math.degrees(math.acos(min(cos, 1.0)))
        assert angle <= AXIS_TOL_DEG, f"case {k} {ops}: minor axis off by {angle:.2f} deg"
        compared += 1
    assert compared >= 30


def test_moments_of_an_aligned_rectangle_are_exact(grid_large):
    """A rectangle on cell boundaries is its own raster: area, centroid and covariance exact."""
    x0, y0, h = _grid_numbers(grid_large)
    i0, i1, j0, j1 = 37, 201, 90, 140
    corners = np.array(
        [
            [x0 + i0 * h, y0 + j0 * h],
            [x0 + i1 * h, y0 + j0 * h],
            [x0 + i1 * h, y0 + j1 * h],
            [x0 + i0 * h, y0 + j1 * h],
        ]
    )
    # Cells in [i0, i1) x [j0, j1) are inside; the widened raster also keeps the cells that touch
    # the rectangle's sides, so take the exact rectangle as cells and pack it.
    mask = np.zeros((grid_large.n, grid_large.n), bool)
    mask[j0:j1, i0:i1] = True
    region = R.from_mask(jnp.asarray(mask))
    wx, wy = (i1 - i0) * h, (j1 - j0) * h
    np.testing.assert_allclose(float(R.area(grid_large, region)), wx * wy, rtol=1e-5)
    np.testing.assert_allclose(R.centroid(grid_large, region), corners.mean(axis=0), atol=1e-3 * h)
    cov = np.asarray(R.covariance(grid_large, region))
    np.testing.assert_allclose(cov, np.diag([wx**2 / 12, wy**2 / 12]), rtol=1e-4, atol=1e-12)
    eig, axes = (np.asarray(x) for x in R.principal_axes(grid_large, region))
    np.testing.assert_allclose(eig, [wy**2 / 12, wx**2 / 12], rtol=1e-4)
    np.testing.assert_allclose(np.abs(axes[:, 0]), [0.0, 1.0], atol=1e-6)  # minor axis along y
    # The conservative raster of the same rectangle adds the ring of cells that touch it.
    outer = R.from_convex_polygon(grid_large, jnp.asarray(corners))
    assert int(np.asarray(R.to_mask(outer)).sum()) == (i1 - i0 + 2) * (j1 - j0 + 2)


def test_empty_region_has_nan_centroid(grid_small):
    e = R.empty(grid_small)
    assert float(R.area(grid_small, e)) == 0.0
    assert np.isnan(np.asarray(R.centroid(grid_small, e))).all()
    assert float(R.area(grid_small, R.full(grid_small))) == pytest.approx(
        (grid_small.n * float(grid_small.h)) ** 2, rel=1e-6
    )


# ---------------------------------------------------------------------------------------------
# Fused areas, masks, outlines, contains


def test_fused_areas_equal_area_of_intersection(grid_small, cases_small):
    rng = np.random.default_rng(17)
    for raster, _, _, _ in cases_small[:60]:
        p, d = rng.uniform(-0.03, 0.03, 2), _random_direction(rng)
        side = float(rng.choice([-1.0, 1.0]))
        args = (jnp.asarray(p), jnp.asarray(d))
        fused = R.area_in_half_plane(grid_small, raster, *args, side)
        plain = R.area(grid_small, R.intersect(raster, R.half_plane(grid_small, *args, side)))
        assert float(fused) == float(plain)
        rays = [jnp.asarray(v) for v in _band_rays(rng, grid_small, _square_hull(0.05))]
        fused = R.area_in_band(grid_small, raster, *rays)
        plain = R.area(grid_small, R.intersect(raster, R.band(grid_small, *rays)))
        assert float(fused) == float(plain)


def test_area_in_either_half_plane_is_the_area_of_the_union(grid_small, cases_small):
    """The push score's fused count equals the area of the raster the update rule writes (the
    union of two half-planes, intersected with the region), cell for cell."""
    rng = np.random.default_rng(23)
    for raster, _, _, _ in cases_small[:60]:
        prefix = R.word_prefix(raster)
        p1, d1, p2, d2 = [jnp.asarray(v) for v in _band_rays(rng, grid_small, _square_hull(0.05))]
        side = float(rng.choice([-1.0, 1.0]))
        fused = R.area_in_either_half_plane(grid_small, raster, prefix, p1, d1, p2, d2, side)
        union = R.union(
            R.half_plane(grid_small, p1, d1, side), R.half_plane(grid_small, p2, d2, side)
        )
        assert float(fused) == float(R.area(grid_small, R.intersect(raster, union)))


def test_mask_round_trip_outline_and_cell_centres(grid_small, cases_small):
    centres = np.asarray(R.cell_centres(grid_small))
    x0, y0, h = _grid_numbers(grid_small)
    np.testing.assert_allclose(centres[3, 5], [x0 + 5.5 * h, y0 + 3.5 * h], rtol=1e-6)
    for raster, exact, _, _ in cases_small[:40]:
        mask = R.to_mask(raster)
        assert (np.asarray(R.from_mask(mask).bits) == np.asarray(raster.bits)).all()
        outline = R.to_polygon(grid_small, raster)
        assert outline.area == pytest.approx(float(R.area(grid_small, raster)), rel=1e-5, abs=1e-12)
        if exact.area > 0:
            assert outline.buffer(1e-9).covers(exact)
        # Cell centres of set cells lie in the outline.
        m = np.asarray(mask)
        pts = centres[m]
        assert shapely.contains_xy(outline, pts[:, 0], pts[:, 1]).all()


def test_bit_layout_row_is_y_and_bit_is_x(grid_small):
    x0, y0, h = _grid_numbers(grid_small)
    # Keep x >= x0 + 40 h (right of a downward line) and check one row's words directly.
    region = R.half_plane(grid_small, jnp.array([x0 + 40 * h, y0]), jnp.array([0.0, -1.0]), 1.0)
    row = np.asarray(region.bits)[7]
    # Cells 39 (touching the line) .. 63: word 0 holds 0..31, word 1 holds 32..63.
    assert row[0] == 0
    assert row[1] == np.uint32(0xFFFFFFFF) << np.uint32(7)
    assert bool(R.contains(grid_small, region, jnp.array([x0 + 39.5 * h, y0 + 7.5 * h])))
    assert not bool(R.contains(grid_small, region, jnp.array([x0 + 38.5 * h, y0 + 7.5 * h])))
    assert not bool(R.contains(grid_small, region, jnp.array([x0 - h, y0 + 7.5 * h])))


def test_half_plane_side_follows_the_moment_convention(grid_small):
    """side=+1 keeps the CoMs c with m = (p - c) x d > 0: the counter-clockwise side."""
    p, d = jnp.array([0.0, 0.0]), jnp.array([1.0, 0.0])
    left = R.half_plane(grid_small, p, d, 1.0)
    c_above = jnp.array([0.0, 0.02])  # m = (p - c) x d = (0, -0.02) x (1, 0) = 0.02 > 0
    assert bool(R.contains(grid_small, left, c_above))
    assert not bool(R.contains(grid_small, left, -c_above))
    right = R.half_plane(grid_small, p, d, -1.0)
    assert bool(R.contains(grid_small, right, -c_above))


# ---------------------------------------------------------------------------------------------
# (4) batching and (5) recompiles


def test_vmap_equals_per_element(grid_small, cases_small):
    rng = np.random.default_rng(23)
    regions = [c[0] for c in cases_small[:VMAP_BATCH]]
    batch = jax.tree.map(lambda *b: jnp.stack(b), *regions)
    points = jnp.asarray(rng.uniform(-0.03, 0.03, (VMAP_BATCH, 2)), jnp.float32)
    dirs = jnp.asarray(np.stack([_random_direction(rng) for _ in range(VMAP_BATCH)]), jnp.float32)
    sides = jnp.asarray(rng.choice([-1.0, 1.0], VMAP_BATCH), jnp.float32)

    def cut(region, p, d, s):
        return R.intersect(region, R.half_plane(grid_small, p, d, s))

    got = jax.vmap(cut)(batch, points, dirs, sides)
    for k in range(VMAP_BATCH):
        one = cut(regions[k], points[k], dirs[k], sides[k])
        assert (np.asarray(got.bits[k]) == np.asarray(one.bits)).all()

    wedges = jax.vmap(R.wedge, in_axes=(None, 0, 0, 0))(grid_small, points, dirs, -dirs[:, ::-1])
    bands = jax.vmap(R.band, in_axes=(None, 0, 0, 0, 0))(grid_small, points, dirs, -points, dirs)
    for k in range(VMAP_BATCH):
        one = R.wedge(grid_small, points[k], dirs[k], -dirs[k, ::-1])
        assert (np.asarray(wedges.bits[k]) == np.asarray(one.bits)).all()
        one = R.band(grid_small, points[k], dirs[k], -points[k], dirs[k])
        assert (np.asarray(bands.bits[k]) == np.asarray(one.bits)).all()

    queries = {
        "area": jax.vmap(R.area, in_axes=(None, 0))(grid_small, batch),
        "centroid": jax.vmap(R.centroid, in_axes=(None, 0))(grid_small, batch),
        "axes": jax.vmap(R.principal_axes, in_axes=(None, 0))(grid_small, batch)[1],
        "fused": jax.vmap(R.area_in_half_plane, in_axes=(None, 0, 0, 0, 0))(
            grid_small, batch, points, dirs, sides
        ),
        "contains": jax.vmap(R.contains, in_axes=(None, 0, 0))(grid_small, batch, points),
    }
    for k in range(VMAP_BATCH):
        single = {
            "area": R.area(grid_small, regions[k]),
            "centroid": R.centroid(grid_small, regions[k]),
            "axes": R.principal_axes(grid_small, regions[k])[1],
            "fused": R.area_in_half_plane(grid_small, regions[k], points[k], dirs[k], sides[k]),
            "contains": R.contains(grid_small, regions[k], points[k]),
        }
        for name, value in single.items():
            np.testing.assert_allclose(
                np.asarray(queries[name][k]), np.asarray(value), rtol=1e-6, err_msg=name
            )


def test_vmap_over_polygons_and_grids():
    """Hulls of different sizes padded by repeating a vertex, on per-object grids (same n, h)."""
    library = load_library()
    specs = [library[name] for name in ("triangle", "hexagon", "ellipse", "crescent")]
    grids = R.make_grid([s.hull for s in specs], n=N_SMALL)
    v = max(len(s.hull) for s in specs)
    padded = np.stack(
        [np.concatenate([s.hull, np.repeat(s.hull[-1:], v - len(s.hull), 0)]) for s in specs]
    )
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *grids)
    regions = jax.vmap(R.from_convex_polygon)(stacked, jnp.asarray(padded))
    for k, (spec, grid) in enumerate(zip(specs, grids, strict=True)):
        one = R.from_convex_polygon(grid, jnp.asarray(spec.hull))
        assert (np.asarray(regions.bits[k]) == np.asarray(one.bits)).all(), spec.name
        touched = _touched(grid, spec.polygon.convex_hull)
        assert not (touched & ~np.asarray(R.to_mask(one))).any(), spec.name


def test_no_recompiles_for_new_values(grid_small):
    hot = (R.half_plane, R.intersect, R.area_in_half_plane, R.band, R.wedge, R.area, R.centroid)
    rng = np.random.default_rng(29)
    other_grid = R.make_grid([_square_hull(0.07, (0.01, -0.02))], n=N_SMALL)[0]

    def call_all(grid):
        p = jnp.asarray(rng.uniform(-0.02, 0.02, 2), jnp.float32)
        d = jnp.asarray(_random_direction(rng), jnp.float32)
        s = jnp.float32(rng.choice([-1.0, 1.0]))
        hp = R.half_plane(grid, p, d, s)
        region = R.intersect(R.full(grid), hp)
        R.area_in_half_plane(grid, region, p, d, s)
        R.band(grid, p, d, -p, d)
        R.wedge(grid, p, d, -d)
        R.area(grid, region)
        R.centroid(grid, region)

    call_all(grid_small)
    before = [f._cache_size() for f in hot]
    for grid in (grid_small, other_grid, grid_small, other_grid):
        call_all(grid)
    assert [f._cache_size() for f in hot] == before


# ---------------------------------------------------------------------------------------------
# Grid construction


def test_make_grid_cell_size_from_largest_hull():
    library = load_library()
    hulls = [library[name].hull for name in ("triangle", "hexagon", "u-shape")]
    grids = R.make_grid(hulls, n=128, margin_cells=3)
    side = max(float(np.max(np.ptp(h, axis=0))) for h in hulls)
    for grid, hull in zip(grids, hulls, strict=True):
        assert float(grid.h) == pytest.approx(side / (128 - 6), rel=1e-6)
        assert grid.n == 128
        centre = np.asarray(grid.origin) + 64 * float(grid.h)
        np.testing.assert_allclose(centre, 0.5 * (hull.min(0) + hull.max(0)), atol=1e-7)
        # The hull lies margin_cells or more inside the grid.
        u = (hull - np.asarray(grid.origin)) / float(grid.h)
        assert u.min() >= 3 - 1e-3 and u.max() <= 125 + 1e-3


@pytest.mark.parametrize("n", [0, 48, 100])
def test_make_grid_rejects_bad_n(n):
    with pytest.raises(EvtjaxError, match="multiple of 32"):
        R.make_grid([_square_hull(0.1)], n=n)


def test_make_grid_rejects_bad_hull():
    with pytest.raises(EvtjaxError, match=r"hulls\[0\]"):
        R.make_grid([np.zeros((2, 2))])
    with pytest.raises(EvtjaxError, match="positive width"):
        R.make_grid([np.zeros((4, 2))])


def test_region_is_8_kb_at_256(grid_large):
    bits = R.full(grid_large).bits
    assert isinstance(R.full(grid_large), Region)
    assert bits.dtype == jnp.uint32 and bits.shape == (256, 8) and bits.nbytes == 8192
