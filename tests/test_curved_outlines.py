"""The physics outline of every curved object keeps its facet normals within the configured bound
of the asset's exact normal, checked against the asset TOML's own curves (circle and ellipse
gradients, the polyline's segments), not the loader's sampling."""

import math
import tomllib

import numpy as np
import pytest

from evtjax.objects import library_files, load_object
from evtjax.sim.scene import SceneConfig, physics_outline

CURVED = [
    f
    for f in library_files()
    if any(e["kind"] != "line" for e in tomllib.loads(f.read_text())["edges"])
]
ON_CURVE_MM = 1e-6  # a vertex this close to a curve lies on it


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _curve_normal(edge: dict, p: np.ndarray) -> np.ndarray | None:
    """The exact normal direction (2,) of an arc or ellipse edge at p (asset frame, mm), or None
    where p is not on that curve."""
    c = np.asarray(edge["center_mm"], float)
    if edge["kind"] == "arc":
        r = np.linalg.norm(np.asarray(edge["from_mm"], float) - c)
        return _unit(p - c) if abs(np.linalg.norm(p - c) - r) < ON_CURVE_MM else None
    a, b = edge["semi_axes_mm"]
    t = math.radians(edge.get("rotation_deg", 0.0))
    rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    local = rot.T @ (p - c)
    if abs((local[0] / a) ** 2 + (local[1] / b) ** 2 - 1) > ON_CURVE_MM / max(a, b):
        return None
    return _unit(rot @ np.array([local[0] / a**2, local[1] / b**2]))


def _angle_deg(n, m) -> float:
    """deg between two lines' normals (sign-free: inward or outward alike)."""
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(_unit(n), _unit(m)))))))


def _facet_errors(path, bound: float) -> tuple[list[float], int]:
    """Each curved facet's largest angle to the asset's exact normals along it, and the count."""
    raw = tomllib.loads(path.read_text())
    spec = load_object(path)
    outline = physics_outline(spec, bound)
    offset = np.asarray(raw["edges"][0]["from_mm"], float) - spec.outline[0] * 1e3
    points = outline * 1e3 + offset  # the asset's frame
    errors = []
    polylines = [e for e in raw["edges"] if e["kind"] == "polyline"]
    raw_points = [np.array([e["from_mm"], *e["points_mm"]], float) for e in polylines]
    for p, q in zip(points, np.roll(points, -1, axis=0), strict=True):
        facet = np.array([-(q - p)[1], (q - p)[0]])
        for edge in raw["edges"]:
            if edge["kind"] in ("arc", "ellipse"):
                n_p, n_q = _curve_normal(edge, p), _curve_normal(edge, q)
                if n_p is not None and n_q is not None:
                    errors.append(max(_angle_deg(facet, n_p), _angle_deg(facet, n_q)))
        for pts in raw_points:
            i = np.flatnonzero(np.linalg.norm(pts - p, axis=1) < ON_CURVE_MM)
            j = np.flatnonzero(np.linalg.norm(pts - q, axis=1) < ON_CURVE_MM)
            if len(i) and len(j) and j[0] > i[0]:  # the polyline's segments i..j-1
                seg = np.diff(pts[i[0] : j[0] + 1], axis=0)
                normals = np.column_stack([-seg[:, 1], seg[:, 0]])
                errors.append(max(_angle_deg(facet, n) for n in normals))
    return errors, len(outline)


@pytest.mark.parametrize("path", CURVED, ids=lambda p: p.stem)
def test_facet_normals_within_the_bound(path):
    bound = SceneConfig().max_normal_error
    errors, _ = _facet_errors(path, bound)
    assert len(errors) > 20, "the curve's facets were found"
    assert max(errors) <= math.degrees(bound) + 1e-6, (path.stem, max(errors))


def test_a_looser_bound_keeps_fewer_vertices_and_holds():
    """The bound is configurable: 2 deg thins the ellipse and still holds."""
    path = next(p for p in CURVED if p.stem == "ellipse")
    fine_errors, fine = _facet_errors(path, SceneConfig().max_normal_error)
    coarse_errors, coarse = _facet_errors(path, math.radians(2.0))
    assert coarse < fine / 2
    assert max(coarse_errors) <= 2.0 + 1e-6
    assert max(coarse_errors) > max(fine_errors)


def test_bound_below_the_assets_is_refused():
    from evtjax.errors import EvtjaxError

    with pytest.raises(EvtjaxError, match="max_normal_error"):
        SceneConfig(max_normal_error=math.radians(0.1))
