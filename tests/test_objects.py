"""Object library: assets, validation messages, mass properties against independent references."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import jax
import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon

from evtjax.cli import main
from evtjax.errors import EvtjaxError
from evtjax.objects import (
    PAPER_OBJECTS,
    combine_rigid_bodies,
    load_library,
    load_object,
    polygon_area_moments,
    reaches_second_contact,
)

# The MIT kit is read in place: EVTJAX_MIT_PUSH_DIR (as .ci/run sets it), else beside the checkout.
MIT_DIR = (
    os.environ.get("EVTJAX_MIT_PUSH_DIR")
    or Path(__file__).resolve().parents[2] / "shared" / "data" / "mit_push"
)
MIT_SHAPES = Path(MIT_DIR) / "shapes.json"


@pytest.fixture(scope="module")
def library():
    return load_library()


def test_paper_library_has_the_four_categories(library):
    paper = [library[name] for name in PAPER_OBJECTS]
    counts = {}
    for spec in paper:
        counts[spec.category] = counts.get(spec.category, 0) + 1
    assert counts == {
        "convex_polygonal": 3,
        "convex_curved": 2,
        "concave_polygonal": 3,
        "concave_curved": 2,
    }
    for spec in paper:
        assert 0.060 <= spec.size <= 0.180, spec.name
        assert 0.010 <= spec.thickness <= 0.020, spec.name
        hull_area = Polygon(spec.hull).area
        assert (hull_area - spec.area > 1e-6) == (not spec.convex), spec.name
        polygonal = spec.category.endswith("polygonal")
        assert all(e.straight for e in spec.edges) == polygonal, spec.name

    # At least one concave curved object is slender: its widest inscribed disc is under a quarter
    # of its size across.
    def width(spec):
        return 2 * shapely.maximum_inscribed_circle(spec.polygon).length

    slender = [s for s in paper if s.category == "concave_curved" and width(s) < s.size / 4]
    assert slender, "no slender concave curved object"


def test_lead_block_configurations_move_the_com(library):
    for name in PAPER_OBJECTS:
        spec = library[name]
        assert set(spec.configs) == {"A", "B", "C"}, name
        com = {c: spec.mass_properties(c).com_xy for c in "ABC"}
        assert np.linalg.norm(com["A"]) < 5e-3, name  # near the centroid
        for c in "BC":
            assert np.linalg.norm(com[c]) >= 15e-3, (name, c)
        cos = com["B"] @ com["C"] / np.linalg.norm(com["B"]) / np.linalg.norm(com["C"])
        assert cos < 0.5, name  # different directions: more than 60 deg apart
        for config in spec.configs.values():
            assert len(config) == 4


def test_outline_frame_and_edges(library):
    for spec in library.values():
        # Origin at the area centroid, counter-clockwise, simple.
        np.testing.assert_allclose(spec.polygon.centroid.coords[0], [0, 0], atol=1e-9)
        assert spec.polygon.is_valid and spec.polygon.exterior.is_ccw
        assert len(spec.segment_edge) == len(spec.outline)
        assert sorted(set(spec.segment_edge.tolist())) == [e.id for e in spec.edges]
        # Each edge's segments are contiguous along the outline.
        for edge in spec.edges:
            members = np.flatnonzero(spec.segment_edge == edge.id)
            assert edge.first == members[0]
            assert (
                len(members) == (edge.last - edge.first) % len(spec.outline) or len(spec.edges) == 1
            )
    rect = library["rectangle"]
    assert len(rect.outline) == 4 and all(e.straight for e in rect.edges)
    stadium = library["stadium"]
    assert [e.straight for e in stadium.edges] == [True, False, True, False]
    # A sampled curve stays within 0.05 mm of the true ellipse (a = 70, b = 42 mm).
    ellipse = library["ellipse"]
    x, y = ellipse.outline.T
    mid = (ellipse.outline + np.roll(ellipse.outline, -1, axis=0)) / 2
    assert np.allclose((x / 0.070) ** 2 + (y / 0.042) ** 2, 1, atol=1e-9)
    radial = (mid[:, 0] / 0.070) ** 2 + (mid[:, 1] / 0.042) ** 2
    assert np.min(radial) > (1 - 0.05e-3 / 0.042) ** 2


def test_area_moments_match_closed_forms():
    # Rectangle a x b centred anywhere: area ab, centroid, Ixx = a b^3 / 12, Iyy = a^3 b / 12, Ixy = 0.
    a, b = 0.12, 0.08
    rect = np.array([[0, 0], [a, 0], [a, b], [0, b]]) + [0.3, -0.2]
    m = polygon_area_moments(rect)
    assert math.isclose(m.area, a * b)
    np.testing.assert_allclose(m.centroid, [0.3 + a / 2, -0.2 + b / 2])
    assert math.isclose(m.yy, a * b**3 / 12) and math.isclose(m.xx, a**3 * b / 12)
    assert abs(m.xy) < 1e-15
    # Right triangle legs a (x), b (y): product of inertia about the centroid is -a^2 b^2 / 72.
    tri = np.array([[0, 0], [a, 0], [0, b]])
    m = polygon_area_moments(tri)
    assert math.isclose(m.xy, -(a**2) * b**2 / 72, rel_tol=1e-12)
    assert math.isclose(m.xx, a**3 * b / 36, rel_tol=1e-12)


def test_shell_inertia_matches_the_mit_dataset(library):
    """The MIT authors computed each object's planar inertia on a 0.2 mm grid: an independent
    reference for the uniform-lamina model."""
    if not MIT_SHAPES.exists():
        pytest.skip(f"MIT shapes not found at {MIT_SHAPES}")
    shapes = json.loads(MIT_SHAPES.read_text())["shapes"]
    for name, raw in shapes.items():
        spec = library[f"mit-{name}"]
        props = spec.shell_properties()
        assert math.isclose(props.mass, raw["mass_kg"], rel_tol=1e-3)
        published = raw["planar_moment_of_inertia_about_centroid_kg_m2"]
        assert math.isclose(props.izz, published, rel_tol=3e-3), name
        # The dataset origin sits where the published centroid says, seen from O.
        np.testing.assert_allclose(-spec.dataset_origin, raw["centroid_in_object_frame"], atol=2e-4)


def test_combine_rigid_bodies_parallel_axis():
    # Two point masses 1 kg at x = +-0.1 m: Izz = 2 * 0.01 about the middle; CoM in the middle.
    zero = np.zeros((3, 3))
    props = combine_rigid_bodies(
        [(1.0, np.array([0.1, 0, 0]), zero), (1.0, np.array([-0.1, 0, 0]), zero)]
    )
    np.testing.assert_allclose(props.com, 0, atol=1e-15)
    assert math.isclose(props.izz, 0.02) and math.isclose(props.inertia[1, 1], 0.02)
    assert abs(props.inertia[0, 0]) < 1e-15
    # Blocks add mass and move the CoM by the mass-weighted mean of the cells.
    spec = load_library()["rectangle"]
    props = spec.mass_properties("B")
    cells = spec.cells[list(spec.configs["B"])]
    expected = spec.block_mass * cells.sum(axis=0) / props.mass
    np.testing.assert_allclose(props.com_xy, expected, atol=1e-12)
    assert math.isclose(props.mass, spec.shell_mass + 4 * spec.block_mass)


def test_com_samples_are_uniform_in_the_hull(library):
    """N = 20000 samples, seed 0: all inside the hull; the mean is the hull's centroid within
    4 standard errors, and the share left of the centroid matches the area share within 2 %."""
    for name in ("triangle", "l-shape", "crescent"):
        spec = library[name]
        key = jax.random.key(0)
        samples = np.asarray(spec.sample_com_in_hull(key, 20000))
        hull = Polygon(spec.hull)
        assert shapely.contains_xy(hull.buffer(1e-9), samples[:, 0], samples[:, 1]).all()
        centroid = np.asarray(hull.centroid.coords[0])
        stderr = samples.std(axis=0) / math.sqrt(len(samples))
        assert np.all(np.abs(samples.mean(axis=0) - centroid) < 4 * stderr), name
        left = hull.intersection(shapely.box(-1, -1, centroid[0], 1)).area / hull.area
        assert abs(np.mean(samples[:, 0] < centroid[0]) - left) < 0.02, name


GOOD = """
name = "probe"
category = "convex_polygonal"
thickness_mm = 15.0
shell_mass_g = 50.0
[[edges]]
kind = "line"
from_mm = [0.0, 0.0]
[[edges]]
kind = "line"
from_mm = [100.0, 0.0]
[[edges]]
kind = "line"
from_mm = [100.0, 80.0]
[[edges]]
kind = "line"
from_mm = [0.0, 80.0]
[blocks]
mass_g = 25.0
size_mm = [15.0, 15.0, 10.0]
cells_mm = [[20.0, 20.0], [80.0, 60.0]]
[configs]
A = [0, 1]
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "probe.toml"
    path.write_text(text)
    return path


def test_good_asset_loads(tmp_path):
    spec = load_object(write(tmp_path, GOOD))
    assert spec.name == "probe" and len(spec.edges) == 4
    np.testing.assert_allclose(spec.cells[0], [-0.030, -0.020])
    assert spec.dataset_origin is None


@pytest.mark.parametrize(
    ("old", "new", "field", "expected"),
    [
        (
            "from_mm = [100.0, 80.0]",
            'from_mm = [0.0, 80.0]\n[[edges]]\nkind = "line"\nfrom_mm = [100.0, 80.0]',
            "edges",
            "simple outline",
        ),
        ("from_mm = [100.0, 0.0]", "from_mm = [0.0, 80.0]", "edges", ""),  # clockwise or degenerate
        ("shell_mass_g = 50.0", "shell_mass_g = -5.0", "shell_mass_g", "positive number"),
        ("mass_g = 25.0", "mass_g = 0", "blocks.mass_g", "positive number"),
        ("[80.0, 60.0]]", "[95.0, 60.0]]", "blocks.cells_mm[1]", "inside the outline"),
        ("A = [0, 1]", "A = [0, 7]", "configs.A", "cell indices in 0..1"),
        ('category = "convex_polygonal"', 'category = "round"', "category", "one of"),
        ("thickness_mm = 15.0", "thickness_mm = 15.0\ncolour = 3", "colour", "one of the keys"),
        (
            'kind = "line"\nfrom_mm = [0.0, 0.0]',
            'kind = "spline"\nfrom_mm = [0.0, 0.0]',
            "edges[0].kind",
            "one of",
        ),
        ("from_mm = [0.0, 0.0]", 'from_mm = "origin"', "edges[0].from_mm", "a point [x, y]"),
        ("thickness_mm = 15.0", 'thickness_mm = "thick"', "thickness_mm", "positive number"),
    ],
)
def test_bad_assets_name_file_and_field(tmp_path, old, new, field, expected):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(EvtjaxError) as err:
        load_object(path)
    message = str(err.value)
    assert str(path) in message and f": {field}:" in message and expected in message


def test_clockwise_outline_is_refused(tmp_path):
    lines = GOOD.split("[[edges]]")
    clockwise = "[[edges]]".join([lines[0], *reversed(lines[1:4]), lines[4]])
    # Move the blocks table back after the edges: it was part of the last edge chunk.
    path = write(tmp_path, clockwise)
    with pytest.raises(EvtjaxError, match="counter-clockwise"):
        load_object(path)


def test_arc_endpoint_off_the_circle_is_refused(tmp_path):
    text = """
name = "half-disc"
category = "convex_curved"
thickness_mm = 15.0
shell_mass_g = 50.0
[[edges]]
kind = "line"
from_mm = [-50.0, 0.0]
[[edges]]
kind = "arc"
from_mm = [50.0, 0.0]
center_mm = [0.0, 0.0]
ccw = true
"""
    spec = load_object(write(tmp_path, text))
    assert [e.straight for e in spec.edges] == [True, False]
    assert math.isclose(spec.area, math.pi * 0.05**2 / 2, rel_tol=2e-3)
    bad = text.replace("center_mm = [0.0, 0.0]", "center_mm = [0.0, 10.0]")
    bad = bad.replace("from_mm = [-50.0, 0.0]", "from_mm = [-40.0, 0.0]")
    with pytest.raises(
        EvtjaxError, match=r"edges\[1\]\.from_mm of the next edge: expected a point on the arc"
    ):
        load_object(write(tmp_path, bad))


def test_broken_toml_and_missing_file(tmp_path):
    with pytest.raises(EvtjaxError, match="not valid TOML"):
        load_object(write(tmp_path, "name = = 3"))
    with pytest.raises(EvtjaxError, match="no such object file"):
        load_object(tmp_path / "absent.toml")


def test_objects_command_lists_and_plots(tmp_path, capsys):
    assert main(["objects", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["objects"]
    names = {r["name"] for r in rows}
    assert set(PAPER_OBJECTS) <= names and "mit-tri3" in names
    out = tmp_path / "plots"
    assert main(["objects", "--plot", str(out)]) == 0
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) == len(rows)
    assert all((out / p).stat().st_size > 10_000 for p in pngs)


def test_unknown_object_is_one_line_error(capsys):
    from evtjax.objects import get_object

    with pytest.raises(EvtjaxError, match="unknown object 'nope'; expected one of"):
        get_object("nope")


def test_samples_cover_a_concave_hull_outside_the_outline(library):
    """CoMs are drawn in the hull (a CoM can lie outside a concave outline), so some samples of the
    U shape lie in its notch."""
    spec = library["u-shape"]
    samples = np.asarray(spec.sample_com_in_hull(jax.random.key(1), 4000))
    inside_outline = np.array([spec.polygon.contains(Point(p)) for p in samples[:400]])
    assert 0 < np.sum(~inside_outline) < 400


def test_candidates_that_reach_a_second_wall_are_flagged():
    """A 5 mm finger on the L's inner horizontal wall x mm from the inner corner: its centre is
    x - 5 mm from the vertical wall, so with d_e = 2 mm it can reach it for x <= 7 mm. A convex
    corner and a plain edge are one contact."""
    library = load_library()
    spec = library["l-shape"]
    before = spec.outline - np.roll(spec.outline, 1, axis=0)
    after = np.roll(spec.outline, -1, axis=0) - spec.outline
    turn = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    corner = spec.outline[np.flatnonzero(turn < 0)[0]]
    x = np.array([5.5, 6.9, 7.2, 10.0, 40.0]) * 1e-3
    points = corner + np.stack([x, np.zeros_like(x)], 1)
    normals = np.tile([0.0, -1.0], (len(x), 1))
    flagged = reaches_second_contact(points, normals, spec.outline_samples(), d_e=2e-3)
    np.testing.assert_array_equal(flagged, [True, True, False, False, False])
    # Convex corner of the rectangle: 1 mm from it on the bottom edge.
    rect = library["rectangle"]
    lo = rect.outline.min(axis=0)
    near_convex = np.array([[lo[0] + 1e-3, lo[1]]])
    assert not reaches_second_contact(near_convex, [[0.0, 1.0]], rect.outline_samples(), d_e=2e-3)[
        0
    ]
