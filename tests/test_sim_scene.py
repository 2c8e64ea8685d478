"""Scene generation: convex decomposition against shapely, pads, the template inertial."""

import mujoco
import numpy as np
import pytest
import shapely
from shapely.geometry import MultiPoint, Point, Polygon

from evtjax.objects import get_object, load_library
from evtjax.sim.scene import (
    MAX_PIECE_VERTICES,
    SceneConfig,
    build_scene,
    convex_decomposition,
    is_convex,
    support_pads,
)

AREA_TOL = 1e-12  # m^2: the pieces tile the outline exactly (shared vertices)
NAMES = sorted(n for n in load_library() if not n.startswith("mit-"))


@pytest.mark.parametrize("name", NAMES)
def test_pieces_tile_the_outline(name):
    scene = build_scene(get_object(name), SceneConfig(pressure="corners"))
    outline = Polygon(scene.outline)
    pieces = [Polygon(p) for p in scene.pieces]
    union = shapely.union_all(pieces)
    assert union.symmetric_difference(outline).area < AREA_TOL
    assert sum(p.area for p in pieces) == pytest.approx(outline.area, rel=1e-9)  # no overlap
    for p in scene.pieces:
        assert is_convex(p) and len(p) <= MAX_PIECE_VERTICES
    # The physics outline keeps the asset's vertices (a subset): it lies on the asset's outline.
    assert scene.spec.polygon.exterior.distance(shapely.MultiPoint(scene.outline)) < 1e-12


def test_concave_square_u_decomposes_into_three():
    u = np.array([[0, 0], [3, 0], [3, 2], [2, 2], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    pieces = convex_decomposition(u)
    assert len(pieces) == 3
    assert shapely.union_all([Polygon(p) for p in pieces]).equals(Polygon(u))


def test_pads_lie_inside_and_grid_size():
    spec = get_object("rectangle")
    pads = support_pads(spec.outline, 5, 0.2, 1e-3)
    assert len(pads) == 25 + 4  # the grid and one rim pad per corner
    assert all(spec.polygon.contains(Point(p)) for p in pads)
    ring = get_object("c-ring")
    pads = support_pads(ring.outline, 5, 0.2, 1e-3)
    assert all(ring.polygon.buffer(1e-9).contains(Point(p)) for p in pads)


@pytest.mark.parametrize("name", ["rectangle", "ellipse", "c-ring", "crescent"])
def test_pads_support_polygon_is_the_objects_own(name):
    """A CoM anywhere in the hull but for a 2.5 mm rim lies inside the pads' support polygon
    (the rim pads' reason: without them a CoM near the edge tips the object over)."""
    spec = get_object(name)
    pads = support_pads(spec.outline, 5, 0.2, 1e-3)
    support = MultiPoint([tuple(p) for p in pads]).convex_hull
    inner = spec.polygon.convex_hull.buffer(-2.5e-3)
    assert support.contains(inner)


def test_template_body_is_not_simple():
    """Pitfall 1 of the probe notes: a simple body would drop the CoM coupling."""
    scene = build_scene(get_object("rectangle"))
    assert scene.model.body_simple[scene.slider_body] == 0
    assert np.linalg.norm(scene.com_template[:2]) > 0
    # Only explicit pairs collide: the finger never touches the ground, pads never the finger.
    assert np.all(scene.model.geom_contype == 0) and np.all(scene.model.geom_conaffinity == 0)
    assert scene.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
