"""Outcome reductions: from qpos trajectories (B, T, nq) and contact loads (B, T, 2) to what a push
did (docs/physics.md, "Outcome of a push"), on the device, one trial at a time under lax.map."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.sim.compiled import TRACE_COUNTS
from evtjax.sim.scene import Scene


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["vertices", "starts", "perimeter", "support", "support_radius", "samples"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class OutlineGeometry:
    """Device-side copy of what the outcome needs from a scene, all of it data and padded to
    shared shapes (`outline_geometry`), so that one compiled reduction serves every object."""

    vertices: jax.Array  # (V, 2) m
    starts: jax.Array  # (V,) m arc length at each vertex
    perimeter: jax.Array  # () m
    support: jax.Array  # (S, 3) m points in the slider frame whose height is the ground gap
    support_radius: jax.Array  # () m
    samples: jax.Array  # (K, 2) m points along the outline (geometry.Outline.samples)


# Trials reduced together (lax.map's batch size). sim.push pads a larger batch to a multiple of
# it, so that no remainder group is compiled apart, and a smaller one to a multiple of
# SMALL_GROUP, so that the sizes of small batches share compiled reductions (a padded trial
# costs about 2 ms of reduction at 600 steps).
GROUP = 16
SMALL_GROUP = 4

# The support rows are padded (the last one repeated: the lowest support is the same) to a
# multiple of this, so that a scene's pads and its corners share one compiled reduction (the
# library's objects have at most 55 pads and 91 corners; the rows cost little beside the
# outline's distance tables).
SUPPORT_ROWS = 128
# The outline is padded to a multiple of OUTLINE_ROWS vertices (the library's have 3-91: the
# polygons share one shape, the curved ones two more; each row costs a distance per step, so
# not one shape for all) by repeating its last vertex: the padding adds segments of zero length
# before the closing one, so the polygon, its arc lengths and its nearest points stay what they
# were. Its samples (660-1072 at 0.5 mm) are padded to a multiple of SAMPLE_ROWS by repeating
# the last: a repeat neither starts nor ends a stretch.
OUTLINE_ROWS = 32
SAMPLE_ROWS = 256


def outline_geometry(scene: Scene) -> OutlineGeometry:
    b = geometry.Outline(scene.outline)
    if scene.config.pressure == "pads":
        r = scene.config.pad_radius
        support = np.column_stack([scene.pads, np.full(len(scene.pads), r)])
    else:
        r = 0.0
        support = np.column_stack([scene.outline, np.zeros(len(scene.outline))])
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return OutlineGeometry(
        f32(geometry.repeat_last(scene.outline, OUTLINE_ROWS)),
        f32(geometry.repeat_last(b.starts, OUTLINE_ROWS)),
        f32(b.perimeter),
        f32(geometry.repeat_last(support, SUPPORT_ROWS)),
        f32(r),
        f32(geometry.repeat_last(b.samples(), SAMPLE_ROWS)),
    )


def _pose_series(qpos: jax.Array, a: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Object position (T, 2), yaw (T,) (from the quaternion, tilt ignored) and rotation
    matrices (T, 3, 3) from a qpos trajectory (T, nq); a = the free joint's qpos address."""
    xy = qpos[:, a : a + 2]
    z = qpos[:, a + 2]
    w, x, y, q = (qpos[:, a + 3 + k] for k in range(4))
    norm = jnp.sqrt(w * w + x * x + y * y + q * q)
    w, x, y, q = w / norm, x / norm, y / norm, q / norm
    yaw = jnp.arctan2(2 * (w * q + x * y), 1 - 2 * (y * y + q * q))
    rot = jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + q * q), 2 * (x * y - w * q), 2 * (x * q + w * y)], -1),
            jnp.stack([2 * (x * y + w * q), 1 - 2 * (x * x + q * q), 2 * (y * q - w * x)], -1),
            jnp.stack([2 * (x * q - w * y), 2 * (y * q + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    return jnp.concatenate([xy, z[:, None]], 1), yaw, rot


def _unwrap(angle: jax.Array, start: jax.Array) -> jax.Array:
    """(T,) angles relative to `start`, unwrapped (sum of wrapped step-to-step changes)."""
    steps = jnp.diff(jnp.concatenate([start[None], angle]))
    return jnp.cumsum(jnp.arctan2(jnp.sin(steps), jnp.cos(steps)))


def _to_object(points: jax.Array, pos: jax.Array, yaw: jax.Array) -> jax.Array:
    """World points (T, 2) → O, with the object at planar pose (pos (T, 2), yaw (T,))."""
    rel = points - pos[:, :2]
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)


def _boundary_distance(geom: OutlineGeometry, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Distance (T,) m from points (T, 2) in O to the outline, and the nearest point's arc
    length (T,) m. Signed: negative inside the outline (even-odd crossing test)."""
    k, t, d = geometry.nearest_segment(geom.vertices, points)
    lengths = jnp.linalg.norm(jnp.roll(geom.vertices, -1, axis=0) - geom.vertices, axis=1)
    s = geom.starts[k] + t * lengths[k]
    inside = geometry.point_in_polygon(points, geom.vertices)
    return jnp.where(inside, -d, d), s


def _ground_penetration(geom: OutlineGeometry, pos: jax.Array, rot: jax.Array) -> jax.Array:
    """(T,) m, how deep the lowest support point is below the plane."""
    z = pos[:, None, 2] + jnp.einsum("tij,sj->tsi", rot, geom.support)[..., 2]
    return jnp.max(geom.support_radius - z, axis=1)


def _rest(pos, yaw_u, dt, th) -> jax.Array:
    speed = jnp.linalg.norm(pos[-1, :2] - pos[-2, :2]) / dt
    spin = jnp.abs(yaw_u[-1] - yaw_u[-2]) / dt
    return (speed < th.rest_speed) & (spin < th.rest_spin)


def contact_fractions(loads, moving, weight, th) -> tuple[jax.Array, jax.Array]:
    """Fractions of a push's in-push steps (from the first step with a finger load to the
    finger's stop) with a loaded ground contact (total normal force >= th.ground_load x the load
    the ground carries: the slider's weight times the engine's ground_load_factor) and a loaded
    finger contact (>= th.finger_load x the window's mean finger normal force). loads: (T, 2) N
    (ground, finger); moving: (T,) bool; weight: () N, that load. Both are 0 for a push that
    never loaded the finger."""
    ground, finger = loads[:, 0], loads[:, 1]
    pressed = finger > 0
    window = (jnp.arange(finger.shape[0]) >= jnp.argmax(pressed)) & moving & jnp.any(pressed)
    steps = jnp.maximum(jnp.sum(window), 1)
    mean_finger = jnp.sum(jnp.where(window, finger, 0.0)) / steps
    ground_frac = jnp.sum(window & (ground >= th.ground_load * weight)) / steps
    finger_frac = jnp.sum(window & (finger >= th.finger_load * mean_finger)) / steps
    return ground_frac, finger_frac


def reduce_finger(
    qpos,
    loads,
    start,
    direction,
    cmd_travel,
    moving,
    weight,
    geom,
    *,
    a,
    pusher_qpos,
    radius,
    dt,
    th,
) -> dict[str, jax.Array]:
    """Outcome of single-finger pushes from their qpos trajectories (B, T, nq) and contact loads
    (B, T, 2) N (docs/physics.md, "Outcome of a push"); weight: (B,) N, the sliders' weights. lax.map over trials
    bounds the (T, V) distance tables' memory."""
    TRACE_COUNTS["reduce_finger"] += 1

    def one(args):
        q, load, p0, d, s_cmd, mov, w = args
        ground_frac, finger_frac = contact_fractions(load, mov, w, th)
        pos, yaw, rot = _pose_series(q, a)
        yaw_u = _unwrap(yaw, jnp.zeros(()))
        finger = q[:, jnp.array(pusher_qpos)]
        travel = (finger - p0) @ d
        off_line = jnp.abs((finger - p0) @ jnp.array([-d[1], d[0]]))
        lag = jnp.where(mov, s_cmd - travel, 0.0)
        finger_o = _to_object(finger, pos, yaw)
        dist, s = _boundary_distance(geom, finger_o)
        gap = dist - radius
        contact = gap <= th.touch_tol
        touched = jnp.any(contact)
        first = jnp.argmax(contact)
        last = contact.shape[0] - 1 - jnp.argmax(contact[::-1])
        after = jnp.arange(contact.shape[0]) >= first
        window = travel >= travel[first] + th.sense_travel
        k2 = jnp.where(jnp.any(window & after), jnp.argmax(window & after), contact.shape[0] - 1)
        turn = yaw_u[k2] - yaw_u[first]
        sense = jnp.where(touched & (jnp.abs(turn) >= th.sense_min), jnp.sign(turn), 0.0)
        last_touch = jax.lax.cummax(jnp.where(gap <= th.lost_tol, travel, -jnp.inf))
        lost = jnp.any(after & mov & (travel - last_touch > th.lost_travel))
        slid = s[last] - s[first]
        slid = jnp.mod(slid + geom.perimeter / 2, geom.perimeter) - geom.perimeter / 2
        penetration = jnp.maximum(jnp.max(-gap), jnp.max(_ground_penetration(geom, pos, rot)))
        broken = ~jnp.all(jnp.isfinite(q)) | (penetration > th.broken_penetration)
        return dict(
            dtheta=yaw_u[-1],
            displacement=pos[-1, :2],  # the push starts at the canonical pose
            initial_sense=sense.astype(jnp.int32),
            slid=jnp.where(touched, slid, 0.0),
            touched=touched,
            contact_lost=lost | ~touched,
            max_penetration=penetration,
            broken=broken,
            at_rest=_rest(pos, yaw_u, dt, th),
            finger_lag=jnp.max(lag),
            finger_off_line=jnp.max(jnp.where(mov, off_line, 0.0)),
            finger_contacts=jnp.max(
                geometry.touching_stretches(finger_o, geom.samples, radius, th.touch_tol)
            ),
            ground_contact_frac=ground_frac,
            finger_contact_frac=finger_frac,
        )

    args = (qpos, loads, start, direction, cmd_travel, moving, weight)
    return jax.lax.map(one, args, batch_size=GROUP)


def reduce_jaw(
    qpos, pose0, start, direction, offsets, geom, *, a, pusher_qpos, frames, radius, dt, th
) -> dict[str, jax.Array]:
    """Outcome of parallel-jaw pushes from their qpos trajectories (B, T, nq)."""
    TRACE_COUNTS["reduce_jaw"] += 1

    def one(args):
        q, p0, st, d, off = args
        pos, yaw, rot = _pose_series(q, a)
        yaw_u = p0[2] + _unwrap(yaw, p0[2])
        body = q[:, jnp.array(pusher_qpos)]
        travel = (body - st) @ d
        touched, touch_travel, penetration = [], [], []
        for k in range(2):
            dist, _ = _boundary_distance(geom, _to_object(body + off[k], pos, yaw))
            gap = dist - radius
            contact = gap <= th.touch_tol
            touched.append(jnp.any(contact))
            touch_travel.append(jnp.where(jnp.any(contact), travel[jnp.argmax(contact)], 0.0))
            penetration.append(jnp.max(-gap))
        penetration = jnp.maximum(
            jnp.max(jnp.stack(penetration)), jnp.max(_ground_penetration(geom, pos, rot))
        )
        poses = jnp.concatenate([pos[:, :2], yaw_u[:, None]], axis=1)
        idx = jnp.array(frames)
        return dict(
            pose_start=p0,
            pose_end=poses[-1],
            poses=poses[idx],
            travel=travel[idx],
            dtheta=yaw_u[-1] - p0[2],
            displacement=pos[-1, :2] - p0[:2],
            touched=jnp.stack(touched),
            touch_travel=jnp.stack(touch_travel),
            max_penetration=penetration,
            broken=~jnp.all(jnp.isfinite(q)) | (penetration > th.broken_penetration),
            at_rest=_rest(pos, yaw_u, dt, th),
        )

    return jax.lax.map(one, (qpos, pose0, start, direction, offsets), batch_size=GROUP)


def jaw_finger_tracks(outline, poses, travel, start, direction, offsets, *, radius, th) -> dict:
    """Each finger's contact history from a jaw push's K recorded instants (host numpy, either
    engine): how far its contact point slid along the outline from its first touch to its last
    (signed arc length, m, 0 where it never touched; touches within th.touch_tol, as
    reduce_finger's `slid`) and whether it lost contact mid-push (no contact within th.lost_tol
    for more than th.lost_travel of pusher travel after its first touch).

    outline: (V, 2) m. poses: (B, K, 3) the slider's world poses; travel: (B, K) m the pusher's;
    start: (B, 2) m the pusher body at t = 0; direction: (B, 2) world; offsets: (B, 2, 2) m.
    Returns slid (B, 2) m and contact_lost (B, 2) bool.
    """
    boundary = geometry.Outline(np.asarray(outline, dtype=float))
    poses, travel = np.asarray(poses, dtype=float), np.asarray(travel, dtype=float)
    body = start[:, None, :] + travel[..., None] * direction[:, None, :]
    rows, half = np.arange(len(poses)), boundary.perimeter / 2
    slid, lost = np.zeros((len(poses), 2)), np.zeros((len(poses), 2), bool)
    for k in range(2):
        local = geometry.rotate(body + offsets[:, None, k] - poses[..., :2], -poses[..., 2])
        s, dist = boundary.project(local.reshape(-1, 2))
        s, gap = s.reshape(travel.shape), dist.reshape(travel.shape) - radius
        touch, near = gap <= th.touch_tol, gap <= th.lost_tol
        first = np.argmax(touch, axis=1)
        last = travel.shape[1] - 1 - np.argmax(touch[:, ::-1], axis=1)
        along = s[rows, last] - s[rows, first]
        slid[:, k] = np.where(touch.any(1), np.mod(along + half, 2 * half) - half, 0.0)
        touched_at = np.maximum.accumulate(np.where(near, travel, -np.inf), axis=1)
        after = np.arange(travel.shape[1])[None, :] >= first[:, None]
        gone = after & (travel - touched_at > th.lost_travel)
        lost[:, k] = touch.any(1) & gone.any(1)
    return {"slid": slid, "contact_lost": lost}
