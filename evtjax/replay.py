"""Real pushes: the MIT push dataset (Yu et al., IROS 2016) through the voting rules.

Readers for the kit in ../shared/data/mit_push/ (its README gives the formats and frames): raw
recordings (`motion_surface=..._shape=..._....json`, three timestamped streams) and endpoint
files (`real_push_endpoints_<surface>_<shape>_v<speed>.json`, start and end poses of many
pushes). Every push becomes a `RealPushes` entry in the object frame O at push start. This is the
one module that converts from the dataset's object frame (the Vicon frame, whose origin is not the
centroid for the triangles) into O.

Then, with the true CoM at the area centroid (uniform steel: the origin of O):
1. the MVT vote under an assumed friction against the observed final sense of rotation;
2. the CoM-region update (Alg. 1, rules of DESIGN.md) of each push alone: does it keep the centroid;
and, for a raw recording, the instantaneous sense of rotation over the push (EVT 2).
Host-side numpy reads and converts; the vote and the update run jitted and vmapped over pushes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from functools import lru_cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import shapely

from evtjax import geometry
from evtjax.errors import EvtjaxError, input_error
from evtjax.objects import CORNER_TURN_RAD, ObjectSpec, load_library
from evtjax.stats import clopper_pearson
from evtjax.types import RealPushes
from evtjax.voting import (
    deciding_direction,
    moment,
    mvt_vote,
    normal_band,
    observation_keeps_point,
    observed_sense,
    push_band,
)

# The kit's pusher: a round steel tip of radius 4.75 mm (probe_db.py; README "Physical parameters").
TIP_RADIUS_M = 4.75e-3
# A contact within this distance of an outline vertex is a corner contact. The dataset's contacts
# lie on a grid of tenths of a side; the shortest side (hex, 60.5 mm) puts s = 0.1 at 6 mm from
# its corner, so 3 mm separates the corner pushes (s = 0, 1) from all others with margin for noise.
CORNER_RADIUS_M = 3e-3
# Rotations below this are counted apart from the vote, and are the pure-translation case
# (theta_PT) of the update rule.
SMALL_ROTATION_RAD = math.radians(1.0)

# Raw recordings. The streams run at 240-250 Hz; one 250 Hz time base keeps every sample's detail.
RECORDING_STEP_S = 1.0 / 250.0
# A Vicon yaw sample more than this away from the median of its 5 neighbours is a tracking glitch
# (the fastest real rotation in the kit, about 3 rad/s, moves yaw 0.025 rad in that window).
YAW_GLITCH_RAD = 0.1
YAW_MEDIAN_WINDOW = 5
# The yaw rate is smoothed over 20 ms (5 samples at 250 Hz) before its sign is read; Vicon yaw
# noise (about 2e-5 rad) puts the rate's noise below 0.005 rad/s, so 0.05 rad/s (2.9 deg/s) is a
# clear rotation.
RATE_SMOOTH_SAMPLES = 5
RATE_NOISE_RAD_S = 0.05
# First touch: the push force exceeds 4 N. Before the touch the sensor already reads up to 2.4 N
# in the sample recording: the force that accelerates the tip itself.
CONTACT_FORCE_N = 4.0
# After the touch, a push force below 1 N while the tip moves means the object ran ahead of it.
CONTACT_LOST_FORCE_N = 1.0
# DESIGN.md "Physics": the initial sense is read over the first 2 mm of travel after contact and
# is 0 below 0.05 deg; the same definitions apply to the real recording.
INITIAL_SENSE_TRAVEL_M = 2e-3
INITIAL_SENSE_MIN_RAD = math.radians(0.05)

_RAW_NAME = re.compile(
    r"motion_surface=(?P<surface>[a-z]+)_shape=(?P<shape>[a-z0-9]+)_a=(?P<a>-?[0-9.]+)"
    r"_v=(?P<v>-?[0-9.]+)_i=(?P<i>[0-9.]+)_s=(?P<s>[0-9.]+)_t=(?P<t>-?[0-9.]+)\.json"
)
_ENDPOINT_NAME = re.compile(
    r"real_push_endpoints_(?P<surface>[a-z]+)_(?P<shape>[a-z0-9]+)_v(?P<v>[0-9]+)\.json"
)
_STREAMS = ("tip_pose", "object_pose", "ft_wrench")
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


def read_file(path: str | Path) -> ReplayFile:
    """Reads a raw recording or an endpoint file by its name; EvtjaxError on bad input."""
    path = Path(path)
    raw_name = _RAW_NAME.fullmatch(path.name)
    endpoint_name = _ENDPOINT_NAME.fullmatch(path.name)
    if raw_name is None and endpoint_name is None:
        raise input_error(
            path,
            "file name",
            "motion_surface=S_shape=O_a=A_v=V_i=I_s=P_t=T.json or "
            "real_push_endpoints_<surface>_<shape>_v<speed>.json",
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
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise EvtjaxError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise EvtjaxError(f"{path}: not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise input_error(path, "top level", "a JSON object", type(data).__name__)
    return data


def _numeric(value, path: Path, field: str, shape: tuple) -> np.ndarray:
    """`value` as a finite float array of `shape` (None in it: any length >= 2)."""
    expected = "an array of shape (" + ", ".join("R" if s is None else str(s) for s in shape) + ")"
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise input_error(path, field, f"{expected} of numbers") from None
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
    if not isinstance(speed_mm_s, int | float) or isinstance(speed_mm_s, bool) or speed_mm_s <= 0:
        raise input_error(path, "push_speed_mm_per_s", "a positive number", speed_mm_s)
    records = data.get("records")
    if not isinstance(records, list) or not records:
        raise input_error(path, "records", "a non-empty list of push records")
    fields = {name: [] for name in _RECORD_FIELDS}
    for i, record in enumerate(records):
        if not isinstance(record, dict):
            raise input_error(path, f"records[{i}]", "an object", type(record).__name__)
        for name, size in _RECORD_FIELDS.items():
            if name not in record:
                raise input_error(path, f"records[{i}].{name}", f"{size} numbers (key missing)")
            fields[name].append(_numeric(record[name], path, f"records[{i}].{name}", (size,)))
    init_pose, final_pose = (
        np.array(fields["init_object_pose"]),
        np.array(fields["final_object_pose"]),
    )
    dtheta = _wrap(final_pose[:, 2] - init_pose[:, 2])
    speed = np.full(len(records), speed_mm_s * 1e-3)
    return pushes_in_object_frame(
        spec,
        init_pose,
        final_pose,
        np.array(fields["init_tip_xy"]),
        np.array(fields["final_tip_xy"]),
        dtheta,
        speed,
    )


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


# ---------------------------------------------------------------------------------------------
# Part 1: the MVT vote against the observed sense


@jax.jit
def vote(pushes: RealPushes, alpha: jax.Array, com: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The MVT's predicted sense (N,) int32 (+1 CCW, -1 CW) and the deciding ray's moment arm
    about `com` (N,) m (positive: CCW), for pushes (N,) with friction half-angle alpha (rad)."""

    def one(p: RealPushes):
        deciding = deciding_direction(alpha, p.normal, p.direction)
        predicted = mvt_vote(alpha, p.normal, p.contact, p.direction, com)
        return predicted, moment(p.contact, deciding, com)

    return jax.vmap(one)(pushes)


@dataclasses.dataclass(frozen=True)
class VoteResult:
    """Per push (N,): predicted and observed senses, moment arm (m), the groups of the tally."""

    predicted: np.ndarray
    observed: np.ndarray
    arm: np.ndarray
    inside_cone: np.ndarray
    corner: np.ndarray
    small: np.ndarray

    @property
    def decided(self) -> np.ndarray:
        return ~self.corner & ~self.small

    @property
    def agree(self) -> np.ndarray:
        return self.decided & (self.predicted == self.observed)

    def counts(self) -> dict:
        """The JSON `vote` part: per cone group, decided/agree/corner_contacts/small_rotation.
        A corner contact with a small rotation counts as a corner contact."""
        out = {}
        for name, group in (("inside_cone", self.inside_cone), ("outside_cone", ~self.inside_cone)):
            out[name] = {
                "decided": int(np.sum(group & self.decided)),
                "agree": int(np.sum(group & self.agree)),
                "corner_contacts": int(np.sum(group & self.corner)),
                "small_rotation": int(np.sum(group & self.small & ~self.corner)),
            }
        return out


def vote_file(pushes: RealPushes, mu_p: float) -> VoteResult:
    """Part 1 for one file: the vote with alpha = atan(mu_p), CoM at the centroid (origin of O)."""
    alpha = math.atan(mu_p)
    predicted, arm = vote(pushes, jnp.float32(alpha), jnp.zeros(2, jnp.float32))
    dtheta = np.asarray(pushes.dtheta)
    return VoteResult(
        predicted=np.asarray(predicted),
        observed=np.sign(dtheta).astype(np.int32),
        arm=np.asarray(arm),
        inside_cone=np.abs(np.asarray(pushes.push_angle)) <= alpha,
        corner=np.asarray(pushes.corner),
        small=np.abs(dtheta) < SMALL_ROTATION_RAD,
    )


# ---------------------------------------------------------------------------------------------
# Part 2: the CoM-region update of one push


@jax.jit
def update_keeps(
    pushes: RealPushes,
    com: jax.Array,
    d_e: jax.Array,
    theta_e: jax.Array,
    delta: jax.Array,
    theta_pt: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Whether the update rule of each push alone keeps `com` (Alg. 1 step, DESIGN.md rules):
    (N,) bool for the EVT 1 band C_p and (N,) bool for +C_n. The commanded contact and direction
    are the measured ones; the estimated normal is the outline's. +C_n takes each push's own
    angle from the normal, so it also holds the pushes made far off it."""

    def one(p: RealPushes):
        sense = observed_sense(p.dtheta, theta_pt)
        c_p = push_band(p.contact, p.direction, d_e, theta_e)
        push_angle = jnp.arctan2(
            geometry.cross(p.normal, p.direction), jnp.dot(p.normal, p.direction)
        )
        c_n = normal_band(p.contact, p.normal, delta, d_e, theta_e, push_angle)
        return observation_keeps_point(c_p, sense, com), observation_keeps_point(c_n, sense, com)

    return jax.vmap(one)(pushes)


def update_file(pushes: RealPushes, d_e: float, theta_e: float, delta: float) -> dict:
    """Part 2 for one file: per variant, (N,) bool keeps of the centroid, and the masks of the
    pushes counted (`along_normal`: |push angle| <= theta_e, the pushes Alg. 1 makes; `all`;
    both without corner contacts), and `translation`: pushes the pure-translation rule judged."""
    f = jnp.float32
    keeps_p, keeps_n = update_keeps(
        pushes, jnp.zeros(2, f), f(d_e), f(theta_e), f(delta), f(SMALL_ROTATION_RAD)
    )
    corner = np.asarray(pushes.corner)
    return {
        "C_p": np.asarray(keeps_p),
        "C_n": np.asarray(keeps_n),
        "along_normal": ~corner & (np.abs(np.asarray(pushes.push_angle)) <= theta_e),
        "all": ~corner,
        "translation": np.abs(np.asarray(pushes.dtheta)) <= SMALL_ROTATION_RAD,
    }


def containment(keeps: np.ndarray, mask: np.ndarray) -> dict:
    """Containment rate of the centroid over the pushes in `mask`, with its 95% CP interval."""
    n, k = int(mask.sum()), int((keeps & mask).sum())
    row = {"n": n, "kept": k, "rate": None, "ci95": None}
    if n:
        r = clopper_pearson(k, n)
        row.update(rate=k / n, ci95=[r.low, r.high])
    return row


# ---------------------------------------------------------------------------------------------
# The full recording: the sense of rotation over time (EVT 2)


def rotation_over_time(replay: ReplayFile) -> dict:
    """The instantaneous sense of rotation along a raw recording's push (EVT 2).

    The yaw rate is differentiated, smoothed over RATE_SMOOTH_SAMPLES, and its sign read where it
    exceeds RATE_NOISE_RAD_S. Travel is the tip's, in mm from its start, along the push. Returns:
    the travel at first touch (push force over CONTACT_FORCE_N) and where the object starts to
    turn (0.05 deg); the initial sense over the first 2 mm after the touch (DESIGN.md); the final
    sense; whether the instantaneous sense ever opposed the final one after the touch; the travel
    from which the sense is decided (the first sample whose rotation since the touch has the final
    sign beyond 0.05 deg, with no opposing instantaneous sense after it); the travel with the push
    force below CONTACT_LOST_FORCE_N after the touch; and a timeline at each millimetre of travel.
    """
    rec = replay.recording
    if rec is None:
        raise input_error(
            replay.path, "file", "a raw recording (with tip, object and force streams)"
        )
    yaw = rec.pose[:, 2]
    direction = rec.tip[-1] - rec.tip[0]
    direction = direction / np.linalg.norm(direction)
    travel = (rec.tip - rec.tip[0]) @ direction
    kernel = np.ones(RATE_SMOOTH_SAMPLES) / RATE_SMOOTH_SAMPLES
    rate = np.convolve(np.gradient(yaw, rec.t), kernel, mode="same")
    sense = np.where(np.abs(rate) > RATE_NOISE_RAD_S, np.sign(rate), 0).astype(int)
    final = int(np.sign(yaw[-1] - yaw[0]))
    force = np.linalg.norm(rec.force, axis=1)
    if not np.any(force > CONTACT_FORCE_N):
        raise input_error(
            rec.path, "ft_wrench", f"a push force above {CONTACT_FORCE_N} N somewhere"
        )
    touch = int(np.argmax(force > CONTACT_FORCE_N))
    index = np.arange(len(yaw))
    after = index >= touch
    turned = yaw - yaw[touch]
    turning = after & (np.abs(turned) > INITIAL_SENSE_MIN_RAD)
    onset = int(np.argmax(turning)) if turning.any() else None
    against = np.flatnonzero(after & (sense == -final))
    settled = after & (np.sign(turned) == final) & (np.abs(turned) > INITIAL_SENSE_MIN_RAD)
    if against.size:
        settled &= index > against[-1]
    decided = int(np.argmax(settled)) if settled.any() else None
    early = np.flatnonzero(after & (travel <= travel[touch] + INITIAL_SENSE_TRAVEL_M))[-1]
    initial = 0 if abs(turned[early]) < INITIAL_SENSE_MIN_RAD else int(np.sign(turned[early]))
    stroke_end = int(np.argmax(travel >= travel.max() - 1e-4))  # the tip's stop (0.1 mm short)
    step = np.diff(travel, prepend=travel[0])
    lost = after & (index <= stroke_end) & (force < CONTACT_LOST_FORCE_N)
    timeline = []
    for mm in range(int(math.floor(travel.max() * 1e3)) + 1):
        i = int(np.argmax(travel >= mm * 1e-3))
        timeline.append(
            {
                "travel_mm": mm,
                "time_s": round(float(rec.t[i]), 4),
                "yaw_change_deg": round(math.degrees(yaw[i] - yaw[0]), 3),
                "yaw_rate_deg_s": round(math.degrees(rate[i]), 2),
                "sense": int(sense[i]),
            }
        )

    def mm(i: int | None) -> float | None:
        return None if i is None else round(float(travel[i]) * 1e3, 2)

    return {
        "travel_mm": round(float(travel.max()) * 1e3, 2),
        "touch_travel_mm": mm(touch),
        "touch_time_s": round(float(rec.t[touch]), 4),
        "turn_onset_travel_mm": mm(onset),
        "initial_sense": initial,
        "final_sense": final,
        "dtheta_deg": round(math.degrees(yaw[-1] - yaw[0]), 3),
        "samples_against_final": int(against.size),
        "sense_stayed_same": bool(against.size == 0),
        "decided_from_travel_mm": mm(decided),
        "decided_from_time_s": None if decided is None else round(float(rec.t[decided]), 4),
        "low_force_travel_mm": round(float(step[lost].sum()) * 1e3, 2),
        "rate_noise_deg_s": round(math.degrees(RATE_NOISE_RAD_S), 2),
        "smoothing_s": round(RATE_SMOOTH_SAMPLES * RECORDING_STEP_S, 4),
        "repairs": dict(rec.repairs),
        "timeline": timeline,
    }


# ---------------------------------------------------------------------------------------------
# The report of `evtjax replay`


def _sum_counts(parts: list[dict]) -> dict:
    return {
        cone: {key: sum(p[cone][key] for p in parts) for key in parts[0][cone]}
        for cone in ("inside_cone", "outside_cone")
    }


def _push_row(replay: ReplayFile, i: int) -> dict:
    """One push of a file for the report's lists, in mm and degrees."""
    p = replay.pushes
    return {
        "file": str(replay.path),
        "index": int(i),
        "contact_mm": [round(float(x) * 1e3, 2) for x in p.contact[i]],
        "push_angle_deg": round(math.degrees(float(p.push_angle[i])), 2),
        "dtheta_deg": round(math.degrees(float(p.dtheta[i])), 2),
    }


def unique_paths(paths: list[str | Path]) -> tuple[list[Path], list[Path]]:
    """The paths with repeats of one file (by resolved path) left out, in their order, and the
    repeats: a file given twice must not count its pushes twice."""
    seen, unique, repeats = set(), [], []
    for path in map(Path, paths):
        key = path.resolve()
        (repeats if key in seen else unique).append(path)
        seen.add(key)
    return unique, repeats


def replay_report(
    paths: list[str | Path],
    mu_p: float = 0.25,
    d_e: float = 2e-3,
    theta_e: float = math.radians(3.0),
    delta: float = math.radians(1.0),
) -> dict:
    """Parts 1 and 2 and the recording analysis over `paths`, together and per file.

    mu_p: the assumed pusher-object friction (alpha = atan mu_p). d_e (m), theta_e (rad), delta
    (rad): the bands' bounds. Returns the JSON-ready report (mm and degrees, names say so).
    """
    for name, value in (
        ("mu_p", mu_p),
        ("d_e (m)", d_e),
        ("theta_e (rad)", theta_e),
        ("delta (rad)", delta),
    ):
        if not (math.isfinite(value) and value >= 0):
            raise input_error("replay", name, "a finite number >= 0", value)
    paths, repeats = unique_paths(paths)
    files, votes, disagreements, recordings = {}, [], [], {}
    keeps = {v: {s: [] for s in ("along_normal", "all")} for v in ("C_p", "C_n")}
    update_failures = []
    for path in paths:
        replay = read_file(path)
        result = vote_file(replay.pushes, mu_p)
        update = update_file(replay.pushes, d_e, theta_e, delta)
        counts = result.counts()
        votes.append(counts)
        per_update = {}
        for variant in ("C_p", "C_n"):
            per_update[variant] = {}
            for subset in ("along_normal", "all"):
                keeps[variant][subset].append((update[variant], update[subset]))
                per_update[variant][subset] = containment(update[variant], update[subset])
        for i in np.flatnonzero(result.decided & ~result.agree):
            disagreements.append(
                _push_row(replay, i)
                | {
                    "inside_cone": bool(result.inside_cone[i]),
                    "predicted": int(result.predicted[i]),
                    "observed": int(result.observed[i]),
                    "moment_arm_mm": round(float(result.arm[i]) * 1e3, 2),
                }
            )
        for variant in ("C_p", "C_n"):
            for i in np.flatnonzero(update["along_normal"] & ~update[variant]):
                update_failures.append(_push_row(replay, i) | {"variant": variant})
        files[str(path)] = {
            "kind": replay.kind,
            "object": replay.spec.name,
            "surface": replay.surface,
            "n_pushes": replay.n,
            "median_tip_gap_mm": round(float(np.median(np.asarray(replay.pushes.gap))) * 1e3, 2),
            "median_speed_mm_s": round(float(np.median(np.asarray(replay.pushes.speed))) * 1e3, 1),
            "vote": counts,
            "update": per_update,
        }
        if replay.recording is not None:
            recordings[str(path)] = rotation_over_time(replay)
    update_total = {
        variant: {
            subset: containment(
                np.concatenate([k for k, _ in keeps[variant][subset]]),
                np.concatenate([m for _, m in keeps[variant][subset]]),
            )
            for subset in ("along_normal", "all")
        }
        for variant in ("C_p", "C_n")
    }
    return {
        "parameters": {
            "mu_p": mu_p,
            "alpha_deg": round(math.degrees(math.atan(mu_p)), 3),
            "d_e_mm": round(d_e * 1e3, 4),
            "theta_e_deg": round(math.degrees(theta_e), 4),
            "delta_deg": round(math.degrees(delta), 4),
            "theta_pt_deg": round(math.degrees(SMALL_ROTATION_RAD), 4),
            "corner_radius_mm": CORNER_RADIUS_M * 1e3,
            "tip_radius_mm": TIP_RADIUS_M * 1e3,
            "com": "area centroid (origin of O)",
        },
        "vote": _sum_counts(votes),
        "disagreements": disagreements,
        "update": update_total,
        "update_failures_along_normal": update_failures,
        "recording": recordings,
        "files": files,
        "duplicate_paths_ignored": [str(p) for p in repeats],
    }


def _vote_lines(vote_counts: dict, indent: str = "  ") -> list[str]:
    lines = []
    for cone in ("inside_cone", "outside_cone"):
        c = vote_counts[cone]
        rate = f"{c['agree'] / c['decided']:.3f}" if c["decided"] else "n/a"
        lines.append(
            f"{indent}{cone:<13} agree {c['agree']:>4}/{c['decided']:<4} ({rate})  "
            f"corner contacts {c['corner_contacts']:>3}  |dtheta|<1deg {c['small_rotation']:>3}"
        )
    return lines


def _rate_text(r: dict) -> str:
    if not r["n"]:
        return "n/a (N=0)"
    return f"{r['kept']}/{r['n']} = {r['rate']:.3f} [95% CI {r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}]"


def format_report(report: dict) -> str:
    """The report of `replay_report` as text for a terminal."""
    p = report["parameters"]
    out = [
        f"MVT vote: mu_p {p['mu_p']} (alpha {p['alpha_deg']:.2f} deg), CoM at the area centroid; "
        f"corner contact within {p['corner_radius_mm']:g} mm of a vertex",
        "all files:",
        *_vote_lines(report["vote"]),
    ]
    for path, f in report["files"].items():
        out.append(
            f"{Path(path).name}: {f['object']} on {f['surface']}, {f['n_pushes']} pushes, "
            f"median tip gap {f['median_tip_gap_mm']} mm, speed {f['median_speed_mm_s']} mm/s"
        )
        out.extend(_vote_lines(f["vote"], "    "))
    out.append(
        f"disagreements ({len(report['disagreements'])}): file index, push angle, dtheta, "
        "predicted/observed, moment arm"
    )
    for d in report["disagreements"]:
        cone = "in " if d["inside_cone"] else "out"
        out.append(
            f"  {Path(d['file']).name[:40]:<40} {d['index']:>4} {cone} t {d['push_angle_deg']:>7.2f} deg"
            f"  dtheta {d['dtheta_deg']:>7.2f} deg  {d['predicted']:+d}/{d['observed']:+d}"
            f"  arm {d['moment_arm_mm']:>7.2f} mm"
        )
    out.append(
        f"CoM-region update of each push alone: d_e {p['d_e_mm']} mm, theta_e {p['theta_e_deg']} deg,"
        f" delta {p['delta_deg']} deg, theta_PT {p['theta_pt_deg']} deg; centroid kept"
    )
    for variant, label in (("C_p", "C_p (EVT 1)"), ("C_n", "+C_n")):
        u = report["update"][variant]
        out.append(
            f"  {label:<12} pushes along the normal (|t| <= theta_e): {_rate_text(u['along_normal'])}"
        )
        out.append(f"  {'':<12} every non-corner push:                  {_rate_text(u['all'])}")
    for d in report["update_failures_along_normal"]:
        out.append(
            f"  lost by {d['variant']}: {Path(d['file']).name} #{d['index']} at {d['contact_mm']} mm,"
            f" t {d['push_angle_deg']} deg, dtheta {d['dtheta_deg']} deg"
        )
    for path, r in report["recording"].items():
        out.append(f"recording {Path(path).name}:")
        out.append(
            f"  tip travel {r['travel_mm']} mm; touch at {r['touch_travel_mm']} mm, turning from "
            f"{r['turn_onset_travel_mm']} mm; initial sense {r['initial_sense']:+d}, final "
            f"{r['final_sense']:+d} (dtheta {r['dtheta_deg']} deg)"
        )
        out.append(
            f"  sense stayed the same: {'yes' if r['sense_stayed_same'] else 'no'} "
            f"({r['samples_against_final']} samples against the final sense, rate noise "
            f"{r['rate_noise_deg_s']} deg/s); decided from {r['decided_from_travel_mm']} mm of travel;"
            f" push force < {CONTACT_LOST_FORCE_N:g} N over {r['low_force_travel_mm']} mm after touch"
        )
        out.append("  travel mm   time s   yaw change deg   yaw rate deg/s   sense")
        for row in r["timeline"][::5]:
            out.append(
                f"  {row['travel_mm']:>9} {row['time_s']:>8.3f} {row['yaw_change_deg']:>16.2f}"
                f" {row['yaw_rate_deg_s']:>16.1f} {row['sense']:>+7d}"
            )
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# Part 3: sim-to-real

# The grid of the sim-to-real comparison: Zhou's mu_p = 0.25 +- 0.1 (README "Friction") plus
# the simulator's current default 0.4; three object-ground values around the hex sample's force
# ratio (0.37); and both ground pressure models of DESIGN.md "Physics".
SIM_MU_P = (0.15, 0.25, 0.4)
SIM_MU_G = (0.2, 0.3, 0.4)
SIM_PRESSURES = ("pads", "corners")


def sim_sample(replay: ReplayFile, n: int, key: np.random.Generator) -> np.ndarray:
    """Indices of up to n non-corner pushes of a file, drawn without replacement (corner pushes
    are left out: the simulator's normal at a vertex is the bisector, not the tip's)."""
    candidates = np.flatnonzero(~np.asarray(replay.pushes.corner))
    if len(candidates) <= n:
        return candidates
    return np.sort(key.choice(candidates, size=n, replace=False))


def simulate_real(
    replay: ReplayFile,
    index: np.ndarray,
    pressure: str,
    mu_p: tuple[float, ...] = SIM_MU_P,
    mu_g: tuple[float, ...] = SIM_MU_G,
    engine: str | None = None,
) -> dict:
    """The pushes `index` of a file simulated from the canonical pose with their measured contact,
    direction, speed and travel, CoM at the centroid, for every (mu_p, mu_g) of the grid.

    Returns (G, K) arrays for the G grid points and K pushes: `dtheta` (rad) and `displacement`
    ((G, K, 2) m, in O) of the simulation, `broken`, and the real `dtheta_real` (K,) and
    `displacement_real` (K, 2).
    """
    from evtjax.sim.push import finger_pushes, make_params, push
    from evtjax.sim.scene import SceneConfig, build_scene

    p = replay.pushes
    scene = build_scene(replay.spec, SceneConfig(pressure=pressure, finger_radius=TIP_RADIUS_M))
    grid = [(a, b) for a in mu_p for b in mu_g]
    k = len(index)
    contact = np.asarray(p.contact, dtype=float)[index]
    direction = np.asarray(p.direction, dtype=float)[index]
    # The real tip starts (gap - r) short of the touch; the simulated finger travels this far past it.
    gap = np.asarray(p.gap, dtype=float)[index]
    distance = np.asarray(p.travel, dtype=float)[index] - np.maximum(gap - TIP_RADIUS_M, 0.0)
    speed = np.asarray(p.speed, dtype=float)[index]
    tile = lambda x: np.concatenate([x] * len(grid))  # noqa: E731
    params = make_params(
        replay.spec,
        k * len(grid),
        com=np.zeros(2),
        mu_p=np.repeat([g[0] for g in grid], k),
        mu_g=np.repeat([g[1] for g in grid], k),
        speed=tile(speed),
    )
    pushes = finger_pushes(tile(contact), tile(direction), distance=tile(distance))
    out = push(scene, params, pushes, engine=engine)
    shape = (len(grid), k)
    return {
        "grid": grid,
        "dtheta": np.asarray(out.dtheta, dtype=float).reshape(shape),
        "displacement": np.asarray(out.displacement, dtype=float).reshape(*shape, 2),
        "broken": np.asarray(out.broken).reshape(shape),
        "dtheta_real": np.asarray(p.dtheta, dtype=float)[index],
        "displacement_real": np.asarray(p.displacement, dtype=float)[index],
    }


def sim_to_real_report(
    paths: list[str | Path], n_per_file: int = 100, seed: int = 0, engine: str | None = None
) -> dict:
    """Part 3: per pressure model and (mu_p, mu_g), the error of the simulated dtheta (deg) and
    displacement (mm) against the real pushes (median, 90th percentile, over a subsample of
    `n_per_file` non-corner pushes per file drawn with numpy seed `seed`), and the best fit (the
    smallest median |dtheta error|; the displacement error breaks ties)."""
    if n_per_file < 1:
        raise input_error("replay", "sim_sample", "a count >= 1", n_per_file)
    key = np.random.default_rng(seed)
    every = [read_file(path) for path in unique_paths(paths)[0]]
    drawn = [sim_sample(f, n_per_file, key) for f in every]
    # A file without non-corner pushes (the sample recording is a corner push) adds nothing.
    files = [f for f, i in zip(every, drawn, strict=True) if len(i)]
    picks = [i for i in drawn if len(i)]
    if not files:
        raise input_error("replay", "sim_sample", "at least one file with a non-corner push")
    rows = []
    for pressure in SIM_PRESSURES:
        runs = [
            simulate_real(f, i, pressure, engine=engine) for f, i in zip(files, picks, strict=True)
        ]
        for g, (mu_p, mu_g) in enumerate(runs[0]["grid"]):
            dth = np.concatenate([r["dtheta"][g] - r["dtheta_real"] for r in runs])
            disp = np.concatenate(
                [
                    np.linalg.norm(r["displacement"][g] - r["displacement_real"], axis=1)
                    for r in runs
                ]
            )
            broken = np.concatenate([r["broken"][g] for r in runs])
            ok = ~broken
            dth_deg, disp_mm = np.degrees(np.abs(dth[ok])), disp[ok] * 1e3
            sign = np.concatenate(
                [np.sign(r["dtheta"][g]) == np.sign(r["dtheta_real"]) for r in runs]
            )
            rows.append(
                {
                    "pressure": pressure,
                    "mu_p": mu_p,
                    "mu_g": mu_g,
                    "n": int(ok.sum()),
                    "broken": int(broken.sum()),
                    "dtheta_err_deg_median": round(float(np.median(dth_deg)), 3),
                    "dtheta_err_deg_p90": round(float(np.percentile(dth_deg, 90)), 3),
                    "displacement_err_mm_median": round(float(np.median(disp_mm)), 3),
                    "displacement_err_mm_p90": round(float(np.percentile(disp_mm, 90)), 3),
                    "sense_agree": round(float(sign[ok].mean()), 4),
                }
            )
    best = min(rows, key=lambda r: (r["dtheta_err_deg_median"], r["displacement_err_mm_median"]))
    return {
        "n_per_file": n_per_file,
        "seed": seed,
        "pushes": {str(f.path): int(len(i)) for f, i in zip(every, drawn, strict=True)},
        "grid": rows,
        "best": best,
    }


def format_sim_report(sim: dict) -> str:
    out = [
        f"sim-to-real: {sum(sim['pushes'].values())} non-corner pushes "
        f"(up to {sim['n_per_file']} per file, seed {sim['seed']}), CoM at the centroid",
        "  pressure  mu_p  mu_g    N  broken  |dtheta err| deg med/p90  disp err mm med/p90  sense",
    ]
    for r in sim["grid"]:
        out.append(
            f"  {r['pressure']:<8} {r['mu_p']:>5} {r['mu_g']:>5} {r['n']:>4} {r['broken']:>7}"
            f"  {r['dtheta_err_deg_median']:>10.2f} / {r['dtheta_err_deg_p90']:<8.2f}"
            f"  {r['displacement_err_mm_median']:>8.2f} / {r['displacement_err_mm_p90']:<8.2f}"
            f"  {r['sense_agree']:.3f}"
        )
    b = sim["best"]
    out.append(f"  best fit: {b['pressure']}, mu_p {b['mu_p']}, mu_g {b['mu_g']}")
    return "\n".join(out)
