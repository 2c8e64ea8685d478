"""A user's own object: a polygon, a binary image mask or a mesh → an asset TOML in the user's
object directory (objects.user_objects_dir), checked and loaded like the library's.

Every import ends as an outline in mm, counter-clockwise. Its corners are the vertices (or, for
a traced mask, the pixels) where it turns by CORNER_TURN_RAD or more; between two corners a single
segment is a straight `line` edge and anything longer a curved `polyline`, whose vertices keep the
normal-turn rule of the library's curves (facet normals within CURVE_NORMAL_ERROR_RAD of the
curve's). The category (convex or concave, polygonal or curved) follows from that outline.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Polygon

from evtjax import geometry
from evtjax.errors import EvtjaxError, input_error
from evtjax.objects import (
    CORNER_TURN_RAD,
    CURVE_MAX_CHORD_M,
    CURVE_MAX_TURN_RAD,
    CURVE_NORMAL_ERROR_RAD,
    FINGER_RADIUS_M,
    ObjectSpec,
    library_files,
    load_object,
    parse_object,
    thin_by_normal,
    user_objects_dir,
)

NAME = re.compile(r"[a-z0-9][a-z0-9_-]{0,63}")
MASK_SUFFIXES = (".png",)
MESH_SUFFIXES = (".stl", ".obj", ".ply")
POLYGON_SUFFIXES = (".csv", ".json")
FOOTPRINTS = ("section", "projection", "hull")
# The widest opening of the parallel jaw (scene.SceneConfig.max_stroke), and the sizes a single
# 5 mm finger pushes sensibly: a part under four finger radii across is mostly finger.
JAW_MAX_STROKE_MM = 85.0
MIN_SIZE_MM = 4 * FINGER_RADIUS_M * 1e3
MAX_SIZE_MM = 400.0
# A traced mask's corner shows as a turn over this many pixels either side (a pixel step over it
# turns the contour by 7 deg, half CORNER_TURN_RAD); a curve of radius under about 2 x this /
# CORNER_TURN_RAD pixels (61 px) reads as a corner too.
CORNER_WINDOW_PX = 8
CORNER_SMOOTH_PX = 2.0
# Nearly collinear input vertices (turn below this) are dropped: they are no corner and no curve.
COLLINEAR_RAD = 1e-6


@dataclasses.dataclass(frozen=True)
class Footprint:
    """What an import gives before the checks: the outline (V, 2) mm, counter-clockwise, and
    what the source itself knows (a mesh: its height and its uniform-density mass properties)."""

    outline_mm: np.ndarray
    traced: bool = False
    thickness_mm: float | None = None
    volume_mm3: float | None = None
    com_mm: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class MassInput:
    """mass_g or density_g_cm3 (one of them), thickness_mm, and an optional com_mm (x, y)."""

    mass_g: float | None = None
    thickness_mm: float | None = None
    com_mm: tuple[float, float] | None = None
    density_g_cm3: float | None = None


@dataclasses.dataclass(frozen=True)
class Imported:
    """An added object: its spec, its file and the warnings of the checks."""

    spec: ObjectSpec
    path: Path
    warnings: tuple[str, ...]


# ---------------------------------------------------------------------------------------------
# Sources → outlines


def read_source(source, px_per_mm: float | None = None, footprint: str = "section") -> Footprint:
    """The outline of `source`: points ((V, 2) mm), a "x,y;x,y;..." string, or a file by its
    suffix (.csv/.json vertices, .png mask with px_per_mm, .stl/.obj/.ply mesh)."""
    if not isinstance(source, str | os.PathLike):
        return Footprint(_polygon_points(source, "polygon"))
    text = os.fspath(source)
    suffix = Path(text).suffix.lower()
    if ";" in text and suffix not in POLYGON_SUFFIXES + MASK_SUFFIXES + MESH_SUFFIXES:
        return Footprint(_polygon_points(_parse_pairs(text), "--polygon"))
    path = Path(text)
    if not path.is_file():
        raise EvtjaxError(f"{path}: no such file (expected a polygon, mask or mesh file)")
    if suffix in POLYGON_SUFFIXES:
        return Footprint(_polygon_points(_read_vertex_file(path), str(path)))
    if suffix in MASK_SUFFIXES:
        return Footprint(trace_mask(path, px_per_mm), traced=True)
    if suffix in MESH_SUFFIXES:
        return mesh_footprint(path, footprint)
    raise input_error(
        path, "suffix", f"one of {', '.join(POLYGON_SUFFIXES + MASK_SUFFIXES + MESH_SUFFIXES)}"
    )


def _parse_pairs(text: str) -> list:
    try:
        return [[float(v) for v in pair.split(",")] for pair in text.strip().strip(";").split(";")]
    except ValueError:
        raise input_error("--polygon", "points", '"x,y;x,y;..." in mm', text) from None


def _read_vertex_file(path: Path) -> list:
    """Vertices from CSV (x,y per line, an optional header) or JSON ([[x, y], ...] or
    {"vertices_mm": [...]})."""
    text = path.read_text()
    if path.suffix.lower() == ".json":
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as err:
            raise EvtjaxError(f"{path}: not valid JSON: {err}") from None
        return raw.get("vertices_mm") if isinstance(raw, dict) else raw
    rows = [line.split(",") for line in text.splitlines() if line.strip()]
    if rows and not _is_float(rows[0][0]):
        rows = rows[1:]  # a header line
    try:
        return [[float(v) for v in row] for row in rows]
    except ValueError:
        raise input_error(path, "rows", "x,y numbers in mm, one vertex a line") from None


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _polygon_points(points, where: str) -> np.ndarray:
    """(V, 2) mm counter-clockwise, checked simple, without a repeated closing vertex."""
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise input_error(where, "vertices", "a list of [x, y] points in mm") from None
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3 or not np.all(np.isfinite(p)):
        raise input_error(where, "vertices", "at least three [x, y] points in mm", p.shape)
    if np.allclose(p[0], p[-1]):
        p = p[:-1]
    polygon = Polygon(p)
    if not polygon.is_valid or polygon.area <= 0:
        reason = "zero area" if polygon.is_valid else shapely.is_valid_reason(polygon)
        raise input_error(where, "vertices", "a simple polygon (no self-intersection)", reason)
    return geometry.counter_clockwise(p)


def trace_mask(path: Path, px_per_mm: float | None) -> np.ndarray:
    """(V, 2) mm: the largest outer contour of a binary PNG mask (nonzero = object; OpenCV),
    y up, origin at the image's bottom-left corner; corners kept, curves smoothed by a spline
    and sampled by the normal's turn (_trace_curves)."""
    import cv2

    if not (px_per_mm and px_per_mm > 0):
        raise input_error(path, "--px-per-mm", "a positive scale (pixels per mm) for a mask")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise EvtjaxError(f"{path}: not an image OpenCV can read")
    mask = (image > 127).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contours = [c[:, 0, :].astype(float) for c in contours if len(c) >= 8]
    if not contours:
        raise input_error(path, "pixels", "a mask with an object (pixels above 127)", "none")
    pixels = max(contours, key=lambda c: abs(geometry.signed_area(c)))
    # Pixel centres to a y-up frame; the contour runs through the boundary pixels' centres, so
    # it is half a pixel inside the shape: move it out by that along the normal.
    points = np.column_stack([pixels[:, 0], image.shape[0] - 1 - pixels[:, 1]])
    points = _trace_curves(geometry.counter_clockwise(points))
    grown = Polygon(points).buffer(0.5, join_style="mitre", mitre_limit=10.0)
    return geometry.counter_clockwise(np.asarray(grown.exterior.coords)[:-1]) / px_per_mm


def _trace_curves(pixels: np.ndarray) -> np.ndarray:
    """A pixel contour (N, 2) px, counter-clockwise → outline vertices in px: corners where the
    contour turns by CORNER_TURN_RAD over CORNER_WINDOW_PX either side, straight runs between
    corners as one segment, the rest a smoothing spline sampled by the normal's turn."""
    from scipy.ndimage import gaussian_filter1d

    dense = _resample(pixels, 1.0)
    # The turn is read on a lightly smoothed copy: pixel stairs alone turn it by up to 14 deg.
    smooth = gaussian_filter1d(dense, CORNER_SMOOTH_PX, axis=0, mode="wrap")
    w = CORNER_WINDOW_PX
    before, after = smooth - np.roll(smooth, w, axis=0), np.roll(smooth, -w, axis=0) - smooth
    turn = np.abs(np.arctan2(geometry.cross(before, after), np.sum(before * after, axis=1)))
    corners = _peaks(turn >= CORNER_TURN_RAD, turn)
    if len(corners) == 0:
        return _sample_spline(dense, closed=True)[:-1]
    out = []
    for a, b in zip(corners, np.roll(corners, -1), strict=True):
        run = dense[np.arange(a, b + (len(dense) if b <= a else 0) + 1) % len(dense)]
        chord = run[-1] - run[0]
        off = np.abs(geometry.cross(chord, run - run[0])) / max(np.linalg.norm(chord), 1e-9)
        out.append(run[:1] if off.max() <= 1.0 else _sample_spline(run, closed=False)[:-1])
    return np.concatenate(out)


def _peaks(mask: np.ndarray, value: np.ndarray) -> np.ndarray:
    """Indices of the largest `value` in each cyclic run of True in `mask`, in order."""
    if mask.all() or not mask.any():
        return np.zeros(0, int)
    start = int(np.flatnonzero(~mask)[0])
    order = (np.arange(len(mask)) + start) % len(mask)
    peaks, run = [], []
    for i in order:
        if mask[i]:
            run.append(i)
        elif run:
            peaks.append(max(run, key=lambda k: value[k]))
            run = []
    if run:
        peaks.append(max(run, key=lambda k: value[k]))
    return np.array(sorted(peaks))


def _resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """A closed polyline (N, 2) resampled at even arc-length `spacing`."""
    ring = shapely.LinearRing(points)
    s = np.arange(0.0, ring.length, spacing)
    return shapely.get_coordinates(shapely.line_interpolate_point(ring, s))


def _sample_spline(run: np.ndarray, closed: bool) -> np.ndarray:
    """A smoothing cubic spline through pixel points (scipy, residual about 0.3 px per point),
    sampled so that its normal turns by at most CURVE_MAX_TURN_RAD between vertices (the
    library's rule) and no chord exceeds 2 mm-equivalent pixels; both ends included."""
    from scipy import interpolate

    pts = run[:-1] if closed else run
    smooth = len(pts) * 0.3**2
    tck, _ = interpolate.splprep(pts.T, s=smooth, per=int(closed), k=3)
    u = np.linspace(0.0, 1.0, 40 * len(pts) + 1)
    xy = np.column_stack(interpolate.splev(u, tck))
    dx, dy = interpolate.splev(u, tck, der=1)
    angle = np.unwrap(np.arctan2(dy, dx))
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    keep, last = [0], 0
    for k in range(1, len(u)):
        too_far = length[k] - length[last] > CURVE_MAX_CHORD_M * 1e3  # mm-scale px: conservative
        if abs(angle[k] - angle[last]) > CURVE_MAX_TURN_RAD or too_far:
            last = max(k - 1, last + 1)
            keep.append(last)
    if keep[-1] != len(u) - 1:
        keep.append(len(u) - 1)
    if not closed:
        xy[0], xy[-1] = run[0], run[-1]  # the corners themselves
    return xy[keep]


def mesh_footprint(path: Path, footprint: str = "section") -> Footprint:
    """The footprint of a watertight mesh (mm, z up, resting on its lowest point; trimesh): its
    section at mid-height (where the finger touches), its full projection on the table, or that
    projection's convex hull; its height, volume and centre of mass."""
    if footprint not in FOOTPRINTS:
        raise input_error(path, "--footprint", f"one of {', '.join(FOOTPRINTS)}", footprint)
    try:
        import trimesh
    except ImportError:
        raise EvtjaxError(
            f"{path}: reading a mesh needs trimesh: pip install 'evtjax[mesh]'"
        ) from None
    try:
        mesh = trimesh.load_mesh(str(path), process=True)
    except Exception as err:  # trimesh raises many kinds for a broken file
        raise EvtjaxError(f"{path}: not a mesh trimesh can read: {err}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise input_error(path, "mesh", "one triangle mesh")
    if not mesh.is_watertight:
        raise input_error(path, "mesh", "a watertight (closed) mesh", "open edges")
    z0, z1 = mesh.bounds[:, 2]
    if footprint == "section":
        # The section's segments (trimesh), joined into loops by shapely.
        segments = trimesh.intersections.mesh_plane(mesh, [0, 0, 1], [0, 0, (z0 + z1) / 2])
        lines = shapely.linestrings(np.round(segments[:, :, :2], 9))
        loops = list(shapely.get_parts(shapely.polygonize(lines))) if len(segments) else []
        loops = [p for p in loops if p.is_valid and p.area > 0]
        if not loops:
            raise input_error(path, "mesh", "a mesh with a cross-section at mid-height")
        shape = max(loops, key=lambda p: p.area)
    else:
        triangles = [Polygon(t[:, :2]) for t in mesh.triangles]
        shape = shapely.union_all([t for t in triangles if t.area > 0])
        shape = shape.convex_hull if footprint == "hull" else shape
        if shape.geom_type != "Polygon":
            shape = max(shapely.get_parts(shape), key=lambda p: p.area)
    outline = np.asarray(shapely.simplify(shape, 1e-6).exterior.coords)[:-1]
    return Footprint(
        _polygon_points(outline, str(path)),
        thickness_mm=float(z1 - z0),
        volume_mm3=float(mesh.volume),
        com_mm=np.asarray(mesh.center_mass, dtype=float),
    )


# ---------------------------------------------------------------------------------------------
# Outline → asset table


def outline_edges(outline_mm: np.ndarray) -> list[dict]:
    """TOML edge tables of an outline (V, 2) mm, counter-clockwise: a `line` from each corner
    followed by a single segment, a `polyline` (thinned by the normal's turn) for each longer
    run between corners, one closed polyline where there is no corner."""
    p = np.asarray(outline_mm, dtype=float)
    turn = _turn_angles(p)
    p = p[np.abs(turn) >= COLLINEAR_RAD]
    turn = _turn_angles(p)
    corners = np.flatnonzero(np.abs(turn) >= CORNER_TURN_RAD)
    if len(corners) == 0:
        corners = np.array([0])
    edges = []
    for a, b in zip(corners, np.roll(corners, -1), strict=True):
        end = b if b > a else b + len(p)
        if end - a == 1:
            edges.append({"kind": "line", "from_mm": p[a].tolist()})
            continue
        normals = _own_normals(p)
        kept = thin_by_normal(p * 1e-3, normals, int(a), int(end), CURVE_NORMAL_ERROR_RAD)
        inner = [p[v % len(p)].tolist() for v in kept[1:-1]]
        edges.append({"kind": "polyline", "from_mm": p[a].tolist(), "points_mm": inner})
    return edges


def _turn_angles(p: np.ndarray) -> np.ndarray:
    """(V,) rad, the signed turn at each vertex of a closed polyline (> 0: left)."""
    before, after = p - np.roll(p, 1, axis=0), np.roll(p, -1, axis=0) - p
    return np.arctan2(geometry.cross(before, after), np.sum(before * after, axis=1))


def _own_normals(p: np.ndarray) -> np.ndarray:
    """(V, 2, 2): each segment's own inward normal at both its ends (a polyline's rule)."""
    chord = np.roll(p, -1, axis=0) - p
    normal = geometry.left_normal(chord / np.linalg.norm(chord, axis=1, keepdims=True))
    return np.repeat(normal[:, None, :], 2, axis=1)


def category_of(outline_mm: np.ndarray, edges: list[dict]) -> str:
    """convex or concave (the outline fills its hull to 0.1%), polygonal or curved (any
    polyline edge)."""
    polygon = Polygon(outline_mm)
    convex = polygon.area >= (1 - 1e-3) * polygon.convex_hull.area
    curved = any(e["kind"] != "line" for e in edges)
    return f"{'convex' if convex else 'concave'}_{'curved' if curved else 'polygonal'}"


def asset_table(name: str, footprint: Footprint, mass: MassInput, description: str) -> dict:
    """The asset's table (objects.parse_object's input) from a footprint and the mass inputs."""
    edges = outline_edges(footprint.outline_mm)
    outline = np.concatenate([np.array([e["from_mm"], *e.get("points_mm", [])]) for e in edges])
    thickness = mass.thickness_mm or footprint.thickness_mm
    if not (thickness and thickness > 0):
        raise input_error(name, "--thickness-mm", "a positive thickness in mm", thickness)
    if (mass.mass_g is None) == (mass.density_g_cm3 is None):
        raise input_error(name, "--mass-g / --density-g-cm3", "exactly one of the two")
    if mass.density_g_cm3 is not None and not mass.density_g_cm3 > 0:
        raise input_error(name, "--density-g-cm3", "a positive density", mass.density_g_cm3)
    volume_mm3 = footprint.volume_mm3 or Polygon(outline).area * thickness
    mass_g = mass.mass_g if mass.mass_g is not None else mass.density_g_cm3 * volume_mm3 * 1e-3
    if not mass_g > 0:
        raise input_error(name, "--mass-g", "a positive mass in g", mass_g)
    table = {
        "name": name,
        "category": category_of(outline, edges),
        "description": description,
        "thickness_mm": float(thickness),
        "shell_mass_g": float(mass_g),
        "edges": edges,
    }
    com = mass.com_mm if mass.com_mm is not None else footprint.com_mm
    if com is not None:
        table["com_mm"] = [float(com[0]), float(com[1])]
    return table


# ---------------------------------------------------------------------------------------------
# Checks and writing


def check_name(name: str, directory: Path) -> Path:
    """The new object's file in `directory`; EvtjaxError for a bad name, one that shadows a
    library object, or a file already there."""
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise input_error("objects add", "NAME", "lower-case letters, digits, - and _", name)
    shipped = {load_object(f).name for f in library_files()}
    if name in shipped:
        raise input_error("objects add", "NAME", "a name no library object has", name)
    target = directory / f"{name}.toml"
    if target.exists():
        raise EvtjaxError(f"{target}: object {name!r} exists already; remove the file first")
    return target


def object_warnings(spec: ObjectSpec) -> list[str]:
    """What a finger or the jaw will find hard: the size, the width across, sliver sides."""
    size_mm, warnings = spec.size * 1e3, []
    if not MIN_SIZE_MM <= size_mm <= MAX_SIZE_MM:
        warnings.append(
            f"{spec.name}: {size_mm:.1f} mm across, outside the {MIN_SIZE_MM:g}-{MAX_SIZE_MM:g} mm "
            "a 5 mm finger pushes sensibly"
        )
    width = _least_width(spec.hull) * 1e3
    if width > JAW_MAX_STROKE_MM:
        warnings.append(
            f"{spec.name}: {width:.1f} mm at its narrowest, wider than the {JAW_MAX_STROKE_MM:g} mm "
            "jaw opens: jaw pushes (ZMTEP, translate) cannot hold it"
        )
    lengths = spec.boundary.lengths
    short = [e.id for e in spec.edges if e.straight and lengths[e.first] < FINGER_RADIUS_M]
    if short:
        warnings.append(
            f"{spec.name}: straight edges {short} are shorter than the finger's radius "
            f"({FINGER_RADIUS_M * 1e3:g} mm): a push there touches their corners"
        )
    return warnings


def _least_width(hull: np.ndarray) -> float:
    """m, the least width of a convex polygon (H, 2) m, counter-clockwise: the smallest, over
    its edges (where the minimum lies), of how deep it reaches past the edge along its normal."""
    edge = np.roll(hull, -1, axis=0) - hull
    inward = geometry.left_normal(edge / np.linalg.norm(edge, axis=1, keepdims=True))
    depth = inward @ hull.T - np.sum(inward * hull, axis=1)[:, None]  # (edge, vertex)
    return float(depth.max(axis=1).min())


def write_asset(table: dict, target: Path) -> None:
    """The table as TOML at target, atomically; EvtjaxError where the directory cannot be
    made or written."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
        tmp.write_text(to_toml(table))
        tmp.replace(target)
    except OSError as err:
        raise EvtjaxError(
            f"{target.parent}: cannot write the object there ({err.strerror or err}); set "
            "EVTJAX_OBJECTS_PATH to a writable directory"
        ) from None


def to_toml(table: dict) -> str:
    """The asset table as TOML (the subset assets use: strings, numbers, points, [[edges]])."""

    def value(v) -> str:
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return f"{float(v):.6f}"

    lines = [f"{k} = {value(v)}" for k, v in table.items() if k != "edges"]
    for edge in table["edges"]:
        lines += ["", "[[edges]]"]
        for k, v in edge.items():
            if k == "points_mm":
                lines.append("points_mm = [\n" + "".join(f"    {value(q)},\n" for q in v) + "]")
            else:
                lines.append(f"{k} = {value(v)}")
    return "\n".join(lines) + "\n"


def add_object(name: str, source, mass: MassInput, px_per_mm=None, footprint="section"):
    """Imports `source` (read_source) as object `name` into the user's object directory;
    returns Imported (the spec as the library loads it, its file, the checks' warnings)."""
    directory = user_objects_dir()
    target = check_name(name, directory)
    shape = read_source(source, px_per_mm, footprint)
    origin = source if isinstance(source, str | os.PathLike) else "points"
    table = asset_table(name, shape, mass, f"imported by evtjax objects add from {origin}")
    spec = parse_object(table, target)  # validated before anything is written
    write_asset(table, target)
    return Imported(load_object(target), target, tuple(object_warnings(spec)))
