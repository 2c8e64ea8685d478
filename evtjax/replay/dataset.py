"""Real pushes from the MIT push dataset (Yu et al., IROS 2016): readers and frames.

Readers for the kit in ../shared/data/mit_push/ (its README gives the formats and frames): raw
recordings (`motion_surface=..._shape=..._....json`, three timestamped streams) and endpoint
files (`real_push_endpoints_<surface>_<shape>_v<speed>.json`, start and end poses of many
pushes), and a user's own recordings (`<name>.pushes.json`, docs/validation.md "Recording your
own pushes"), whose records the endpoint files' records share one reader with. Every push
becomes a `RealPushes` entry in the object frame O at push start. This is the
one module that converts from the dataset's object frame (the Vicon frame, whose origin is not the
centroid for the triangles) into O. Host-side numpy.
"""

from __future__ import annotations

import dataclasses
import math
import re
from functools import lru_cache
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import shapely

from evtjax import geometry
from evtjax.errors import input_error
from evtjax.objects import CORNER_TURN_RAD, ObjectSpec, load_library, parse_object
from evtjax.types import RealPushes
from evtjax.user_files import load_json

# The kit's pusher: a round steel tip of radius 4.75 mm (probe_db.py; README "Physical parameters").
TIP_RADIUS_M = 4.75e-3
# A contact within this distance of an outline vertex is a corner contact. The dataset's contacts
# lie on a grid of tenths of a side; the shortest side (hex, 60.5 mm) puts s = 0.1 at 6 mm from
# its corner, so 3 mm separates the corner pushes (s = 0, 1) from all others with margin for noise.
CORNER_RADIUS_M = 3e-3

# Raw recordings. The streams run at 240-250 Hz; one 250 Hz time base keeps every sample's detail.
RECORDING_STEP_S = 1.0 / 250.0
# A Vicon yaw sample more than this away from the median of its 5 neighbours is a tracking glitch
# (the fastest real rotation in the kit, about 3 rad/s, moves yaw 0.025 rad in that window).
YAW_GLITCH_RAD = 0.1
YAW_MEDIAN_WINDOW = 5

_RAW_NAME = re.compile(
    r"motion_surface=(?P<surface>[a-z]+)_shape=(?P<shape>[a-z0-9]+)_a=(?P<a>-?[0-9.]+)"
    r"_v=(?P<v>-?[0-9.]+)_i=(?P<i>[0-9.]+)_s=(?P<s>[0-9.]+)_t=(?P<t>-?[0-9.]+)\.json"
)
_ENDPOINT_NAME = re.compile(
    r"real_push_endpoints_(?P<surface>[a-z]+)_(?P<shape>[a-z0-9]+)_v(?P<v>[0-9]+)\.json"
)
_STREAMS = ("tip_pose", "object_pose", "ft_wrench")
MAX_SPEED_MM_S = 1000.0  # the MIT pushes run at 10 to 500 mm/s
_RECORD_FIELDS = {
    "init_object_pose": 3,
    "final_object_pose": 3,
    "init_tip_xy": 2,
    "final_tip_xy": 2,
}


# ---------------------------------------------------------------------------------------------
# Reading


@dataclasses.dataclass(frozen=True)
class Recording:
    """One raw push recording on one uniform time base, in the robot (world) frame.

    t: (T,) s from the first instant all three streams have data. tip: (T, 2) m, tip centre.
    pose: (T, 3) [x m, y m, yaw rad] of the dataset's object frame, yaw unwrapped.
    force: (T, 2) N, the push force on the object (the file's wrench negated, README).
    repairs: how many rows were dropped per reason (duplicate timestamps, yaw glitches) and
        how many were out of order (re-sorted).
    """

    path: Path
    t: np.ndarray
    tip: np.ndarray
    pose: np.ndarray
    force: np.ndarray
    repairs: dict


@dataclasses.dataclass(frozen=True)
class ReplayFile:
    """The pushes of one dataset file, in O. recording: the raw streams (raw files only)."""

    path: Path
    kind: str
    surface: str
    shape: str
    spec: ObjectSpec
    pushes: RealPushes
    recording: Recording | None

    @property
    def n(self) -> int:
        return int(self.pushes.dtheta.shape[0])


@lru_cache(maxsize=1)
def _mit_objects() -> dict[str, ObjectSpec]:
    return {n: s for n, s in load_library().items() if n.startswith("mit-")}


def object_for(shape: str, path: Path) -> ObjectSpec:
    """The library object `mit-<shape>`; EvtjaxError naming the file when there is none."""
    objects = _mit_objects()
    name = f"mit-{shape}"
    if name not in objects:
        shapes = ", ".join(sorted(n.removeprefix("mit-") for n in objects))
        raise input_error(path, "file name: shape", f"one of {shapes}", shape)
    return objects[name]


def unique_paths(paths: list[str | Path]) -> tuple[list[Path], list[Path]]:
    """The paths with repeats of one file (by resolved path) left out, in their order, and the
    repeats: a file given twice must not count its pushes twice."""
    seen, unique, repeats = set(), [], []
    for path in map(Path, paths):
        key = path.resolve()
        (repeats if key in seen else unique).append(path)
        seen.add(key)
    return unique, repeats


def read_file(path: str | Path) -> ReplayFile:
    """Reads a raw recording or an endpoint file by its name; EvtjaxError on bad input."""
    path = Path(path)
    if path.name.endswith(PUSH_FILE_SUFFIX):
        return read_push_file(path)
    raw_name = _RAW_NAME.fullmatch(path.name)
    endpoint_name = _ENDPOINT_NAME.fullmatch(path.name)
    if raw_name is None and endpoint_name is None:
        raise input_error(
            path,
            "file name",
            "motion_surface=S_shape=O_a=A_v=V_i=I_s=P_t=T.json, "
            f"real_push_endpoints_<surface>_<shape>_v<speed>.json or <name>{PUSH_FILE_SUFFIX}",
            path.name,
        )
    match = raw_name or endpoint_name
    spec = object_for(match["shape"], path)
    data = _load_json(path)
    if raw_name is not None:
        recording = read_recording(path, data)
        pushes = _recording_push(spec, recording)
        kind = "recording"
    else:
        pushes = _endpoint_pushes(spec, path, data, match["shape"])
        recording, kind = None, "endpoints"
    return ReplayFile(path, kind, match["surface"], match["shape"], spec, pushes, recording)


def _load_json(path: Path) -> dict:
    # The MIT recordings run to a few MB; a regular file, bounded in size and nesting.
    data = load_json(path, "replay file", max_bytes=256 << 20)
    if not isinstance(data, dict):
        raise input_error(path, "top level", "a JSON object", type(data).__name__)
    return data


def _numeric(value, path: Path, field: str, shape: tuple) -> np.ndarray:
    """`value` as a finite float array of `shape` (None in it: any length >= 2)."""
    expected = "an array of shape (" + ", ".join("R" if s is None else str(s) for s in shape) + ")"
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise input_error(path, field, f"{expected} of numbers") from None
    if array.dtype.kind not in "iuf":  # strings, booleans, null, ragged lists, huge ints
        raise input_error(path, field, f"{expected} of numbers")
    array = array.astype(float)
    ok = array.ndim == len(shape) and all(
        (n >= 2 if s is None else n == s) for n, s in zip(array.shape, shape, strict=True)
    )
    if not ok:
        raise input_error(path, field, expected, f"shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise input_error(path, field, "finite numbers", "NaN or inf")
    return array


def _clean_stream(rows: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Rows sorted by time (stable), duplicate timestamps dropped (the first kept).
    Returns (rows, out_of_order, duplicates)."""
    out_of_order = int(np.sum(np.diff(rows[:, 0]) < 0))
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    _, first = np.unique(rows[:, 0], return_index=True)
    return rows[first], out_of_order, int(len(rows) - len(first))


def _drop_yaw_glitches(rows: np.ndarray) -> tuple[np.ndarray, int]:
    """object_pose rows with single-sample yaw jumps removed, yaw unwrapped. Unwrapping first
    removes the ±pi wrap; a sample far from its neighbours' median is then a tracking glitch."""
    yaw = np.unwrap(rows[:, 3])
    half = YAW_MEDIAN_WINDOW // 2
    padded = np.pad(yaw, half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, YAW_MEDIAN_WINDOW)
    glitch = np.abs(yaw - np.median(windows, axis=1)) > YAW_GLITCH_RAD
    kept = rows[~glitch].copy()
    kept[:, 3] = np.unwrap(kept[:, 3])  # again: a glitch may have hidden a wrap
    return kept, int(glitch.sum())


def read_recording(path: Path, data: dict) -> Recording:
    """A raw recording's three streams, repaired and interpolated onto one 250 Hz time base."""
    streams, repairs = {}, {"out_of_order": 0, "duplicate_timestamps": 0, "yaw_glitches": 0}
    for key in _STREAMS:
        if key not in data:
            raise input_error(path, key, "a list of [t, a, b, c] rows (key missing)")
        rows, out_of_order, duplicates = _clean_stream(_numeric(data[key], path, key, (None, 4)))
        if len(rows) < 2:
            raise input_error(path, key, "at least two distinct timestamps", len(rows))
        repairs["out_of_order"] += out_of_order
        repairs["duplicate_timestamps"] += duplicates
        streams[key] = rows
    streams["object_pose"], repairs["yaw_glitches"] = _drop_yaw_glitches(streams["object_pose"])
    start = max(rows[0, 0] for rows in streams.values())
    end = min(rows[-1, 0] for rows in streams.values())
    if end - start < 2 * RECORDING_STEP_S:
        raise input_error(path, "timestamps", "three streams that overlap in time")
    t = np.arange(start, end + 1e-9, RECORDING_STEP_S)

    def at(key: str, column: int) -> np.ndarray:
        rows = streams[key]
        return np.interp(t, rows[:, 0], rows[:, column])

    tip = np.stack([at("tip_pose", 1), at("tip_pose", 2)], axis=1)
    pose = np.stack([at("object_pose", 1), at("object_pose", 2), at("object_pose", 3)], axis=1)
    force = -np.stack([at("ft_wrench", 1), at("ft_wrench", 2)], axis=1)
    return Recording(path, t - start, tip, pose, force, repairs)


def _recording_push(spec: ObjectSpec, rec: Recording) -> RealPushes:
    """The recording as one push: start and end of the common time base, the measured speed."""
    travel = np.linalg.norm(rec.tip - rec.tip[0], axis=1)
    speed_t = np.linalg.norm(np.gradient(rec.tip, rec.t, axis=0), axis=1)
    # The cruise: between 10% and 90% of the total travel, away from the ramps at both ends.
    cruise = (travel > 0.1 * travel[-1]) & (travel < 0.9 * travel[-1])
    speed = float(np.median(speed_t[cruise])) if cruise.any() else float("nan")
    dtheta = rec.pose[-1, 2] - rec.pose[0, 2]  # yaw is unwrapped over the whole recording
    return pushes_in_object_frame(
        spec,
        rec.pose[:1],
        rec.pose[-1:],
        rec.tip[:1],
        rec.tip[-1:],
        np.array([dtheta]),
        np.array([speed]),
    )


def _endpoint_pushes(spec: ObjectSpec, path: Path, data: dict, shape: str) -> RealPushes:
    """The records of an endpoint file; dtheta is the yaw change wrapped to (-pi, pi]."""
    if data.get("shape") != shape:
        raise input_error(path, "shape", f"{shape!r} as in the file name", data.get("shape"))
    speed_mm_s = data.get("push_speed_mm_per_s")
    number = isinstance(speed_mm_s, int | float) and not isinstance(speed_mm_s, bool)
    if not (number and 0 < speed_mm_s <= MAX_SPEED_MM_S):  # also NaN, inf and 1e999
        raise input_error(
            path, "push_speed_mm_per_s", f"a speed in (0, {MAX_SPEED_MM_S:g}] mm/s", speed_mm_s
        )
    records = data.get("records")
    if not isinstance(records, list) or not records:
        raise input_error(path, "records", "a non-empty list of push records")
    return push_records(spec, path, records, "records", speed_mm_s * 1e-3)


def push_records(
    spec: ObjectSpec, path: Path, records: list, field: str, speed: float | None
) -> RealPushes:
    """The push records of an endpoint file or a push file (`field` names the list in errors):
    world-frame start and end poses of the object, and either the tip's world start and end or
    the contact, direction and travel in O at push start; each record's `speed_mm_s` (else
    `speed`, m/s) and, optionally, the object's `trajectory` [[t s, x m, y m, yaw rad], ...],
    which unwraps the rotation (more than half a turn). dtheta is otherwise the yaw change
    wrapped to (-pi, pi]."""
    columns = {name: [] for name in (*_RECORD_FIELDS, "dtheta", "speed")}
    for i, record in enumerate(records):
        where = f"{field}[{i}]"
        if not isinstance(record, dict):
            raise input_error(path, where, "an object", type(record).__name__)
        for name, value in _record(spec, path, record, where, speed).items():
            columns[name].append(value)
    return pushes_in_object_frame(
        spec,
        np.array(columns["init_object_pose"]),
        np.array(columns["final_object_pose"]),
        np.array(columns["init_tip_xy"]),
        np.array(columns["final_tip_xy"]),
        np.array(columns["dtheta"]),
        np.array(columns["speed"]),
    )


def _record(spec: ObjectSpec, path: Path, record: dict, where: str, speed: float | None) -> dict:
    """One push record's fields (push_records), checked, with its dtheta and speed (m/s)."""

    def field(name: str, size: int) -> np.ndarray:
        if name not in record:
            raise input_error(path, f"{where}.{name}", f"{size} numbers (key missing)")
        return _numeric(record[name], path, f"{where}.{name}", (size,))

    out = {name: field(name, 3) for name in ("init_object_pose", "final_object_pose")}
    if "contact_mm" in record:
        contact = field("contact_mm", 2) * 1e-3
        direction = field("direction", 2)
        travel = float(_positive_number(record.get("travel_mm"), path, f"{where}.travel_mm")) * 1e-3
        if np.linalg.norm(direction) < 1e-9:
            raise input_error(path, f"{where}.direction", "a non-zero vector")
        _, inward, _ = spec.boundary.at(spec.boundary.project(contact[None])[0])
        tip = contact - TIP_RADIUS_M * inward[0]
        ends = np.stack([tip, tip + travel * direction / np.linalg.norm(direction)])
        world = object_to_world(spec, np.tile(out["init_object_pose"], (2, 1)), ends)
        out["init_tip_xy"], out["final_tip_xy"] = world
    else:
        out |= {name: field(name, 2) for name in ("init_tip_xy", "final_tip_xy")}
    out["dtheta"] = float(_wrap(out["final_object_pose"][2] - out["init_object_pose"][2]))
    if "trajectory" in record:
        rows = _numeric(record["trajectory"], path, f"{where}.trajectory", (None, 4))
        out["dtheta"] = float(np.unwrap(rows[:, 3])[-1] - rows[0, 3])
    if "speed_mm_s" in record:
        speed = _positive_number(record["speed_mm_s"], path, f"{where}.speed_mm_s") * 1e-3
    if speed is None:
        raise input_error(path, f"{where}.speed_mm_s", "the push speed (key missing)")
    if speed > MAX_SPEED_MM_S * 1e-3:
        raise input_error(path, f"{where}.speed_mm_s", f"at most {MAX_SPEED_MM_S:g}", speed * 1e3)
    out["speed"] = speed
    return out


def _positive_number(value, path: Path, field: str) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and value > 0):
        raise input_error(path, field, "a number > 0", value)
    return float(value)


# ---------------------------------------------------------------------------------------------
# A user's own recordings

PUSH_FILE_SUFFIX = ".pushes.json"
PUSH_FORMAT = "evtjax-pushes/1"
_PUSH_FILE_KEYS = {"format", "object", "outline_mm", "thickness_mm", "mass_g", "surface", "pushes"}


def read_push_file(path: Path) -> ReplayFile:
    """A `<name>.pushes.json` recording (docs/validation.md "Recording your own pushes"): the
    object by library name or as an outline, and its push records (push_records)."""
    data = _load_json(path)
    if data.get("format") != PUSH_FORMAT:
        raise input_error(path, "format", repr(PUSH_FORMAT), data.get("format"))
    unknown = sorted(set(data) - _PUSH_FILE_KEYS)
    if unknown:
        raise input_error(path, unknown[0], f"one of {sorted(_PUSH_FILE_KEYS)}")
    spec = _push_file_object(path, data)
    surface = data.get("surface", "unknown")
    if not isinstance(surface, str):
        raise input_error(path, "surface", "a string", surface)
    pushes = data.get("pushes")
    if not isinstance(pushes, list) or not pushes:
        raise input_error(path, "pushes", "a non-empty list of push records")
    real = push_records(spec, path, pushes, "pushes", None)
    return ReplayFile(path, "pushes", surface, spec.name, spec, real, None)


def _push_file_object(path: Path, data: dict) -> ObjectSpec:
    """The push file's object: `object` (a library name) or `outline_mm` (counter-clockwise
    vertices in the frame the poses track) with `thickness_mm` and `mass_g`."""
    if ("object" in data) == ("outline_mm" in data):
        raise input_error(path, "object", "either a library name (object) or outline_mm")
    if "object" in data:
        library = load_library()
        name = data["object"]
        if not isinstance(name, str) or name not in library:
            raise input_error(path, "object", "an object of `evtjax objects`", name)
        return library[name]
    vertices = _numeric(data["outline_mm"], path, "outline_mm", (None, 2))
    polygon = shapely.Polygon(vertices)
    convex = polygon.convex_hull.area <= polygon.area * (1 + 1e-9)
    raw = {
        "name": path.name.removesuffix(PUSH_FILE_SUFFIX),
        "category": "convex_polygonal" if convex else "concave_polygonal",
        "thickness_mm": data.get("thickness_mm"),
        "shell_mass_g": data.get("mass_g"),
        "dataset_origin_mm": [0.0, 0.0],
        "edges": [{"kind": "line", "from_mm": v.tolist()} for v in vertices],
    }
    return parse_object(raw, path)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to (-pi, pi]."""
    return -((-angle + np.pi) % (2 * np.pi) - np.pi)


# ---------------------------------------------------------------------------------------------
# Frames


def _rot(yaw: np.ndarray) -> np.ndarray:
    """(N, 2, 2) rotation matrices of the yaws (N,)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def world_to_object(spec: ObjectSpec, pose: np.ndarray, world: np.ndarray) -> np.ndarray:
    """(N, 2) world points → O. pose: (N, 3) the dataset frame's [x, y, yaw] in the world.

    The dataset frame puts a point p_D at world = (x, y) + Rot(yaw) p_D (README); O is the
    dataset frame shifted so that the dataset origin sits at `spec.dataset_origin`.
    """
    p_dataset = np.einsum("nji,nj->ni", _rot(pose[:, 2]), world - pose[:, :2])
    return p_dataset + _dataset_origin(spec)


def object_to_world(spec: ObjectSpec, pose: np.ndarray, p_o: np.ndarray) -> np.ndarray:
    """(N, 2) points in O → the world, for dataset-frame poses (N, 3): world_to_object's inverse."""
    return pose[:, :2] + np.einsum("nij,nj->ni", _rot(pose[:, 2]), p_o - _dataset_origin(spec))


def object_origin_in_world(spec: ObjectSpec, pose: np.ndarray) -> np.ndarray:
    """(N, 2) m, where the origin of O lies in the world for dataset-frame poses (N, 3)."""
    return pose[:, :2] + np.einsum("nij,j->ni", _rot(pose[:, 2]), -_dataset_origin(spec))


def _dataset_origin(spec: ObjectSpec) -> np.ndarray:
    return np.zeros(2) if spec.dataset_origin is None else np.asarray(spec.dataset_origin)


def pushes_in_object_frame(
    spec: ObjectSpec,
    init_pose: np.ndarray,
    final_pose: np.ndarray,
    tip_start: np.ndarray,
    tip_end: np.ndarray,
    dtheta: np.ndarray,
    speed: np.ndarray,
) -> RealPushes:
    """Pushes measured in the world → `RealPushes` in O at push start.

    init_pose, final_pose: (N, 3) dataset-frame poses [x m, y m, yaw rad]. tip_start, tip_end:
    (N, 2) m world tip centres. dtheta: (N,) rad, unwrapped. speed: (N,) m/s.
    The contact is the tip start's nearest outline point (the tip centre starts r outside it).
    A round tip touches a vertex along the line from its centre to that vertex, so at a corner
    that line is the normal; elsewhere it is the side's inward normal.
    """
    tip_o = world_to_object(spec, init_pose, tip_start)
    stroke = np.einsum("nji,nj->ni", _rot(init_pose[:, 2]), tip_end - tip_start)
    travel = np.linalg.norm(stroke, axis=1)
    direction = stroke / np.maximum(travel, 1e-12)[:, None]
    contact, side_normal, _ = spec.boundary.at(spec.boundary.project(tip_o)[0])
    corners = spec.outline[geometry.corners(spec.outline, CORNER_TURN_RAD)]
    to_corner = np.linalg.norm(contact[:, None] - corners[None], axis=-1).min(axis=1)
    corner = to_corner < CORNER_RADIUS_M
    to_contact = contact - tip_o
    distance = np.linalg.norm(to_contact, axis=1)
    tip_normal = to_contact / np.maximum(distance, 1e-12)[:, None]
    inside = shapely.contains_xy(spec.polygon, tip_o[:, 0], tip_o[:, 1])
    use_tip = corner & ~inside & (distance > 1e-6)
    normal = np.where(use_tip[:, None], tip_normal, side_normal)
    push_angle = np.arctan2(geometry.cross(normal, direction), np.sum(normal * direction, axis=1))
    motion = object_origin_in_world(spec, final_pose) - object_origin_in_world(spec, init_pose)
    displacement = np.einsum("nji,nj->ni", _rot(init_pose[:, 2]), motion)
    f = lambda x: jnp.asarray(x, dtype=jnp.float32)  # noqa: E731
    return RealPushes(
        tip_start=f(tip_o),
        gap=f(np.where(inside, -distance, distance)),
        contact=f(contact),
        normal=f(normal),
        corner=jnp.asarray(corner),
        direction=f(direction),
        push_angle=f(push_angle),
        travel=f(travel),
        speed=f(speed),
        dtheta=f(dtheta),
        displacement=f(displacement),
    )
