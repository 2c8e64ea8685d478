"""`evtjax objects add` / evtjax.add_object: a square, an L and an ellipse made each of three ways
(a polygon, a rendered PNG mask, a trimesh mesh) give the library's outline (shapely symmetric
difference), its category and the same push; bad input is one line and exit 2; a study over a
user object records the object's sha256 and refuses a resume after it changed."""

import json
import os

import cv2
import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

import evtjax
from evtjax.cli import main
from evtjax.objects import get_object, load_library

trimesh = pytest.importorskip("trimesh")

SHAPES = ("rectangle", "l-shape", "ellipse")
PX_PER_MM = 8.0
THICKNESS_MM = 15.0
# Symmetric difference over the library outline's area: a polygon or mesh of the library's own
# vertices is the outline itself (the mesh's up to float rounding, and both within the
# normal-rule thinning of polyline curves); a mask is traced at 8 px/mm (0.125 mm pixels).
AREA_TOL = {"polygon": 1e-3, "mask": 1e-2, "mesh": 1e-3}


@pytest.fixture
def objects_dir(tmp_path, monkeypatch):
    directory = tmp_path / "objects"
    monkeypatch.setenv("EVTJAX_OBJECTS_PATH", str(directory))
    return directory


def _outline_mm(name: str) -> np.ndarray:
    return get_object(name).outline * 1e3


def _mask(name: str, path) -> None:
    """A binary PNG of the library outline at PX_PER_MM (pixel centres at (j + 0.5) / px)."""
    mm = _outline_mm(name)
    lo = mm.min(0) - 5
    size = np.ceil((mm.max(0) - lo + 5) * PX_PER_MM).astype(int)
    pts = (mm - lo) * PX_PER_MM
    pts[:, 1] = size[1] - 1 - pts[:, 1]
    image = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillPoly(image, [np.round(pts * 16).astype(np.int32)], 255, shift=4)
    cv2.imwrite(str(path), image)


def _prism(name: str, path) -> None:
    """An STL prism of the library outline, THICKNESS_MM high (triangulated by shapely)."""
    mm = _outline_mm(name)
    key = {tuple(np.round(q, 9)): i for i, q in enumerate(mm)}
    triangles = shapely.get_parts(shapely.constrained_delaunay_triangles(Polygon(mm)))
    faces = [[key[tuple(np.round(q, 9))] for q in t.exterior.coords[:3]] for t in triangles]
    trimesh.creation.extrude_triangulation(mm, np.array(faces), THICKNESS_MM).export(str(path))


def _source(name: str, way: str, tmp_path):
    if way == "polygon":
        return _outline_mm(name).tolist(), {}
    if way == "mask":
        _mask(name, tmp_path / f"{name}.png")
        return tmp_path / f"{name}.png", {"px_per_mm": PX_PER_MM}
    _prism(name, tmp_path / f"{name}.stl")
    return tmp_path / f"{name}.stl", {}


@pytest.mark.parametrize("way", ["polygon", "mask", "mesh"])
@pytest.mark.parametrize("name", SHAPES)
def test_import_gives_the_library_outline_and_category(name, way, objects_dir, tmp_path):
    source, extra = _source(name, way, tmp_path)
    mass = {"density_g_cm3": 1.2} if way == "mesh" else {"mass_g": 100.0, "thickness_mm": 15.0}
    with pytest.warns() if name == "l-shape" else _no_warning():
        spec = evtjax.add_object(f"my-{name}", source, **mass, **extra)
    reference = get_object(name)
    diff = reference.polygon.symmetric_difference(spec.polygon).area / reference.area
    assert diff < AREA_TOL[way], (name, way, diff)
    assert spec.category == reference.category
    assert (objects_dir / f"my-{name}.toml").is_file()
    assert evtjax.load_object(f"my-{name}").name == f"my-{name}"  # by name, as every command
    if way == "mesh":  # mass and height from the mesh: 1.2 g/cm^3 over its volume
        assert spec.thickness == pytest.approx(THICKNESS_MM * 1e-3)
        volume_cm3 = reference.area * 1e4 * THICKNESS_MM / 10
        assert spec.shell_mass * 1e3 == pytest.approx(1.2 * volume_cm3, rel=1e-3)


class _no_warning:
    def __enter__(self):
        import warnings

        self._catch = warnings.catch_warnings()
        self._catch.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc):
        self._catch.__exit__(*exc)


@pytest.mark.parametrize("name", SHAPES)
def test_a_traced_object_pushes_like_the_library_one(name, objects_dir, tmp_path):
    """The least exact import (the mask) against the library object: the same quasi-static push
    (contact on the bottom side, 40% along the bounding box, pushing +y, CoM at the centroid),
    in O, where the two frames agree to the tracing's centroid shift."""
    source, extra = _source(name, "mask", tmp_path)
    with pytest.warns() if name == "l-shape" else _no_warning():
        evtjax.add_object(f"my-{name}", source, mass_g=100.0, thickness_mm=15.0, **extra)
    results = []
    for obj in (name, f"my-{name}"):
        spec = evtjax.load_object(obj)
        x0, y0, x1, _ = spec.polygon.bounds
        contact = (x0 + 0.4 * (x1 - x0), y0)
        out = evtjax.push(obj, contact, (0.0, 1.0), com=(0.0, 0.0), mu_p=0.3, engine="quasistatic")
        results.append(out)
    ref, mine = results
    assert ref.touched and mine.touched
    assert abs(np.degrees(mine.dtheta - ref.dtheta)) < 1.0
    assert np.linalg.norm(mine.displacement - ref.displacement) < 1e-3


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--polygon", "0,0;50,0;0,50;50,50"], "self-intersection"),
        (["--polygon", "0,0;50,0"], "at least three"),
        (["--mask", "EMPTY"], "a mask with an object"),
        (["--mesh", "OPEN"], "watertight"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, expected, objects_dir, tmp_path, capsys):
    cv2.imwrite(str(tmp_path / "empty.png"), np.zeros((40, 40), np.uint8))
    box = trimesh.creation.box((40, 40, 10))
    trimesh.Trimesh(box.vertices, box.faces[:-2]).export(str(tmp_path / "open.stl"))
    files = {"EMPTY": str(tmp_path / "empty.png"), "OPEN": str(tmp_path / "open.stl")}
    args = [files.get(a, a) for a in args] + ["--px-per-mm", "4", "--mass-g", "50"]
    assert main(["objects", "add", "part", *args, "--thickness-mm", "10"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err.lower(), err
    assert not objects_dir.exists() or not list(objects_dir.iterdir())


def test_a_library_name_and_an_unwritable_directory_are_refused(objects_dir, tmp_path, capsys):
    square = ["--polygon", "0,0;50,0;50,50;0,50", "--mass-g", "50", "--thickness-mm", "10"]
    assert main(["objects", "add", "rectangle", *square]) == 2
    assert "a name no library object has" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("")
    os.environ["EVTJAX_OBJECTS_PATH"] = str(blocker / "objects")  # under a file: no directory
    assert main(["objects", "add", "square", *square]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write the object there" in err


def test_cli_adds_lists_and_warns(objects_dir, capsys):
    # A 200 x 100 mm part with a 3 mm notch side: too wide for the jaw, and a sliver edge.
    outline = "0,0;200,0;200,100;103,100;100,97;0,97"
    args = ["objects", "add", "plate", "--polygon", outline, "--mass-g", "300", "--com-mm=90,50"]
    assert main([*args, "--thickness-mm", "8"]) == 0
    out, err = capsys.readouterr()
    assert "plate: concave_polygonal" in out
    assert "85 mm" in err and "shorter than the finger's radius" in err
    spec = load_library()["plate"]
    assert get_object(str(objects_dir / "plate.toml")).name == "plate"  # --object by path
    assert spec.given_com * 1e3 == pytest.approx(np.array([90, 50]) - _centroid(outline), abs=1e-6)
    assert main(["objects", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)["objects"]}
    assert rows["plate"]["user"] and not rows["rectangle"]["user"]


def _centroid(text: str) -> np.ndarray:
    pts = [[float(v) for v in p.split(",")] for p in text.split(";")]
    return np.asarray(Polygon(pts).centroid.coords[0])


def test_a_study_over_a_user_object_records_and_checks_it(objects_dir, tmp_path):
    from evtjax.errors import EvtjaxError
    from evtjax.study.loading import load_studies
    from evtjax.study.runner import run_study

    evtjax.add_object("block", "0,0;60,0;60,40;0,40", mass_g=80.0, thickness_mm=10.0)
    study_file = tmp_path / "mine.toml"
    study_file.write_text(
        'name = "mine"\nexperiment = "single_push"\nobjects = ["block", "rectangle"]\n'
        'trials = 8\nchunk_size = 8\nseed = 1\n[physics]\nengine = "mvt"\n'
        '[true]\nmu_p = {uniform = [0.1, 0.5]}\ncom = "hull"\n'
        "[assumed]\ndelta_deg = {uniform = [0.0, 5.0]}\n"
    )
    out = tmp_path / "run"
    run_study(load_studies(study_file)[0], out, stop_after=1)
    manifest = json.loads((out / "manifest.json").read_text())
    record = manifest["object_files"]["block"]
    assert record["file"] == str(objects_dir / "block.toml") and len(record["sha256"]) == 64
    run_study(load_studies(study_file)[0], out)  # resumes: the object is unchanged
    assert json.loads((out / "manifest.json").read_text())["chunks_done"] == [0, 1]
    (objects_dir / "block.toml").write_text(
        (objects_dir / "block.toml").read_text().replace("80.000000", "90.000000")
    )
    with pytest.raises(EvtjaxError, match="object 'block' changed"):
        run_study(load_studies(study_file)[0], out)
