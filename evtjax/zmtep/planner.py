"""Pure translation with the modified ZMTEP (Sec. IV, Eq. 5 and 6): two-edge-contact
configurations from perceived contacts and a CoM region, the stable pushing directions, one- or
two-push plans; evtjax.zmtep.execute runs them with the two-finger pusher
(evtjax.sim.push.push_jaw).

    region = PlanningRegion.from_outline(vertices)             # e.g. estimate's region_mm
    stable = plan_configurations(spec, contacts, region, key)  # StableSet (assumed friction)
    plan = plan_translation(stable, target)                    # Plan: one or two pushes
    result = execute.execute_plans(scene, params, [plan] * B)          # TranslationResult (B,)

The per-pair geometry is one jitted vmap over the P sampled pairs (static shapes); what needs
shapely (can the fingers reach their contacts) and the plan itself (variable length) run on the
host. All in O and SI units; mm and degrees only in the JSON the commands print (`evtjax.pipeline`).

The planner knows only what a robot knows: the perceived contacts (ñ, δ), the CoM region and an
assumed lower bound on the pusher friction (`TranslateConfig.assumed_mu_p`; by default the
nominal one, the least that meets Eq. 5 at every perceived contact). It never sees the true
friction: a ray within ±(α_a - δ) of ñ lies inside the true cone n ± α for every true normal n
within δ of ñ and every α >= α_a, so what it plans holds for every true friction at least α_a.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import shapely
from shapely.geometry import Polygon

from evtjax import geometry
from evtjax.errors import EvtjaxError, input_error
from evtjax.geometry import cross, left_normal, rotate
from evtjax.objects import ObjectSpec
from evtjax.types import Configurations, Contacts

# |sin| of the angle between two directions below which they count as parallel (their lines
# meet too far away, or not at all, for an intersection to mean anything).
PARALLEL_SIN = 1e-3
LIMITS = ("normal", "friction")


@dataclasses.dataclass(frozen=True)
class TranslateConfig:
    """How the modified ZMTEP plans (the issue's defaults). SI units.

    n_pairs: pairs of contacts evaluated; when fewer pairs exist, every pair is.
    tolerance: m, one push only when its direction's error cannot take the object more than this
        off the target at the target's distance (d |sin φ|); otherwise two pushes (Eq. 6).
    cosine_threshold: the first version's rule instead, where given: one push when a stable
        direction lies within this cosine distance (1 - cos) of the target (None: `tolerance`).
    max_stroke: m, the widest jaw opening (distance between the finger centres).
    finger_radius: m, the fingers' radius (the finger centre sits this far out along -ñ).
    approach: m, the fingers start this far behind their contacts along n_d.
    min_normal_angle: rad, the two normals of a pair must be at least this far from parallel
        and antiparallel; it is also what makes two points of one curved edge "two edges" (an
        ellipse has a single edge).
    direction_bin: rad, stable directions closer than this are one direction (Eq. 6 runs over
        one configuration per bin).
    clearance: m, how much thinner than the finger the swept approach may be and still clear
        the object (soft contacts and outline simplification).
    assumed_mu_p: the pusher friction the user asserts as a lower bound (α_a = atan of it);
        None: the nominal friction, tan(2 max δ) over the valid contacts (Eq. 5 at every one).
    limits: which rays bound the contact forces: "friction" (ñ turned by ±(α_a - δ), the largest
        cone inside every friction cone the assumption allows; the exact cone when δ = 0) or
        "normal" (the paper's R_ñl, R_ñr, ñ turned by ±δ: inside every possible friction cone
        only where Eq. 5 holds for α_a, which `StableSet.friction_ok` records).
    min_press: both fingers must move into their edges, n_d · ñ at least this (a finger that
        moves within 10 deg of its edge's tangent slides along it more than it pushes).
    max_detour: a two-push plan should travel at most this many times the target distance (two
        nearly opposite directions span a target only with long pushes). The plan is the best
        pair within it; when no pair is, the pair with the least detour, and the plan says so
        (`Plan.note`): every target the stable directions positively span is planned.
    """

    n_pairs: int = 4096
    tolerance: float = 1e-3
    cosine_threshold: float | None = None
    assumed_mu_p: float | None = None
    max_stroke: float = 85e-3
    finger_radius: float = 5e-3
    approach: float = 10e-3
    min_normal_angle: float = math.radians(20.0)
    direction_bin: float = math.radians(1.0)
    clearance: float = 0.2e-3
    limits: str = "friction"
    max_detour: float = 3.0
    min_press: float = math.sin(math.radians(10.0))

    def __post_init__(self):
        if self.n_pairs < 1:
            raise input_error("translate", "n_pairs", "at least 1", self.n_pairs)
        if not (math.isfinite(self.tolerance) and self.tolerance >= 0):
            raise input_error("translate", "tolerance", "a finite length >= 0 m", self.tolerance)
        cosine = self.cosine_threshold
        if cosine is not None and not 0 <= cosine <= 1:
            raise input_error("translate", "cosine_threshold", "a number in [0, 1]", cosine)
        mu = self.assumed_mu_p
        if mu is not None and not (math.isfinite(mu) and 0 < mu <= 5):
            raise input_error("translate", "assumed_mu_p", "a friction in (0, 5]", mu)
        if not self.max_stroke > 0:
            raise input_error("translate", "max_stroke", "> 0 m", self.max_stroke)
        if self.limits not in LIMITS:
            raise input_error("translate", "limits", f"one of {LIMITS}", self.limits)
        if not (math.isfinite(self.max_detour) and self.max_detour >= 1):
            raise input_error("translate", "max_detour", "a finite number >= 1", self.max_detour)


# ---------------------------------------------------------------------------------------------
# The CoM region the planner works with


@dataclasses.dataclass(frozen=True)
class PlanningRegion:
    """A CoM region as the planner sees it: its outline (K, 2) m in O and its area centroid
    (2,) m. The strip test only needs the outline's convex hull (a strip is convex)."""

    vertices: np.ndarray
    centroid: np.ndarray

    @classmethod
    def from_outline(cls, vertices, source: str = "region") -> PlanningRegion:
        vertices = np.asarray(vertices, dtype=float)
        if vertices.ndim != 2 or vertices.shape[1] != 2 or len(vertices) < 3:
            raise input_error(source, "region_mm", "at least 3 [x, y] points", vertices.shape)
        if not np.all(np.isfinite(vertices)):
            raise input_error(source, "region_mm", "finite coordinates")
        polygon = Polygon(vertices)
        if not polygon.is_valid or polygon.area <= 0:
            raise input_error(source, "region_mm", "a simple polygon of positive area")
        c = polygon.centroid
        return cls(vertices, np.array([c.x, c.y]))

    @property
    def hull(self) -> np.ndarray:
        """(H, 2) m, the convex hull's vertices."""
        ring = np.asarray(shapely.convex_hull(shapely.multipoints(self.vertices)).exterior.coords)
        return ring[:-1]


def region_area_mm2(region: PlanningRegion) -> float:
    return float(Polygon(region.vertices).area) * 1e6


MAX_REGION_VERTICES = 100_000  # an estimate's outline has a few hundred


def region_outline(payload, path: Path) -> np.ndarray:
    """(K, 2) m, the `region_mm` of a parsed region file, checked field by field: a list of
    3 to MAX_REGION_VERTICES [x, y] pairs of finite numbers in mm (not strings, not booleans),
    each within 1 m of the origin of O. EvtjaxError naming the file and the field otherwise."""
    if not isinstance(payload, dict) or "region_mm" not in payload:
        raise input_error(path, "region_mm", "a list of [x, y] points in mm (field missing)")
    points = payload["region_mm"]
    if not (isinstance(points, list) and 3 <= len(points) <= MAX_REGION_VERTICES):
        got = f"{len(points)} points" if isinstance(points, list) else type(points).__name__
        raise input_error(
            path, "region_mm", f"a list of 3 to {MAX_REGION_VERTICES:,} [x, y] points in mm", got
        )
    for i, point in enumerate(points):
        ok = isinstance(point, list) and len(point) == 2
        ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in point)
        if ok:
            ok = all(abs(v) <= 1000 for v in point)  # also refuses NaN, inf and huge ints
        if not ok:
            raise input_error(
                path, f"region_mm[{i}]", "[x, y], two finite numbers in mm within 1000", point
            )
    return np.asarray(points, dtype=float) * 1e-3


def region_from_json(path: Path, spec: ObjectSpec) -> PlanningRegion:
    """The `region_mm` outline of a JSON file (e.g. `evtjax estimate --json`), checked field by
    field (`region_outline`) and to lie inside the object's convex hull (1 mm tolerance)."""
    from evtjax.user_files import load_json

    payload = load_json(path, "region file (--region-from)")
    region = PlanningRegion.from_outline(region_outline(payload, Path(path)), str(path))
    hull = spec.polygon.convex_hull.buffer(1e-3)
    if not hull.contains(Polygon(region.vertices)):
        raise input_error(path, "region_mm", f"a region inside the convex hull of {spec.name}")
    return region


# ---------------------------------------------------------------------------------------------
# Pair geometry (jitted, one pair at a time under vmap)


def _solve2(a: jax.Array, b: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Coefficients (x, y) with x a + y b = v for (2,) vectors, and whether a, b are far enough
    from parallel for them to mean anything."""
    det = cross(a, b)
    ok = jnp.abs(det) > PARALLEL_SIN
    safe = jnp.where(ok, det, 1.0)
    return cross(v, b) / safe, cross(a, v) / safe, ok


def _positively_span(a: jax.Array, b: jax.Array, v: jax.Array) -> jax.Array:
    """() bool: v = x a + y b with x, y >= 0 (the two rays' directions positively span v)."""
    x, y, ok = _solve2(a, b, v)
    return ok & (x >= 0) & (y >= 0)


def _meet(p1, d1, p2, d2) -> tuple[jax.Array, jax.Array]:
    """(2,) m, where the lines (p1, d1) and (p2, d2) meet, and whether they do."""
    det = cross(d1, d2)
    ok = jnp.abs(det) > PARALLEL_SIN
    t = cross(p2 - p1, d2) / jnp.where(ok, det, 1.0)
    return p1 + t * d1, ok


def _configuration(p, n, n_l, n_r, delta, centroid, region_hull, radius, max_stroke, min_press):
    """One two-edge-contact configuration (Sec. IV, Fig. 10): p, n, n_l, n_r (2, 2) for the
    contacts i, j; delta (2,) rad; centroid (2,) m; region_hull (H, 2) m. Returns the fields of
    `Configurations` for this pair (kept before the host-side reach test)."""
    x, ok_x = _meet(p[0], n[0], p[1], n[1])
    v = x - centroid
    dist = jnp.linalg.norm(v)
    bisector = (n[0] + n[1]) / jnp.maximum(jnp.linalg.norm(n[0] + n[1]), 1e-12)
    # n_d runs along the line from the region's centroid through R_ñ^i ∩ R_ñ^j.
    nd = jnp.where(dist > 1e-9, v / jnp.maximum(dist, 1e-12), bisector)
    a, b, ok_n = _solve2(n[0], n[1], nd)
    nd = jnp.where(a + b < 0, -nd, nd)  # the sign that puts it in the cone of the normals
    in_cone = _positively_span(n[0], n[1], nd)
    spans = _positively_span(n_l[0], n_l[1], nd) & _positively_span(n_r[0], n_r[1], nd)
    x_left, ok_l = _meet(p[0], n_l[0], p[1], n_l[1])
    x_right, ok_r = _meet(p[0], n_r[0], p[1], n_r[1])
    # The tolerance range is the strip between the lines along n_d through x_left and x_right;
    # the region is inside it when its extent across n_d lies strictly between theirs.
    u = left_normal(nd)
    lines = jnp.stack([x_left @ u, x_right @ u])
    extent = region_hull @ u
    margin = jnp.minimum(jnp.min(extent) - jnp.min(lines), jnp.max(lines) - jnp.max(extent))
    covers = ok_l & ok_r & (margin > 0)
    fingers = p - radius * n
    width = jnp.linalg.norm(fingers[1] - fingers[0])
    presses = (nd @ n[0] >= min_press) & (nd @ n[1] >= min_press)
    stable = ok_x & ok_n & in_cone & spans & covers & presses
    kept = stable & (width <= max_stroke)
    return dict(
        contacts=p,
        normals=n,
        direction=nd,
        x_left=x_left,
        x_right=x_right,
        margin=margin,
        width=width,
        delta=jnp.max(delta),
        spans=spans,
        covers=covers,
        stable=stable,
        kept=kept,
    )


@jax.jit
def evaluate_pairs(
    contacts: Contacts,
    pairs: jax.Array,
    pair_ok: jax.Array,
    centroid: jax.Array,
    region_hull: jax.Array,
    radius: jax.Array,
    max_stroke: jax.Array,
    min_press: jax.Array,
) -> Configurations:
    """The configurations of P contact pairs (Sec. IV's pipeline: n_d, positive span of the
    limits, tolerance range covering the CoM region, stroke).

    contacts: (M,) candidates. pairs: (P, 2) int32 indices into them. pair_ok: (P,) bool, the
    pair is admissible (two edges, both valid, normals far from (anti)parallel). centroid: (2,)
    m. region_hull: (H, 2) m. radius, max_stroke: () m. min_press: () the least n_d · ñ.
    """
    take = lambda x: x[pairs]  # noqa: E731 - (M, ...) -> (P, 2, ...)
    out = jax.vmap(_configuration, in_axes=(0, 0, 0, 0, 0, None, None, None, None, None))(
        take(contacts.p),
        take(contacts.n),
        take(contacts.n_l),
        take(contacts.n_r),
        take(contacts.delta),
        centroid,
        region_hull,
        radius,
        max_stroke,
        min_press,
    )
    out["kept"] = out["kept"] & pair_ok
    out["stable"] = out["stable"] & pair_ok
    return Configurations(**out)


def sample_pairs(key: jax.Array, m: int, n_pairs: int) -> np.ndarray:
    """(P, 2) int32 unordered pairs i < j of m contacts: all of them when there are at most
    n_pairs, else n_pairs drawn uniformly without replacement (P = min(n_pairs, m(m-1)/2))."""
    i, j = np.triu_indices(m, k=1)
    if len(i) > n_pairs:
        pick = np.sort(np.asarray(jax.random.choice(key, len(i), (n_pairs,), replace=False)))
        i, j = i[pick], j[pick]
    return np.stack([i, j], axis=1).astype(np.int32)


def admissible_pairs(spec: ObjectSpec, contacts: Contacts, pairs: np.ndarray, config) -> np.ndarray:
    """(P,) bool: both contacts valid, on two different edges (or far enough apart in normal
    on one curved edge), and normals at least `min_normal_angle` from parallel both ways."""
    valid = np.asarray(contacts.valid)
    edge = np.asarray(contacts.edge_id)
    n = np.asarray(contacts.n, dtype=float)
    i, j = pairs[:, 0], pairs[:, 1]
    straight = np.array([e.straight for e in spec.edges])[edge]
    sin = np.abs(cross(n[i], n[j]))
    apart = sin >= math.sin(config.min_normal_angle)
    two_edges = (edge[i] != edge[j]) | (~straight[i] & ~straight[j])
    return valid[i] & valid[j] & two_edges & apart


def _reachable(spec: ObjectSpec, configs: dict, config: TranslateConfig) -> np.ndarray:
    """(K,) bool: both fingers, swept along -n_d from their touch positions to outside the
    object's reach, clear the true outline (a concave object can shadow a contact)."""
    if len(configs["direction"]) == 0:
        return np.zeros(0, bool)
    r = config.finger_radius
    d = configs["direction"][:, None, :]
    touch = configs["contacts"] - r * configs["normals"]
    near = touch - 0.5e-3 * d
    far = touch - (spec.size + config.approach) * d
    lines = shapely.linestrings(np.stack([near, far], axis=2).reshape(-1, 2, 2))
    swept = shapely.buffer(lines, r - config.clearance)
    hit = shapely.intersects(swept, spec.polygon).reshape(-1, 2)
    return ~hit.any(axis=1)


# ---------------------------------------------------------------------------------------------
# The stable set


@dataclasses.dataclass(frozen=True)
class StableSet:
    """The kept configurations of one object and CoM region (host side, numpy).

    configs: dict of `Configurations` fields for the K kept pairs, sorted by direction angle.
    friction_ok: (K,) bool, Eq. 5 alpha_a >= 2 delta for the assumed friction and the pair's
        larger delta. evaluated: how many pairs were tested. region: the CoM region used.
    assumed_mu_p: the friction planned with (the asserted lower bound, or the nominal one).
    success: None, or (K,) calibrated lower bounds on each configuration's success (a push
        that translates; evtjax.calibrated), which then rank the configurations first.
    """

    configs: dict
    friction_ok: np.ndarray
    evaluated: int
    region: PlanningRegion
    assumed_mu_p: float
    success: np.ndarray | None = None

    @property
    def angles(self) -> np.ndarray:
        """(K,) rad, the directions n_d from +x, counter-clockwise."""
        return geometry.angle_of(self.configs["direction"])

    def __len__(self) -> int:
        return len(self.friction_ok)

    @property
    def spans_plane(self) -> bool:
        """The stable directions positively span R^2 (every target reachable): no angular gap
        between consecutive directions reaches pi."""
        return largest_gap(self.angles) < math.pi

    def preference(self) -> np.ndarray:
        """(K,) sort key, larger is better: the calibrated success where there is one, then
        Eq. 5, then the widest pair (the largest tolerance range, Sec. IV)."""
        key = self.friction_ok * 1e3 + self.configs["width"]
        if self.success is None:
            return key
        return np.asarray(self.success, float) * 1e6 + key

    def directions(self, bin_width: float) -> list[np.ndarray]:
        """The stable directions, binned by angle: one index array (into the configurations)
        per non-empty bin, best first within each."""
        bins = np.floor((self.angles + math.pi) / bin_width).astype(int)
        pref = self.preference()
        groups = []
        for b in np.unique(bins):
            members = np.flatnonzero(bins == b)
            groups.append(members[np.argsort(-pref[members])])
        return groups


def separation_over_region_width(
    contacts, directions, region_hull
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How far apart a configuration's contacts are against how wide the CoM region is across
    its push: contacts (K, 2, 2) m, directions (K, 2) unit n_d, region_hull (H, 2) m. Returns
    (K,) m the distance between the two contacts, (K,) m the region's extent along
    left_normal(n_d) (max - min of its hull's projections), and (K,) their ratio."""
    contacts = np.asarray(contacts, dtype=float).reshape(-1, 2, 2)
    across = left_normal(np.asarray(directions, dtype=float).reshape(-1, 2))
    separation = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    extent = np.asarray(region_hull, dtype=float) @ across.T  # (H, K)
    width = extent.max(axis=0) - extent.min(axis=0)
    return separation, width, separation / np.maximum(width, 1e-12)


def largest_gap(angles) -> float:
    """rad, the widest angle between consecutive directions (2 pi for none): directions
    positively span R^2 exactly when it is below pi."""
    a = np.sort(np.mod(np.asarray(angles, dtype=float), 2 * math.pi))
    if len(a) == 0:
        return 2 * math.pi
    return float(np.diff(np.concatenate([a, a[:1] + 2 * math.pi])).max())


def largest_delta(contacts: Contacts) -> float | None:
    """rad, the largest normal bound over the valid candidates (None: no valid candidate)."""
    delta = np.asarray(contacts.delta, dtype=float)[np.asarray(contacts.valid, bool)]
    return float(delta.max()) if delta.size else None


def nominal_mu_p(contacts: Contacts) -> float:
    """The paper's nominal pusher friction: the least mu_p with Eq. 5 (alpha >= 2 delta) at
    every valid perceived contact, tan(2 max delta)."""
    delta = largest_delta(contacts)
    if delta is None:
        raise EvtjaxError("translate: no valid contact candidates to take a nominal friction from")
    return math.tan(min(2 * delta, math.radians(89.0)))


def assumed_mu_p(contacts: Contacts, config: TranslateConfig) -> float:
    """The friction the planner works with: the asserted bound, else the nominal one."""
    return nominal_mu_p(contacts) if config.assumed_mu_p is None else float(config.assumed_mu_p)


def force_limits(contacts: Contacts, mu_p: float, limits: str) -> Contacts:
    """The contacts with n_l, n_r set to the rays that bound each contact force: ñ ± (α_a - δ)
    (limits "friction", empty where α_a < δ) or the normal bounds as perceived ("normal")."""
    if limits == "normal":
        return contacts
    spread = jnp.maximum(jnp.arctan(mu_p) - contacts.delta, 0.0)
    return dataclasses.replace(
        contacts, n_l=rotate(contacts.n, spread), n_r=rotate(contacts.n, -spread)
    )


def _evaluate(spec, contacts, region, key, config) -> tuple[np.ndarray, dict]:
    """Admissible pairs and their configurations (host numpy) for plan_configurations."""
    pairs = sample_pairs(key, int(np.shape(contacts.p)[0]), config.n_pairs)
    ok = admissible_pairs(spec, contacts, pairs, config)
    if not ok.any():
        raise EvtjaxError(
            f"{spec.name}: no stable configuration: no two contacts lie on different edges "
            "with normals far enough apart"
        )
    hull = region.hull
    padded = np.concatenate([hull, np.repeat(hull[:1], (-len(hull)) % 32, axis=0)])
    out = evaluate_pairs(
        contacts,
        jnp.asarray(pairs),
        jnp.asarray(ok),
        jnp.asarray(region.centroid, jnp.float32),
        jnp.asarray(padded, jnp.float32),
        jnp.float32(config.finger_radius),
        jnp.float32(config.max_stroke),
        jnp.float32(config.min_press),
    )
    host = {f.name: np.asarray(getattr(out, f.name), dtype=float) for f in dataclasses.fields(out)}
    return ok, host


def plan_configurations(
    spec: ObjectSpec,
    contacts: Contacts,
    region: PlanningRegion,
    key: jax.Array,
    *,
    config: TranslateConfig = TranslateConfig(),
) -> StableSet:
    """The modified ZMTEP's stable pushing directions and their configurations (Sec. IV),
    planned with the assumed friction only (config.assumed_mu_p, or the nominal one).

    contacts: (M,) perceived candidates. key: draws the pairs when there are more than
    config.n_pairs. Raises EvtjaxError when no configuration survives, saying why.
    """
    mu_p = assumed_mu_p(contacts, config)
    ok, host = _evaluate(spec, force_limits(contacts, mu_p, config.limits), region, key, config)
    kept = host["kept"].astype(bool)
    unstroked = host["stable"].astype(bool)  # every condition but the stroke
    if not kept.any():
        if unstroked.any():
            need = host["width"][unstroked].min()
            raise EvtjaxError(
                f"{spec.name}: no stable configuration fits the stroke of "
                f"{config.max_stroke * 1e3:g} mm (the narrowest needs {need * 1e3:.1f} mm): "
                f"the CoM region ({region_area_mm2(region):.0f} mm^2) needs a wider tolerance "
                f"range than the assumed friction mu_p {mu_p:.3f} gives within the stroke "
                "(assert a larger lower bound with --assumed-mu-p, e.g. a high-friction wrap, "
                "or allow a wider --max-stroke-mm)"
            )
        raise EvtjaxError(
            f"{spec.name}: no stable configuration: no pair of contacts has {config.limits} "
            "limits that positively span its direction with a tolerance range covering the CoM "
            f"region ({region_area_mm2(region):.0f} mm^2; a smaller region or a larger assumed "
            "friction (--assumed-mu-p) widen the ranges)"
        )
    chosen = {k: v[kept] for k, v in host.items() if k not in ("kept", "stable", "spans", "covers")}
    reach = _reachable(spec, chosen, config)
    if not reach.any():
        raise EvtjaxError(f"{spec.name}: no stable configuration the fingers can reach")
    chosen = {k: v[reach] for k, v in chosen.items()}
    order = np.argsort(np.arctan2(chosen["direction"][:, 1], chosen["direction"][:, 0]))
    chosen = {k: v[order] for k, v in chosen.items()}
    friction_ok = np.arctan(mu_p) >= 2 * chosen["delta"] - 1e-6  # Eq. 5 (float32 deltas)
    return StableSet(chosen, friction_ok, int(len(ok)), region, float(mu_p))


# ---------------------------------------------------------------------------------------------
# Plans


@dataclasses.dataclass(frozen=True)
class PlannedPush:
    """One jaw push of a plan, in O at the pose the push starts from.

    contacts: (2, 2) m. direction: (2,) unit n_d. distance: m, travel after touching.
    width: m, the stroke it needs. margin: m, the tolerance range's margin around the region.
    friction_ok: Eq. 5 holds for this configuration.
    success: its calibrated success bound (None without a calibration).
    """

    contacts: np.ndarray
    direction: np.ndarray
    distance: float
    width: float
    margin: float
    friction_ok: bool
    success: float | None = None


@dataclasses.dataclass(frozen=True)
class Plan:
    """A translation plan: target (2,) m in O (from the canonical pose), one or two pushes.
    note: what the plan had to give up, e.g. a two-push plan beyond `max_detour` (None: none).
    """

    target: np.ndarray
    pushes: tuple[PlannedPush, ...]
    note: str | None = None

    @property
    def detour(self) -> float:
        """The pushes' total distance over the target's (1 for a straight single push)."""
        return sum(p.distance for p in self.pushes) / float(np.linalg.norm(self.target))


def configuration_push(stable: StableSet, k: int, distance: float) -> PlannedPush:
    """A push of `distance` m with the stable set's configuration k."""
    c = stable.configs
    return PlannedPush(
        contacts=c["contacts"][k],
        direction=c["direction"][k],
        distance=float(distance),
        width=float(c["width"][k]),
        margin=float(c["margin"][k]),
        friction_ok=bool(stable.friction_ok[k]),
        success=None if stable.success is None else float(stable.success[k]),
    )


def single_push_miss(directions: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(K,) m, how far a single push along each unit direction (K, 2) stops from the target
    (2,) m when it travels the target's projection on it: d |sin φ| ahead of the object, the
    whole distance for a direction at or beyond 90 deg from the target."""
    d_target = float(np.linalg.norm(target))
    along = directions @ target
    return np.where(along > 0, np.abs(cross(directions, target)), d_target)


def plan_translation(
    stable: StableSet, target, config: TranslateConfig = TranslateConfig()
) -> Plan:
    """One push when a stable direction's error cannot take the object more than
    config.tolerance off the target at its distance (the widest such configuration, preferring
    those that meet Eq. 5), else the two stable directions that positively span it with the
    least total distance (Eq. 6) within config.max_detour times the target distance, or, when
    no pair is within it, the pair with the least detour (the plan's `note` says so). With a
    calibrated stable set (`success`), the configurations most likely to translate come first
    in both cases (within the detour limit).

    target: (2,) m. The single push travels the target's projection on its direction (the
    closest it can get). Raises EvtjaxError for a zero target or one outside the positive span
    of the stable directions (no pair spans it).
    """
    target = np.asarray(target, dtype=float)
    d_target = float(np.linalg.norm(target))
    if not d_target > 1e-6:
        raise input_error("translate", "target", "a displacement of non-zero length", target)
    n_target = target / d_target
    d = stable.configs["direction"]
    if config.cosine_threshold is None:
        near = np.flatnonzero(single_push_miss(d, target) <= config.tolerance)
    else:
        near = np.flatnonzero(1.0 - d @ n_target <= config.cosine_threshold)
    if near.size:
        k = near[np.argmax(stable.preference()[near])]
        return Plan(target, (configuration_push(stable, k, float(d[k] @ target)),))
    best = np.array([g[0] for g in stable.directions(config.direction_bin)])
    a, b = np.meshgrid(best, best, indexing="ij")
    a, b = a.ravel(), b.ravel()
    # Eq. 6: [d_i, d_j] = d_target [n_i, n_j]^-1 n_target, both >= 0, least d_i + d_j.
    det = cross(d[a], d[b])
    ok = np.abs(det) > PARALLEL_SIN
    safe = np.where(ok, det, 1.0)
    di = d_target * cross(n_target, d[b]) / safe
    dj = d_target * cross(d[a], n_target) / safe
    spans = ok & (di >= 0) & (dj >= 0)
    deg = math.degrees(math.atan2(n_target[1], n_target[0]))
    if not spans.any():
        raise EvtjaxError(
            f"translate: target: the direction {deg:.1f} deg is not reachable: no stable "
            f"direction reaches it within the tolerance of {config.tolerance * 1e3:g} mm and no "
            f"two of the {len(best)} stable directions positively span it (the largest gap "
            f"between them is {math.degrees(largest_gap(stable.angles)):.1f} deg)"
        )
    feasible = spans & (di + dj <= config.max_detour * d_target)
    note = None
    if feasible.any():
        total = np.where(feasible, di + dj, np.inf)
        if stable.success is not None:  # calibrated: the least likely to fail, then the shortest
            failure = 2.0 - stable.success[a] - stable.success[b]
            total = np.where(feasible, failure * 1e6 + di + dj, np.inf)
    else:
        total = np.where(spans, di + dj, np.inf)
        least = float(total.min()) / d_target
        note = (
            f"no two of the {len(best)} stable directions span the target direction {deg:.1f} "
            f"deg within {config.max_detour:g} times its distance; planned the pair with the "
            f"least detour, {least:.2f} times"
        )
    w = int(np.argmin(total))
    pushes = (configuration_push(stable, a[w], di[w]), configuration_push(stable, b[w], dj[w]))
    return Plan(target, pushes, note)
