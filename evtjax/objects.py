"""Object library: TOML assets → validated `ObjectSpec` in the object frame O (SI units).

An asset gives the outline in millimetres as a chain of edges (straight lines, circular arcs,
ellipse segments), each starting where the previous one ends. Loading samples curved edges to a
polyline, validates the outline with shapely, and moves it into O: origin at the outline's area
centroid. The shell is modelled as a uniform lamina (a prism of the outline's shape and the given
thickness); lead blocks are solid boxes resting on the shell's floor.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import Polygon

from evtjax import geometry
from evtjax.errors import EvtjaxError, input_error

if TYPE_CHECKING:  # JAX is imported where a draw needs it, not by the library's loader
    import jax

CATEGORIES = ("convex_polygonal", "convex_curved", "concave_polygonal", "concave_curved")
# The ten test objects of the paper's four categories (the library also holds the MIT objects).
PAPER_OBJECTS = (
    "rectangle",
    "triangle",
    "hexagon",
    "ellipse",
    "stadium",
    "l-shape",
    "t-shape",
    "u-shape",
    "crescent",
    "c-ring",
)
EDGE_KINDS = ("line", "arc", "ellipse", "polyline")

# Curved edges are sampled by the turn of their normal: consecutive vertices' exact normals
# differ by at most CURVE_MAX_TURN_RAD, so every chord's normal is within about half of it of the
# curve's own normal (the chord is parallel to the tangent somewhere between its ends), and no
# chord exceeds 2 mm. Half the turn stays under CURVE_NORMAL_ERROR_RAD with a margin for an
# ellipse's uneven curvature, so the rules (which read this outline) and the physics outline
# (sim.scene.physics_outline, which keeps these vertices at its default bound) are the same.
CURVE_NORMAL_ERROR_RAD = math.radians(0.5)
CURVE_MAX_TURN_RAD = 0.95 * 2 * CURVE_NORMAL_ERROR_RAD
CURVE_MAX_CHORD_M = 2e-3
# Two outline points closer than this are the same point (the end of one edge, the start of the next).
SAME_POINT_M = 1e-6
# The single finger of the simulated pusher (scene.SceneConfig's default), for the geometry of
# contact candidates.
FINGER_RADIUS_M = 5e-3

# A vertex where the outline turns by more than this is a corner: contacts keep clear of it
# (ObjectSpec.corners, admissible_arc) and a round tip there pushes along its own line (replay).
# A sampled curve turns by at most CURVE_MAX_TURN_RAD per vertex, so it has no corners.
CORNER_TURN_RAD = math.radians(15.0)


def user_objects_dir() -> Path:
    """The user's own objects (`evtjax objects add`): $EVTJAX_OBJECTS_PATH, else
    $XDG_DATA_HOME/evtjax/objects (default ~/.local/share/evtjax/objects); never the package."""
    explicit = os.environ.get("EVTJAX_OBJECTS_PATH")
    if explicit:
        return Path(explicit).expanduser()
    data = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(data) / "evtjax" / "objects"


def assets_dir() -> Path:
    """The object assets: `evtjax/assets` inside an installed wheel (the repository's top-level
    `assets/`, carried as package data), else that folder beside the source tree."""
    packaged = Path(str(resources.files("evtjax"))) / "assets"
    return packaged if packaged.is_dir() else Path(__file__).resolve().parent.parent / "assets"


@dataclasses.dataclass(frozen=True)
class Edge:
    """One edge of the outline as the asset gives it: a straight side or a curved piece.

    `first` and `last` index the outline's polyline vertices; the edge covers the segments from
    vertex `first` to vertex `last` (wrapping around the end of the outline).
    """

    id: int
    straight: bool
    kind: str
    first: int
    last: int


@dataclasses.dataclass(frozen=True)
class MassProperties:
    """Rigid-body properties in O, metres, with z = 0 on the support plane.

    mass: kg. com: (3,) m. inertia: (3, 3) kg m^2 about the CoM, axes of O.
    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    @property
    def com_xy(self) -> np.ndarray:
        """(2,) m, the CoM projected on the support plane."""
        return self.com[:2]

    @property
    def izz(self) -> float:
        """kg m^2, the planar moment of inertia about the CoM."""
        return float(self.inertia[2, 2])


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """A validated test object in the object frame O, SI units.

    outline: (V, 2) m, counter-clockwise polyline vertices (not repeated at the end); the segment
        from vertex v to v + 1 belongs to edge `segment_edge[v]`.
    segment_normals: (V, 2, 2), the asset's exact inward unit normal at the start ([:, 0]) and
        the end ([:, 1]) of each segment: the curve's own on arcs and ellipses (it turns
        monotonically between them), the segment's on lines and polylines.
    cells: (K, 2) m, centres of the cells where a lead block may sit.
    configs: lead-block configuration name → indices into `cells` (one block per index).
    dataset_origin: (2,) m, where a dataset's own object frame has its origin, in O; None unless
        the object comes from a dataset (the asset then gives its outline in the dataset's frame).
    given_com: (2,) m, the shell's CoM in O where the asset gives one (`com_mm`: a part that is
        not a uniform lamina, an imported mesh's); None: the outline's centroid, the origin.
    """

    name: str
    category: str
    source: Path
    outline: np.ndarray
    segment_edge: np.ndarray
    segment_normals: np.ndarray
    edges: tuple[Edge, ...]
    thickness: float
    shell_mass: float
    block_mass: float
    block_size: np.ndarray
    cells: np.ndarray
    configs: Mapping[str, tuple[int, ...]]
    dataset_origin: np.ndarray | None
    description: str = ""
    given_com: np.ndarray | None = None

    @cached_property
    def polygon(self) -> Polygon:
        return Polygon(self.outline)

    @cached_property
    def hull(self) -> np.ndarray:
        """(H, 2) m, convex hull vertices, counter-clockwise, not repeated at the end."""
        ring = np.asarray(self.polygon.convex_hull.exterior.coords)[:-1]
        return geometry.counter_clockwise(ring)

    @property
    def convex(self) -> bool:
        return self.category.startswith("convex")

    @property
    def area(self) -> float:
        """m^2."""
        return float(self.polygon.area)

    @property
    def size(self) -> float:
        """m, the largest distance across the outline (the hull's diameter)."""
        hull = self.hull
        return float(np.max(np.linalg.norm(hull[:, None] - hull[None], axis=-1)))

    @property
    def segment_straight(self) -> np.ndarray:
        """(V,) bool, whether each polyline segment belongs to a straight edge."""
        straight = np.array([e.straight for e in self.edges])
        return straight[self.segment_edge]

    def shell_properties(self) -> MassProperties:
        """The shell alone: a uniform prism of the outline, `thickness` high."""
        h = self.thickness
        moments = polygon_area_moments(self.outline)  # about the centroid, which is the origin
        density = self.shell_mass / moments.area  # kg per m^2 of outline
        ixx = density * moments.yy + self.shell_mass * h**2 / 12
        iyy = density * moments.xx + self.shell_mass * h**2 / 12
        izz = density * (moments.xx + moments.yy)
        ixy = -density * moments.xy
        inertia = np.array([[ixx, ixy, 0.0], [ixy, iyy, 0.0], [0.0, 0.0, izz]])
        if self.given_com is None:
            return MassProperties(self.shell_mass, np.array([0.0, 0.0, h / 2]), inertia)
        # The lamina's inertia moved to the given CoM (parallel axes, back from the centroid).
        d = np.array([*self.given_com, 0.0])
        inertia = inertia - self.shell_mass * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
        return MassProperties(self.shell_mass, np.array([*self.given_com, h / 2]), inertia)

    def mass_properties(self, config: str | None = None) -> MassProperties:
        """Shell plus the lead blocks of `config` (None: the shell alone)."""
        shell = self.shell_properties()
        if config is None:
            return shell
        if config not in self.configs:
            raise EvtjaxError(
                f"{self.source}: configs: no lead-block configuration {config!r}; "
                f"expected one of {sorted(self.configs)}"
            )
        a, b, c = self.block_size
        block_inertia = self.block_mass / 12 * np.diag([b**2 + c**2, a**2 + c**2, a**2 + b**2])
        parts = [(shell.mass, shell.com, shell.inertia)]
        for cell in self.configs[config]:
            centre = np.array([*self.cells[cell], c / 2])
            parts.append((self.block_mass, centre, block_inertia))
        return combine_rigid_bodies(parts)

    @cached_property
    def boundary(self) -> geometry.Outline:
        """The outline's arc-length parametrisation (points, inward normals, projection)."""
        return geometry.Outline(self.outline)

    @property
    def perimeter(self) -> float:
        return self.boundary.perimeter

    def corners(self, min_turn: float = CORNER_TURN_RAD) -> np.ndarray:
        """(C,) m, arc lengths of the vertices where the outline turns by more than min_turn."""
        return self.boundary.starts[geometry.corners(self.outline, min_turn)]

    def admissible_arc(
        self, corner_margin: float, edges: str = "any", step: float = 1e-4
    ) -> np.ndarray:
        """Arc lengths (K,) m on a `step` grid of the perimeter that lie on the chosen edges
        ('any', 'straight', 'curved') at least `corner_margin` m from every corner."""
        grid = np.arange(0.0, self.perimeter, step) + step / 2
        _, _, segment = self.boundary.at(grid)
        straight = self.segment_straight[segment]
        ok = {"any": np.ones_like(straight), "straight": straight, "curved": ~straight}[edges]
        corners = self.corners()
        if corners.size:
            gap = np.abs(grid[:, None] - corners[None, :])
            ok &= np.minimum(gap, self.perimeter - gap).min(axis=1) >= corner_margin
        return grid[ok]

    def outline_samples(self) -> np.ndarray:
        """(K, 2) m points along the outline (geometry.Outline.samples)."""
        return self.boundary.samples()

    def sample_com_in_hull(self, key: jax.Array, n: int) -> jax.Array:
        """(n, 2) m, CoM positions drawn uniformly inside the convex hull."""
        import jax.numpy as jnp

        return sample_in_convex_polygon(key, jnp.asarray(self.hull), n)


@dataclasses.dataclass(frozen=True)
class AreaMoments:
    """Area moments of a polygon about its centroid: area (m^2), centroid (2,) m, and the
    second moments xx = ∫x² dA, yy = ∫y² dA, xy = ∫xy dA (m^4)."""

    area: float
    centroid: np.ndarray
    xx: float
    yy: float
    xy: float


def polygon_area_moments(vertices: np.ndarray) -> AreaMoments:
    """Exact area, centroid and central second moments of a simple polygon (Green's theorem).

    vertices: (V, 2), counter-clockwise, not repeated at the end.
    """
    x0, y0 = vertices.T
    x1, y1 = np.roll(vertices, -1, axis=0).T
    cross = x0 * y1 - x1 * y0
    area = cross.sum() / 2
    cx = ((x0 + x1) * cross).sum() / (6 * area)
    cy = ((y0 + y1) * cross).sum() / (6 * area)
    xx = ((x0**2 + x0 * x1 + x1**2) * cross).sum() / 12 - area * cx**2
    yy = ((y0**2 + y0 * y1 + y1**2) * cross).sum() / 12 - area * cy**2
    xy = ((x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0) * cross).sum() / 24 - area * cx * cy
    return AreaMoments(float(area), np.array([cx, cy]), float(xx), float(yy), float(xy))


def combine_rigid_bodies(parts: list[tuple[float, np.ndarray, np.ndarray]]) -> MassProperties:
    """Mass, CoM and inertia about the CoM of rigid parts given as (mass, com (3,), inertia about
    its own com (3, 3)), by the parallel-axis theorem."""
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass
    inertia = np.zeros((3, 3))
    for m, c, i in parts:
        r = c - com
        inertia += i + m * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    return MassProperties(float(mass), com, inertia)


def thin_by_normal(outline, normals, first: int, end: int, max_normal_error: float) -> list[int]:
    """Kept vertex indices (unwrapped, first..end, both kept) of the run of segments first..end
    - 1 (indices modulo V) of a polyline (V, 2): greedily the longest facets whose normal is
    within max_normal_error rad of `normals` (V, 2, 2), each segment's at its start and end.
    The physics outline (sim.scene) and imported outlines (object_import) thin curves so."""
    n, cos_bound = len(outline), math.cos(max_normal_error)
    kept, i = [first], first
    while i < end:
        j = i + 1
        while j < end:  # can the facet i -> j + 1 stand for the segments i..j?
            chord = outline[(j + 1) % n] - outline[i % n]
            facet = geometry.left_normal(chord / np.linalg.norm(chord))
            covered = normals[np.arange(i, j + 1) % n].reshape(-1, 2)
            if np.min(covered @ facet) < cos_bound:
                break
            j += 1
        kept.append(j)
        i = j
    return kept


def reaches_second_contact(
    points: np.ndarray,
    normals: np.ndarray,
    outline: np.ndarray,
    finger_radius: float = FINGER_RADIUS_M,
    d_e: float = 0.0,
) -> np.ndarray:
    """(M,) bool: a finger touching at each point (M, 2) m from outside (inward normals (M, 2))
    comes within d_e of a second, separate stretch of the outline (samples (K, 2) m, in order
    around it): at a concave corner it would push on two walls, and the MVT assumes one contact.
    Stretches are separate when an untouched one lies between them, so a convex corner or a
    curve near the contact counts once."""
    centre = np.asarray(points, float) - finger_radius * np.asarray(normals, float)
    return geometry.touching_stretches(centre, np.asarray(outline), finger_radius, d_e + 1e-9) > 1


def sample_in_convex_polygon(key: jax.Array, vertices: jax.Array, n: int) -> jax.Array:
    """(n, 2) points uniform in a convex polygon: pick a fan triangle by area, then a uniform
    point in it (the reflected-square trick), so shapes are static and no sample is rejected.

    vertices: (H, 2), counter-clockwise.
    """
    import jax
    import jax.numpy as jnp

    a = vertices[0]
    b, c = vertices[1:-1], vertices[2:]
    areas = 0.5 * jnp.abs(jnp.cross(b - a, c - a))
    key_triangle, key_point = jax.random.split(key)
    triangle = jax.random.choice(key_triangle, areas.shape[0], (n,), p=areas / areas.sum())
    u = jax.random.uniform(key_point, (n, 2))
    flip = u.sum(axis=1) > 1
    u = jnp.where(flip[:, None], 1 - u, u)
    return a + u[:, :1] * (b[triangle] - a) + u[:, 1:] * (c[triangle] - a)


# ---------------------------------------------------------------------------------------------
# Loading


# Parsed files by path and text: studies and tests ask for objects again and again
# (`get_object` reads the whole library), and parsing the library's files takes 0.3 s.
_PARSED: dict[tuple[str, str], ObjectSpec] = {}


def load_object(path: str | Path) -> ObjectSpec:
    """Reads and validates one asset file; raises EvtjaxError naming the file and field. A file
    whose text was read before is not parsed again (the spec is immutable: its arrays are
    read-only)."""
    path = Path(path)
    try:
        text = path.read_text()
        key = (str(path), text)
        if key in _PARSED:
            return _PARSED[key]
        raw = tomllib.loads(text)
    except FileNotFoundError:
        raise EvtjaxError(f"{path}: no such object file") from None
    except tomllib.TOMLDecodeError as err:
        raise EvtjaxError(f"{path}: not valid TOML: {err}") from None
    spec = parse_object(raw, path)
    for field in dataclasses.fields(spec):
        value = getattr(spec, field.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    _PARSED[key] = spec
    return spec


def load_library(directory: str | Path | None = None) -> dict[str, ObjectSpec]:
    """Every `*.toml` under `directory`, by object name; default assets/objects and then the
    user's objects (user_objects_dir, where it exists)."""
    if directory is None:
        files = library_files()
        user = user_objects_dir()
        files += sorted(user.glob("*.toml")) if user.is_dir() else []
    else:
        directory = Path(directory)
        files = sorted(directory.rglob("*.toml"))
        if not files:
            raise EvtjaxError(f"{directory}: no object files (*.toml) found")
    library: dict[str, ObjectSpec] = {}
    for file in files:
        spec = load_object(file)
        if spec.name in library:
            raise input_error(file, "name", "a name no other object has", spec.name)
        library[spec.name] = spec
    return library


def library_files() -> list[Path]:
    """The shipped objects' asset files (assets/objects, the MIT objects included)."""
    directory = assets_dir() / "objects"
    files = sorted(directory.rglob("*.toml"))
    if not files:
        raise EvtjaxError(f"{directory}: no object files (*.toml) found")
    return files


def get_object(name: str, directory: str | Path | None = None) -> ObjectSpec:
    """An object by name (the library, then the user's objects), or an asset file by path (a
    name ending in .toml or holding a path separator), as every command's --object takes it."""
    if str(name).endswith(".toml") or os.sep in str(name):
        return load_object(name)
    library = load_library(directory)
    if name not in library:
        raise EvtjaxError(f"unknown object {name!r}; expected one of: {', '.join(library)}")
    return library[name]


def true_com(
    spec: ObjectSpec,
    com=None,
    blocks: str | None = None,
    *,
    default: str | None = "A",
    source: str = "true CoM",
    fields: tuple[str, str] = ("com", "blocks"),
) -> tuple[np.ndarray, str | None]:
    """The true CoM (2,) m in O and the lead-block configuration for mass and inertia (None:
    the shell alone), from `com` ((2,) m, a point inside the convex hull) or the configuration
    `blocks` (`default` where the object has it; with neither, the outline's centroid, the
    origin). The one true-CoM choice of a simulated trial (estimate, translate, push).
    EvtjaxError names `source` and the field (`fields`: com's and blocks' names there)."""
    com_field, blocks_field = fields
    if blocks is not None and blocks not in spec.configs:
        raise EvtjaxError(
            f"{source}: {blocks_field}: {spec.name} has no lead-block configuration {blocks}; "
            f"expected one of {sorted(spec.configs) or 'none'}"
        )
    if com is not None:
        point = np.asarray(com, dtype=float)
        if not spec.polygon.convex_hull.buffer(1e-9).contains(shapely.Point(point)):
            # A field in mm (a flag) shows the point in mm, as it was typed.
            got = f"{point[0] * 1e3:g},{point[1] * 1e3:g}" if com_field.endswith("mm") else com
            raise input_error(
                source, com_field, f"a point inside the convex hull of {spec.name}", got
            )
        return point, blocks
    name = blocks or (default if default in spec.configs else None)
    if name is None:
        return (np.zeros(2) if spec.given_com is None else spec.given_com), None
    return spec.mass_properties(name).com_xy, name


_TOP_KEYS = {
    "name",
    "category",
    "description",
    "thickness_mm",
    "shell_mass_g",
    "dataset_origin_mm",
    "com_mm",
    "edges",
    "blocks",
    "configs",
}
_BLOCK_KEYS = {"mass_g", "size_mm", "cells_mm"}
_EDGE_KEYS = {
    "line": {"kind", "from_mm"},
    "polyline": {"kind", "from_mm", "points_mm"},
    "arc": {"kind", "from_mm", "center_mm", "ccw"},
    "ellipse": {"kind", "from_mm", "center_mm", "semi_axes_mm", "rotation_deg", "ccw"},
}


def parse_object(raw: dict, path: Path) -> ObjectSpec:
    """An asset's table (as TOML gives it) to a validated ObjectSpec; `path` names it in errors.
    Objects built in code (evtjax.procedural) come through here too."""
    _check_keys(raw, _TOP_KEYS, path, "")
    name = _string(raw, "name", path)
    category = _string(raw, "category", path)
    if category not in CATEGORIES:
        raise input_error(path, "category", f"one of {', '.join(CATEGORIES)}", category)
    thickness = _positive(raw, "thickness_mm", path) * 1e-3
    shell_mass = _positive(raw, "shell_mass_g", path) * 1e-3
    origin_mm = raw.get("dataset_origin_mm")
    if origin_mm is not None:
        origin_mm = _point(origin_mm, path, "dataset_origin_mm")

    raw_edges = raw.get("edges")
    if not isinstance(raw_edges, list) or not raw_edges:
        raise input_error(path, "edges", "a non-empty array of tables [[edges]]")
    points_mm, segment_edge, kinds, normals = _sample_outline(raw_edges, path)
    outline_mm = np.asarray(points_mm)

    polygon = Polygon(outline_mm)
    if not polygon.is_valid:
        reason = shapely.is_valid_reason(polygon)
        raise input_error(path, "edges", "a simple outline (no self-intersection)", reason)
    signed_area = geometry.signed_area(outline_mm)
    if signed_area <= 0:
        got = "zero area" if signed_area == 0 else "clockwise order"
        raise input_error(path, "edges", "a counter-clockwise outline with positive area", got)

    centroid_mm = np.asarray(polygon.centroid.coords[0])
    outline = (outline_mm - centroid_mm) * 1e-3
    edges = _edge_table(segment_edge, kinds)

    cells, block_mass, block_size, configs = _parse_blocks(
        raw, path, polygon, centroid_mm, thickness
    )
    given_com = None
    if "com_mm" in raw:
        com_mm = _point(raw["com_mm"], path, "com_mm")
        if not polygon.convex_hull.contains(shapely.Point(com_mm)):
            raise input_error(
                path, "com_mm", "a point inside the outline's convex hull", raw["com_mm"]
            )
        given_com = (com_mm - centroid_mm) * 1e-3

    return ObjectSpec(
        name=name,
        category=category,
        source=path,
        outline=outline,
        segment_edge=np.asarray(segment_edge),
        segment_normals=_segment_normals(outline_mm, normals),
        edges=edges,
        thickness=thickness,
        shell_mass=shell_mass,
        block_mass=block_mass,
        block_size=block_size,
        cells=cells,
        configs=configs,
        dataset_origin=None if origin_mm is None else (origin_mm - centroid_mm) * 1e-3,
        description=str(raw.get("description", "")),
        given_com=given_com,
    )


def _parse_blocks(
    raw: dict, path: Path, polygon: Polygon, centroid_mm: np.ndarray, thickness: float
):
    """Lead-block cells (K, 2) m in O, block mass (kg) and size (3,) m, and the configurations."""
    if "blocks" not in raw and "configs" not in raw:  # an object without lead blocks
        return np.zeros((0, 2)), 0.0, np.zeros(3), {}
    blocks = raw.get("blocks")
    if not isinstance(blocks, dict):
        raise input_error(path, "blocks", "a table [blocks] with mass_g, size_mm, cells_mm")
    _check_keys(blocks, _BLOCK_KEYS, path, "blocks.")
    block_mass = _positive(blocks, "mass_g", path, "blocks.") * 1e-3
    size = blocks.get("size_mm")
    if not (
        isinstance(size, list) and len(size) == 3 and all(_is_number(s) and s > 0 for s in size)
    ):
        raise input_error(path, "blocks.size_mm", "three positive numbers [x, y, z]", size)
    block_size = np.asarray(size, dtype=float) * 1e-3
    if block_size[2] > thickness:
        raise input_error(path, "blocks.size_mm", "a block height within thickness_mm", size)
    raw_cells = blocks.get("cells_mm")
    if not isinstance(raw_cells, list) or not raw_cells:
        raise input_error(path, "blocks.cells_mm", "a non-empty array of [x, y] cell centres")
    cells_mm = np.array([_point(c, path, f"blocks.cells_mm[{i}]") for i, c in enumerate(raw_cells)])
    for i, centre in enumerate(cells_mm):
        half = block_size[:2] * 1e3 / 2
        square = shapely.box(*(centre - half), *(centre + half))
        if not polygon.buffer(1e-6).contains(square):
            raise input_error(
                path,
                f"blocks.cells_mm[{i}]",
                "a cell whose block lies inside the outline",
                centre.tolist(),
            )
    cells = (cells_mm - centroid_mm) * 1e-3

    raw_configs = raw.get("configs")
    if not isinstance(raw_configs, dict) or not raw_configs:
        raise input_error(path, "configs", "a table [configs] of NAME = [cell indices]")
    configs: dict[str, tuple[int, ...]] = {}
    for config_name, indices in raw_configs.items():
        field = f"configs.{config_name}"
        if not (isinstance(indices, list) and indices and all(type(i) is int for i in indices)):
            raise input_error(path, field, "a non-empty array of cell indices", indices)
        for i in indices:
            if not 0 <= i < len(cells):
                raise input_error(path, field, f"cell indices in 0..{len(cells) - 1}", i)
        if len(set(indices)) != len(indices):
            raise input_error(path, field, "each cell at most once", indices)
        configs[config_name] = tuple(indices)
    return cells, block_mass, block_size, configs


def _sample_outline(raw_edges: list, path: Path) -> tuple[list, list, list, list]:
    """Polyline vertices (mm), the edge of each segment, each edge's kind, and per vertex the
    curve's exact inward normals at the start and end of its segment (None off curves)."""
    starts = []
    for i, edge in enumerate(raw_edges):
        field = f"edges[{i}]"
        if not isinstance(edge, dict):
            raise input_error(path, field, "a table with kind and from_mm", edge)
        kind = edge.get("kind")
        if kind not in EDGE_KINDS:
            raise input_error(path, f"{field}.kind", f"one of {', '.join(EDGE_KINDS)}", kind)
        _check_keys(edge, _EDGE_KEYS[kind], path, f"{field}.")
        starts.append(_point(edge.get("from_mm"), path, f"{field}.from_mm"))

    points, segment_edge, kinds, normals = [], [], [], []
    for i, edge in enumerate(raw_edges):
        field = f"edges[{i}]"
        start, end = starts[i], starts[(i + 1) % len(starts)]
        if edge["kind"] == "line":
            if len(raw_edges) == 1 or np.linalg.norm(end - start) < SAME_POINT_M * 1e3:
                raise input_error(path, field, "a line to a different next point", start.tolist())
            piece, piece_normals = [start], [None]
        elif edge["kind"] == "polyline":
            inner = edge.get("points_mm")
            if not isinstance(inner, list) or not inner:
                raise input_error(path, f"{field}.points_mm", "a non-empty array of [x, y] points")
            piece = [start] + [
                _point(q, path, f"{field}.points_mm[{j}]") for j, q in enumerate(inner)
            ]
            piece_normals = [None] * len(piece)
        else:
            piece, piece_normals = _sample_curve(
                edge, start, end, path, field, closed=len(raw_edges) == 1
            )
        points.extend(piece)
        normals.extend(piece_normals)
        segment_edge.extend([i] * len(piece))
        kinds.append(edge["kind"])
    return points, segment_edge, kinds, normals


def _segment_normals(outline: np.ndarray, curve_normals: list) -> np.ndarray:
    """(V, 2, 2) segment_normals (ObjectSpec): the curve's where given, else the segment's."""
    chord = np.roll(outline, -1, axis=0) - outline
    own = geometry.left_normal(chord / np.linalg.norm(chord, axis=1, keepdims=True))
    result = np.repeat(own[:, None, :], 2, axis=1)
    for v, pair in enumerate(curve_normals):
        if pair is not None:
            result[v] = pair
    return result


def _sample_curve(edge: dict, start, end, path: Path, field: str, closed: bool):
    """Points of an arc or ellipse segment from `start` up to (not including) `end`, in mm, and
    for each the curve's exact inward normals ((2, 2): at it and at the next point)."""
    center = _point(edge.get("center_mm"), path, f"{field}.center_mm")
    ccw = edge.get("ccw", True)
    if not isinstance(ccw, bool):
        raise input_error(path, f"{field}.ccw", "true or false", ccw)
    if edge["kind"] == "arc":
        radius = float(np.linalg.norm(start - center))
        axes, rotation = np.array([radius, radius]), 0.0
    else:
        axes_raw = edge.get("semi_axes_mm")
        if not (
            isinstance(axes_raw, list)
            and len(axes_raw) == 2
            and all(_is_number(a) and a > 0 for a in axes_raw)
        ):
            raise input_error(
                path, f"{field}.semi_axes_mm", "two positive numbers [a, b]", axes_raw
            )
        axes = np.asarray(axes_raw, dtype=float)
        rotation_deg = edge.get("rotation_deg", 0.0)
        if not _is_number(rotation_deg):
            raise input_error(path, f"{field}.rotation_deg", "a number", rotation_deg)
        rotation = math.radians(rotation_deg)

    def parameter(point: np.ndarray, name: str) -> float:
        c, s = math.cos(rotation), math.sin(rotation)
        local = np.array([[c, s], [-s, c]]) @ (point - center) / axes
        if abs(np.linalg.norm(local) - 1) > 1e-3:
            raise input_error(
                path, f"{field}.{name}", f"a point on the {edge['kind']}", point.tolist()
            )
        return math.atan2(local[1], local[0])

    t0 = parameter(start, "from_mm")
    t1 = parameter(end, "from_mm of the next edge")
    sweep = (t1 - t0) % (2 * math.pi) if ccw else -((t0 - t1) % (2 * math.pi))
    if closed or abs(sweep) < 1e-9:
        sweep = 2 * math.pi if ccw else -2 * math.pi
    # Steps even in the normal's direction phi (local frame: phi = atan2(sin t / b, cos t / a)),
    # fine enough for the turn and, at the largest radius of curvature, for the chord.
    a, b = axes
    phi0 = _normal_angle(t0, a, b)
    turn = _normal_angle(t0 + sweep, a, b) - phi0
    turn += 2 * math.pi * round((sweep - turn) / (2 * math.pi))  # the same turns as t
    largest_radius = max(a * a / b, b * b / a)
    n = max(
        2,
        math.ceil(abs(turn) / CURVE_MAX_TURN_RAD),
        math.ceil(abs(turn) * largest_radius / (CURVE_MAX_CHORD_M * 1e3)),
    )
    phi = phi0 + turn * np.arange(n + 1) / n
    t = phi + _wrap(np.arctan2(b * np.sin(phi), a * np.cos(phi)) - phi)
    t[0], t[-1] = t0, t0 + sweep  # exactly the given ends
    rotate = np.array(
        [[math.cos(rotation), math.sin(rotation)], [-math.sin(rotation), math.cos(rotation)]]
    )
    local = np.stack([a * np.cos(t), b * np.sin(t)], axis=1)
    # Inward: towards the centre on a counter-clockwise sweep, away from it on a clockwise one.
    normal = -math.copysign(1.0, sweep) * np.stack([np.cos(phi), np.sin(phi)], axis=1) @ rotate
    points = center + local[:-1] @ rotate
    return list(points), [np.stack([normal[k], normal[k + 1]]) for k in range(n)]


def _normal_angle(t: float, a: float, b: float) -> float:
    """rad, the direction of the outward normal of the ellipse (a cos t, b sin t) at t."""
    return math.atan2(math.sin(t) / b, math.cos(t) / a)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _edge_table(segment_edge: list, kinds: list) -> tuple[Edge, ...]:
    segment_edge = np.asarray(segment_edge)
    edges = []
    for i, kind in enumerate(kinds):
        members = np.flatnonzero(segment_edge == i)
        edges.append(
            Edge(i, kind == "line", kind, int(members[0]), int(members[-1] + 1) % len(segment_edge))
        )
    return tuple(edges)


def _check_keys(table: dict, allowed: set, path: Path, prefix: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise input_error(
            path, prefix + unknown[0], f"one of the keys {', '.join(sorted(allowed))}"
        )


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _string(table: dict, key: str, path: Path) -> str:
    value = table.get(key)
    if not isinstance(value, str) or not value:
        raise input_error(path, key, "a non-empty string", value)
    return value


def _positive(table: dict, key: str, path: Path, prefix: str = "") -> float:
    value = table.get(key)
    if not _is_number(value) or value <= 0:
        raise input_error(path, prefix + key, "a positive number", value)
    return float(value)


def _point(value, path: Path, field: str) -> np.ndarray:
    if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
        raise input_error(path, field, "a point [x, y] of two numbers", value)
    return np.asarray(value, dtype=float)
