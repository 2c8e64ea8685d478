"""Real pushes through the voting rules, with the true CoM at the area centroid (uniform steel:
the origin of O):
1. the MVT vote under an assumed friction against the observed final sense of rotation;
2. the CoM-region update (Alg. 1, rules of docs/theory.md) of each push alone: does it keep the centroid;
and, for a raw recording, the instantaneous sense of rotation over the push (EVT 2).
The vote and the update run jitted and vmapped over pushes.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from evtjax import geometry
from evtjax.errors import input_error
from evtjax.replay.dataset import RECORDING_STEP_S, ReplayFile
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

# Rotations below this are counted apart from the vote, and are the pure-translation case
# (theta_PT) of the update rule.
SMALL_ROTATION_RAD = math.radians(1.0)
# A deciding ray this close to the centroid votes on the CoM's uncertainty, not the physics.
MOMENT_ARM_M = 1e-3
DISAGREEMENT_CAUSES = (
    "corner_contact",
    "small_rotation",
    "moment_arm_under_1mm",
    "outside_cone",
    "unexplained",
)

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
# docs/physics.md "Outcome of a push": the initial sense is read over the first 2 mm of travel after contact and
# is 0 below 0.05 deg; the same definitions apply to the real recording.
INITIAL_SENSE_TRAVEL_M = 2e-3
INITIAL_SENSE_MIN_RAD = math.radians(0.05)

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

    def causes(self) -> np.ndarray:
        """(N,) str: '' where the observed sense is the vote's (or no rotation at all), else why
        they differ, the first that holds (issue 14): a contact within the corner radius of a
        vertex (the normal is not the outline's), a rotation under 1 deg (theta_PT: noise can
        give it either sign), a deciding ray within MOMENT_ARM_M of the centroid (the true CoM
        is not the centroid: the lead-free objects' CoM is known to about a millimetre), the
        push outside the friction cone (the vote then rests on the assumed mu_p), else
        'unexplained'."""
        cause = np.where(
            (self.predicted != self.observed) & (self.observed != 0), "unexplained", ""
        ).astype(object)
        checks = (
            ("corner_contact", self.corner),
            ("small_rotation", self.small),
            ("moment_arm_under_1mm", np.abs(self.arm) < MOMENT_ARM_M),
            ("outside_cone", ~self.inside_cone),
        )
        open_ = cause == "unexplained"
        for name, hit in checks:
            cause[open_ & hit] = name
            open_ &= ~hit
        return cause.astype(str)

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
    """Whether the update rule of each push alone keeps `com` (Alg. 1 step, docs/theory.md rules):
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
    turn (0.05 deg); the initial sense over the first 2 mm after the touch (docs/physics.md); the final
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
