"""MJCF scene for pushing one object: `ObjectSpec` → `Scene` (MJCF text, compiled MjModel, ids).

One scene per object, pusher kind, ground pressure model and finger radius; the physics stage
(evtjax.sim.push) compiles it once per batch size and varies the true per-trial quantities (CoM,
mass, inertia, frictions, finger placement) through model fields, never by regenerating MJCF.

Layout, all in the object frame O at the canonical pose (z = 0 on the support plane):
- the slider on a free joint: the outline as one convex mesh prism, or several convex prisms from
  a decomposition of the outline when it is concave or has more vertices than MJX keeps per face;
- the ground plane, and either a grid of small support pads under the outline (`pads`) or the
  prisms' own contacts with the plane (`corners`) as the ground pressure model;
- the pusher: one vertical capsule (or sphere) finger, or a parallel-jaw pair of fingers on one
  body, driven along x and y by position + velocity actuators on two slide joints. The pusher body
  is heavy (100 kg) so contact loads barely slow it (probe notes: a mocap pusher is wrong for
  friction and sinks into the slider). Each finger hangs from it on a free vertical slide (a
  light, gravity-compensated tip), so its contact carries no vertical friction (`tip_mass`).
Every contact is an explicit `<pair>` (all geoms have contype = conaffinity = 0), so μ_p and μ_g are
set independently per trial through `pair_friction`.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import shapely
import shapely.ops
from shapely.geometry import Point, Polygon

from evtjax import geometry
from evtjax.errors import EvtjaxError
from evtjax.objects import CURVE_NORMAL_ERROR_RAD, ObjectSpec, thin_by_normal
from evtjax.sim.config import PRESSURE_MODELS

# Rim pads (see support_pads): the hull is simplified to this tolerance, and at most this many.
RIM_TOLERANCE = 0.5e-3
RIM_PADS = 32
PUSHER_KINDS = ("finger", "jaw")
FINGER_SHAPES = ("capsule", "sphere")

# MJX keeps at most 20 vertices per coplanar hull face and decimates larger faces
# (mjx/_src/mesh.py, _MAX_HULL_FACE_VERTICES), so no prism may have more than this many.
MAX_PIECE_VERTICES = 20
# m, how far the `corners` model's ground prisms may depart from the physics outline (the distance
# bound the physics outline itself had before it kept the curves' normals).
GROUND_TOLERANCE = 1e-4
# Two vertices closer than this are one (matching triangulation output back to the outline).
_SAME_POINT_M = 1e-9


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """Solver and drive settings shared by both engines (evidence: `sim.solver_study`).

    timestep: s. iterations / ls_iterations: Newton solver limits (MJX runs them as fixed loops
    with early exit at `tolerance`, native MuJoCo the same). impratio: frictional-to-normal
    impedance ratio; >= 10 stops creep under a sustained tangential load (probe notes).
    pusher_mass: kg. drive_kp: N/m on the target position; drive_kv: N s/m on the target
    velocity, chosen critically damped for the pusher mass (kv = 2 sqrt(kp m)).
    contact_timeconst: s, the finger contacts' soft-constraint time constant (solref, damping 1).
    MuJoCo's default 20 ms lets a 0.1 kg slider sink 0.4 mm into the finger; 4 ms keeps
    penetration near 0.1 mm and stays at >= 2 timesteps, MuJoCo's stability rule.
    ground_timeconst, ground_dampratio: the slider-ground contacts' solref. Under its weight
    alone (ground_load_factor 1), at 4 ms a sliding slider hops off its pads every other step (MuJoCo's convex contacts push a sliding contact
    apart at about mu x its slip speed): evt2_sliding's pushes stand on the ground in a median
    75% of their steps. At 10 ms they did in 94%, but the slider then tipped onto its edge in
    1.9% of those pushes (penetration over 2 mm: broken) against 0.04%, for the same agreement
    with the MVT (99.9% inside the cone), so the stiffer ground stayed (issue 14).
    Euler, not implicitfast: with implicitfast and 10 Newton iterations native MuJoCo let the
    slider bounce (penetration 4-10 mm) in this scene; Euler matched 100 iterations.
    ground_load_factor: the slider presses on the ground with this many times its
    weight (an extra downward force at its CoM, MuJoCo's gravcomp), and the ground pairs carry
    mu_g / ground_load_factor, so the ground's friction force, the pressure distribution and the
    slider's inertia are unchanged. The hop above comes from the ground friction: on a
    frictionless ground the pads stay loaded in every step, and its separating velocity scales
    with mu, while the load that pulls the pads back scales with the weight. At 50 the
    pads stay loaded in every step of evt2_sliding's and the discriminating pushes (`evtjax bench engines
    --discriminating`), and the slider sinks 0.005-0.03 mm (it starts there: Scene.rest_height).
    A stiffer ground impedance (solimp 0.98-0.995) let a 150 mm/s touch drive the pads 3 mm in.
    """

    timestep: float = 2e-3
    iterations: int = 10
    ls_iterations: int = 10
    tolerance: float = 1e-8
    impratio: float = 10.0
    integrator: str = "Euler"
    cone: str = "elliptic"
    pusher_mass: float = 100.0
    drive_kp: float = 1e6
    contact_timeconst: float = 4e-3
    ground_timeconst: float = 4e-3
    ground_dampratio: float = 1.0
    ground_load_factor: float = 50.0

    @property
    def drive_kv(self) -> float:
        return 2.0 * math.sqrt(self.drive_kp * self.pusher_mass)


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """What a scene is built from besides the object.

    pusher: "finger" (one finger) or "jaw" (two fingers on one body for ZMTEP).
    finger_radius: m (default 5 mm). finger_shape: "capsule" (vertical, spans the object's
    height) or "sphere" (at mid-height). max_stroke: m, the widest jaw opening (default 85 mm).
    pressure: "pads" (pads_n x pads_n grid of support pads clipped to the outline, each a sphere
    of pad_radius m) or "corners" (the prisms' contacts with the plane).
    max_normal_error: rad, how far each facet normal of the physics outline may turn from the
    asset's exact normal along it (default 0.5 deg; physics_outline). The physics outline is
    both engines' (MuJoCo's prisms, the quasi-static contact) and the outcomes'. A distance bound
    (0.1 mm, Douglas-Peucker) left the ellipse 71 vertices with facet normals up to 4.2 deg off
    the curve, which moved a low-mu_p push by 2 deg.
    tip_mass: kg, each finger a light tip on a free vertical slide of the pusher (gravity
    compensated, +-3 mm, a 1 N/m centring spring); 0 fixes the fingers to the pusher body.
    Planar pushing has no vertical friction at the finger, but a finger fixed in height spent
    87-100% of its friction cone on vertical friction against the slider's step-to-step rocking
    (0.003 deg) and slid inside the cone. On issue 14's 240 discriminating pushes (`evtjax bench
    engines --discriminating`) the tip took MuJoCo's agreement with the quasi-static engine from
    22.5% to 48.3% (initial sense) and from 65% to 79% (sign of dtheta). A lighter tip (5 g)
    wandered and let a fast push tilt the slider by 0.5 deg; heavier ones (50-200 g) again
    resist the rocking.
    """

    pusher: str = "finger"
    finger_radius: float = 5e-3
    finger_shape: str = "capsule"
    max_stroke: float = 85e-3
    pressure: str = "pads"
    pads_n: int = 5
    pad_radius: float = 1e-3
    pad_min_cell_fraction: float = 0.2
    max_normal_error: float = CURVE_NORMAL_ERROR_RAD
    tip_mass: float = 0.01
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)

    def __post_init__(self):
        if self.pusher not in PUSHER_KINDS:
            raise EvtjaxError(f"scene: pusher: expected one of {PUSHER_KINDS}, got {self.pusher!r}")
        if self.pressure not in PRESSURE_MODELS:
            raise EvtjaxError(
                f"scene: pressure: expected one of {PRESSURE_MODELS}, got {self.pressure!r}"
            )
        if self.finger_shape not in FINGER_SHAPES:
            raise EvtjaxError(
                f"scene: finger_shape: expected one of {FINGER_SHAPES}, got {self.finger_shape!r}"
            )
        if not self.finger_radius > 0:
            raise EvtjaxError(f"scene: finger_radius: expected > 0 m, got {self.finger_radius}")
        if self.pads_n < 1:
            raise EvtjaxError(f"scene: pads_n: expected >= 1, got {self.pads_n}")
        if not CURVE_NORMAL_ERROR_RAD <= self.max_normal_error < math.pi / 4:
            # The physics outline keeps a subset of the asset's vertices: it cannot be finer.
            raise EvtjaxError(
                f"scene: max_normal_error: expected in [{CURVE_NORMAL_ERROR_RAD:.6f}, pi/4) rad "
                f"(the asset outline's own bound, {math.degrees(CURVE_NORMAL_ERROR_RAD):g} deg, "
                f"and up), got {self.max_normal_error}"
            )
        if not self.tip_mass >= 0:
            raise EvtjaxError(f"scene: tip_mass: expected >= 0 kg, got {self.tip_mass}")


@dataclasses.dataclass(frozen=True, eq=False)  # hashed by identity: engines cache per scene
class Scene:
    """A compiled pushing scene (host side; not a pytree).

    outline: (V, 2) m, the physics outline in O (counter-clockwise): the asset's vertices, its
        curves thinned to facets within `config.max_normal_error` of the curve's normal;
        contact geometry and outcomes use it.
    pieces: convex prisms' outlines, each (Vi, 2) m, counter-clockwise.
    pads: (P, 2) m, support pad centres in O (empty for `corners`).
    com_template: (3,) m, the template CoM (off zero on purpose, see `build_scene`).
    Index fields name MuJoCo ids: slider body, its free joint's qpos/qvel addresses, the pusher's
    slide joints (x, y), the finger geoms, the pusher-object pairs (μ_p) and ground pairs (μ_g).
    ground_load_slots / finger_load_slots: sensordata indices of the normal force of each contact
    slot of the load sensors (slider-ground, finger-slider); their sum is that side's total normal
    force in the step (native MuJoCo reads them from mujoco.rollout's sensordata).
    rest_height: m, the slider origin's height at rest on the ground (below 0: sunk in).
    """

    spec: ObjectSpec
    config: SceneConfig
    xml: str
    model: mujoco.MjModel
    outline: np.ndarray
    pieces: tuple[np.ndarray, ...]
    pads: np.ndarray
    com_template: np.ndarray
    slider_body: int
    slider_qpos: int
    slider_qvel: int
    pusher_body: int
    pusher_qpos: np.ndarray
    pusher_qvel: np.ndarray
    finger_geoms: np.ndarray
    finger_pairs: np.ndarray
    ground_pairs: np.ndarray
    ground_load_slots: np.ndarray
    finger_load_slots: np.ndarray
    rest_height: float = 0.0

    @property
    def thickness(self) -> float:
        return self.spec.thickness

    @property
    def n_fingers(self) -> int:
        return len(self.finger_geoms)


# ---------------------------------------------------------------------------------------------
# Geometry


def physics_outline(spec: ObjectSpec, max_normal_error: float) -> np.ndarray:
    """(V', 2) m: the asset's outline with its curved and polyline edges thinned by the normal's
    turn: each facet of the result joins two of the asset's vertices on one edge, and its normal
    is within `max_normal_error` rad of the asset's exact normal at both ends of every asset
    segment it spans (an arc's or ellipse's normal turns monotonically in between, so along the
    whole facet). Greedy, longest facet first from each kept vertex. Straight sides and every
    edge's first vertex are kept, so straight-sided outlines come back unchanged."""
    outline, normals = spec.outline, spec.segment_normals
    n = len(outline)
    keep = []
    for edge in spec.edges:
        keep.append(edge.first)
        if edge.straight:
            continue
        end = edge.last if edge.last > edge.first else edge.last + n  # wraps past vertex 0
        keep.extend(
            v % n for v in thin_by_normal(outline, normals, edge.first, end, max_normal_error)[1:-1]
        )
    keep = sorted(set(keep))
    return outline[keep]


def is_convex(vertices: np.ndarray, eps: float = 1e-12) -> bool:
    """Whether a counter-clockwise polygon (V, 2) turns left (or straight) at every vertex."""
    return bool(np.all(_turns(vertices) >= -eps))


def convex_decomposition(
    outline: np.ndarray, max_vertices: int = MAX_PIECE_VERTICES
) -> list[np.ndarray]:
    """Convex pieces covering the outline exactly, each with at most `max_vertices` corners.

    A constrained Delaunay triangulation (shapely), then Hertel–Mehlhorn merging: remove a shared
    diagonal whenever the union stays convex and small enough, longest diagonals first (fewer,
    rounder pieces). At most four times the minimum number of convex pieces.
    outline: (V, 2) m counter-clockwise. Returns a list of (Vi, 2) m counter-clockwise polygons.
    """
    outline = np.asarray(outline, dtype=float)
    if is_convex(outline):
        return _split_convex(outline[_convex_vertices(outline)], max_vertices)
    triangles = shapely.constrained_delaunay_triangles(Polygon(outline))
    index = {_key(p): i for i, p in enumerate(outline)}
    pieces: list[list[int]] = []
    for tri in shapely.get_parts(triangles):
        ids = [index[_key(p)] for p in np.asarray(tri.exterior.coords)[:-1]]
        if geometry.signed_area(outline[ids]) < 0:
            ids = ids[::-1]
        pieces.append(ids)

    def diagonals(pieces):
        owner = {}
        for k, ring in enumerate(pieces):
            for a, b in zip(ring, ring[1:] + ring[:1], strict=True):
                owner[(a, b)] = k
        found = []
        for (a, b), k in owner.items():
            other = owner.get((b, a))
            if other is not None and k < other:
                found.append((np.linalg.norm(outline[a] - outline[b]), a, b, k, other))
        return sorted(found, reverse=True)

    merged = True
    while merged:
        merged = False
        for _, a, b, k, other in diagonals(pieces):
            ring = _join(pieces[k], pieces[other], a, b)
            if is_convex(outline[ring]) and len(_convex_vertices(outline[ring])) <= max_vertices:
                pieces[k] = ring
                del pieces[other]
                merged = True
                break
    return [outline[_drop_straight(outline, ring)] for ring in pieces]


def _split_convex(polygon: np.ndarray, max_vertices: int) -> list[np.ndarray]:
    """Halves a convex polygon along the chord between opposite vertices until every piece has
    at most `max_vertices` corners (balanced pieces, where triangulation merging makes slivers)."""
    if len(polygon) <= max_vertices:
        return [polygon]
    half = len(polygon) // 2
    return _split_convex(polygon[: half + 1], max_vertices) + _split_convex(
        np.concatenate([polygon[half:], polygon[:1]]), max_vertices
    )


def support_pads(
    outline: np.ndarray, n: int, min_cell_fraction: float, rim_inset: float = 0.0
) -> np.ndarray:
    """(P, 2) m: centres of an n x n grid of support pads over the outline's bounding box, each at
    the centroid of its cell clipped to the outline (cells covering less than `min_cell_fraction`
    of a cell are dropped: slivers would put a pad on the very edge), then rim pads at the
    vertices of the outline's convex hull (simplified to RIM_TOLERANCE; on a curved hull RIM_PADS
    evenly spaced points), moved `rim_inset` towards the centroid, or where that leaves the
    outline, to the nearest point `rim_inset` inside it.

    The rim pads make the pads' support polygon the object's own: with cell-centred pads alone it
    is half a cell smaller, and a CoM in that margin (drawn uniformly in the hull, say) tips the
    object over, which the outcome then flags as broken.
    """
    polygon = Polygon(outline)
    x0, y0, x1, y1 = polygon.bounds
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    cell_area = (xs[1] - xs[0]) * (ys[1] - ys[0])
    pads = []
    for i in range(n):
        for j in range(n):
            piece = polygon.intersection(shapely.box(xs[i], ys[j], xs[i + 1], ys[j + 1]))
            if piece.area < min_cell_fraction * cell_area:
                continue
            centre = piece.centroid
            if not polygon.contains(centre):
                centre = piece.representative_point()
            pads.append(centre.coords[0])
    if not pads:
        pads.append(polygon.representative_point().coords[0])
    hull = polygon.convex_hull.simplify(RIM_TOLERANCE)
    rim = np.asarray(hull.exterior.coords)[:-1]
    if len(rim) > RIM_PADS:  # a curved hull: evenly spaced along the unsimplified one
        ring = polygon.convex_hull.exterior
        rim = np.array(
            [ring.interpolate(t, normalized=True).coords[0] for t in np.arange(RIM_PADS) / RIM_PADS]
        )
    centroid = np.asarray(polygon.centroid.coords[0])
    towards = centroid - rim
    rim = rim + rim_inset * towards / np.linalg.norm(towards, axis=1, keepdims=True)
    pads = np.concatenate([np.asarray(pads), rim])
    if rim_inset > 0:
        # A hull vertex moved towards the centroid can land outside the outline where a concave
        # neighbour edge runs close to that line (five pads on L, T, crescent, up to 1 mm out):
        # those move to the nearest point of the outline inset by rim_inset, so a sphere pad's
        # ground contact (under its centre) is on the object. Only those: the others keep the
        # places the studies were run with.
        inner = polygon.buffer(-rim_inset)
        for k, p in enumerate(pads):
            if not polygon.contains(Point(p)):
                pads[k] = shapely.ops.nearest_points(inner, Point(p))[0].coords[0]
    return pads


def _turns(vertices: np.ndarray) -> np.ndarray:
    """(V,) m^2, the cross product of the edges into and out of each vertex (> 0: a left turn)."""
    return geometry.cross(
        vertices - np.roll(vertices, 1, axis=0), np.roll(vertices, -1, axis=0) - vertices
    )


def _convex_vertices(vertices: np.ndarray) -> np.ndarray:
    """Indices of the vertices where a counter-clockwise polygon turns left (straight runs
    and reflex vertices dropped): the vertices of a convex piece."""
    scale = np.max(np.abs(vertices)) ** 2
    return np.flatnonzero(_turns(vertices) > 1e-12 * scale)


def _drop_straight(outline: np.ndarray, ring: list[int]) -> list[int]:
    keep = _convex_vertices(outline[ring])
    return [ring[i] for i in keep]


def _join(ring_a: list[int], ring_b: list[int], a: int, b: int) -> list[int]:
    """Merges two rings sharing the edge a→b (in ring_a) / b→a (in ring_b)."""
    ia = ring_a.index(b)
    rot_a = ring_a[ia:] + ring_a[:ia]  # starts at b, ends at a
    ib = ring_b.index(a)
    rot_b = ring_b[ib:] + ring_b[:ib]  # starts at a, ends at b
    return rot_a + rot_b[1:-1]


def _key(p) -> tuple[int, int]:
    return (round(p[0] / _SAME_POINT_M), round(p[1] / _SAME_POINT_M))


# ---------------------------------------------------------------------------------------------
# MJCF


def build_scene(spec: ObjectSpec, config: SceneConfig | None = None) -> Scene:
    """Generates and compiles the MJCF scene for `spec`.

    The template inertial uses the shell's mass and inertia with the CoM moved 1 mm off the
    centroid and the inertia axes turned slightly: a CoM of exactly zero with diagonal inertia
    makes MuJoCo treat the body as "simple" and drop the translation-rotation coupling when the
    CoM is later edited per trial (probe notes, pitfall 1).
    """
    config = config or SceneConfig()
    outline = physics_outline(spec, config.max_normal_error)
    pieces = convex_decomposition(outline)
    # `corners` (and `uniform`, whose MuJoCo scene stands on the prisms too): the ground touches
    # prisms of the outline within GROUND_TOLERANCE, not the finger's fine pieces (the
    # ellipse's 32 broke 6 of 12 pushes, over 2 mm into the ground).
    ground_pieces = (
        convex_decomposition(ground_outline(outline)) if config.pressure != "pads" else []
    )
    pads = (
        support_pads(outline, config.pads_n, config.pad_min_cell_fraction, config.pad_radius)
        if config.pressure == "pads"
        else np.zeros((0, 2))
    )
    shell = spec.shell_properties()
    com_template = shell.com + np.array([1e-3, 0.5e-3, 0.0])
    inertia = shell.inertia + np.array([[0, 1e-7, 0], [1e-7, 0, 0], [0, 0, 0]])
    n_fingers = 1 if config.pusher == "finger" else 2
    ground = _ground_geom_names(config, len(ground_pieces), len(pads))
    xml = _mjcf(
        spec,
        config,
        slider=_slider_xml(spec, config, pieces, pads, com_template, shell.mass, inertia)
        + _ground_pieces_xml(len(ground_pieces)),
        fingers=_finger_geoms_xml(spec, config, n_fingers),
        pairs=_pairs_xml(config, n_fingers, len(pieces), ground),
        meshes=_meshes_xml(spec, pieces) + _meshes_xml(spec, ground_pieces, "ground_piece"),
        sensors=_load_sensors_xml(config, n_fingers, len(pieces), len(ground)),
    )
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as err:  # a bug here, not a user error: keep the MJCF in the message
        raise RuntimeError(f"generated MJCF for {spec.name} did not compile: {err}") from err
    scene = _scene(spec, config, xml, model, outline, pieces, pads, com_template, n_fingers, ground)
    return dataclasses.replace(scene, rest_height=_rest_height(scene))


def _rest_height(scene: Scene, seconds: float = 0.4) -> float:
    """m, the slider's height once it has sunk into the ground under its load (the pusher far
    away): pushes start there, so the ground_load_factor-fold load does not drop it into the
    ground at the first step. The sink is an acceleration balance, so it barely depends on the
    trial's mass (under 1 um between the shell alone and the heaviest lead blocks)."""
    model, data = scene.model, mujoco.MjData(scene.model)
    far = np.array([10.0, 10.0])
    data.qpos[scene.pusher_qpos] = far
    data.ctrl[:] = np.concatenate([far, np.zeros(model.nu - 2)])
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return float(data.qpos[scene.slider_qpos + 2])


def _ground_geom_names(config: SceneConfig, n_ground_pieces: int, n_pads: int) -> list[str]:
    """The slider's geoms that touch the ground: the pads, or the ground prisms."""
    if config.pressure == "pads":
        return [f"pad{k}" for k in range(n_pads)]
    return [f"ground_piece{k}" for k in range(n_ground_pieces)]


def ground_outline(outline: np.ndarray) -> np.ndarray:
    """(V', 2) m: the outline within GROUND_TOLERANCE (Douglas-Peucker, topology kept), for the
    `corners` model's ground prisms, where no normal matters."""
    ring = shapely.simplify(Polygon(outline), GROUND_TOLERANCE, preserve_topology=True).exterior
    return geometry.counter_clockwise(np.asarray(ring.coords)[:-1])


def _ground_pieces_xml(n: int) -> str:
    """The `corners` model's ground prisms (paired with the ground alone)."""
    return "".join(
        f'\n      <geom name="ground_piece{k}" type="mesh" mesh="ground_piece{k}" contype="0" '
        f'conaffinity="0" rgba="0.3 0.5 0.8 0.2"/>'
        for k in range(n)
    )


def _meshes_xml(spec: ObjectSpec, pieces: list[np.ndarray], prefix: str = "piece") -> str:
    """One prism mesh per convex piece (the <asset> body)."""
    return "".join(
        f'\n    <mesh name="{prefix}{k}" vertex="{_prism_vertices(p, spec.thickness)}"/>'
        for k, p in enumerate(pieces)
    )


def _slider_xml(spec, config, pieces, pads, com_template, mass, inertia) -> str:
    """The slider's inertial, its prism geoms and its pads (inside <body name="slider">)."""
    fullinertia = " ".join(
        _f(v)
        for v in (
            inertia[0, 0],
            inertia[1, 1],
            inertia[2, 2],
            inertia[0, 1],
            inertia[0, 2],
            inertia[1, 2],
        )
    )
    piece_geoms = "\n".join(
        f'      <geom name="piece{k}" type="mesh" mesh="piece{k}" contype="0" conaffinity="0" '
        f'rgba="0.3 0.5 0.8 1"/>'
        for k in range(len(pieces))
    )
    pad_geoms = "\n".join(
        f'      <geom name="pad{k}" type="sphere" size="{_f(config.pad_radius)}" '
        f'pos="{_f(x)} {_f(y)} {_f(config.pad_radius)}" contype="0" conaffinity="0" '
        f'rgba="0.2 0.2 0.2 1"/>'
        for k, (x, y) in enumerate(pads)
    )
    return f"""      <inertial pos="{_f(com_template[0])} {_f(com_template[1])} {_f(com_template[2])}"
                mass="{_f(mass)}" fullinertia="{fullinertia}"/>
{piece_geoms}
{pad_geoms}"""


def _finger_geoms_xml(spec: ObjectSpec, config: SceneConfig, n_fingers: int) -> str:
    """The pusher's finger geoms (physics places them per trial: pusher qpos, and geom_pos for
    the jaw's fingers)."""
    r, h = config.finger_radius, spec.thickness
    if config.finger_shape == "capsule":
        finger = f'type="capsule" size="{_f(r)} {_f(h / 2)}"'
    else:
        finger = f'type="sphere" size="{_f(r)}"'
    geoms = [
        f'      <geom name="finger{k}" {finger} pos="{_f(k * 0.05)} 0 0" contype="0" '
        f'conaffinity="0" rgba="0.8 0.2 0.2 1"/>'
        for k in range(n_fingers)
    ]
    if not config.tip_mass:
        return "\n".join(geoms)
    m, travel = config.tip_mass, min(_TIP_TRAVEL, h / 4)
    inertia = _f(0.4 * m * r * r)  # a solid sphere's; the tip only slides
    return "\n".join(
        f'      <body name="tip{k}" gravcomp="1">\n'
        f'        <joint name="tip{k}" type="slide" axis="0 0 1" limited="true" '
        f'range="{_f(-travel)} {_f(travel)}" stiffness="{_f(_TIP_SPRING)}"/>\n'
        f'        <inertial pos="0 0 0" mass="{_f(m)}" diaginertia="{inertia} {inertia} {inertia}"/>\n'
        f"  {geom}\n"
        f"      </body>"
        for k, geom in enumerate(geoms)
    )


# The floating tip's travel either way (m, at most a quarter of the object's height) and its
# centring spring (N/m: 3 mN at the stop, against push forces of 0.1-1 N).
_TIP_TRAVEL = 3e-3
_TIP_SPRING = 1.0


def _pairs_xml(config: SceneConfig, n_fingers: int, n_pieces: int, ground: list[str]) -> str:
    """Every contact as an explicit <pair>: each finger with each prism, the ground with each
    ground geom (frictions are set per trial through pair_friction)."""
    solver = config.solver
    solref = f"{_f(solver.contact_timeconst)} 1"
    ground_solref = f"{_f(solver.ground_timeconst)} {_f(solver.ground_dampratio)}"
    finger_pairs = "\n".join(
        f'    <pair name="push{f}_{k}" geom1="finger{f}" geom2="piece{k}" condim="3" '
        f'friction="0.4 0.4 0.005 0.0001 0.0001" solref="{solref}"/>'
        for f in range(n_fingers)
        for k in range(n_pieces)
    )
    ground_pairs = "\n".join(
        f'    <pair name="ground_{g}" geom1="ground" geom2="{g}" condim="3" '
        f'friction="0.4 0.4 0.005 0.0001 0.0001" solref="{ground_solref}"/>'
        for g in ground
    )
    return f"{finger_pairs}\n{ground_pairs}"


# Contacts one pair can make at once: a sphere pad on the plane makes one, a capsule along a
# prism's face two (its ends), a prism on the plane up to four; the sensors keep this many slots
# per pair (a slot left over reads zero).
_CONTACTS_PER_PAIR = {"pad": 1, "piece": 4, "finger": 4}


def _load_sensors_xml(config: SceneConfig, n_fingers: int, n_pieces: int, n_ground: int) -> str:
    """Contact sensors for the loads that ground_contact_frac and finger_contact_frac count: the
    force of every slider-ground contact, and of every finger-slider contact per finger."""
    per_ground = _CONTACTS_PER_PAIR["pad" if config.pressure == "pads" else "piece"]
    lines = [
        f'    <contact name="ground_load" geom1="ground" body2="slider" '
        f'num="{per_ground * n_ground}" data="force"/>'
    ]
    lines += [
        f'    <contact name="finger_load{f}" geom1="finger{f}" body2="slider" '
        f'num="{_CONTACTS_PER_PAIR["finger"] * n_pieces}" data="force"/>'
        for f in range(n_fingers)
    ]
    return "\n".join(lines)


def _mjcf(spec: ObjectSpec, config: SceneConfig, *, slider, fingers, pairs, meshes, sensors) -> str:
    """The MJCF document around the generated parts."""
    solver = config.solver
    kp, kv = solver.drive_kp, solver.drive_kv
    return f"""<mujoco model="evtjax-{spec.name}-{config.pusher}-{config.pressure}">
  <compiler angle="radian" boundmass="0" boundinertia="0"/>
  <option timestep="{_f(solver.timestep)}" integrator="{solver.integrator}" cone="{solver.cone}"
          impratio="{_f(solver.impratio)}" solver="Newton" iterations="{solver.iterations}"
          ls_iterations="{solver.ls_iterations}" tolerance="{_f(solver.tolerance)}"
          gravity="0 0 -9.81"/>
  <asset>
{meshes}
  </asset>
  <worldbody>
    <geom name="ground" type="plane" size="0 0 1" contype="0" conaffinity="0"/>
    <body name="slider" pos="0 0 0" gravcomp="{_f(1.0 - solver.ground_load_factor)}">
      <freejoint name="slider"/>
{slider}
    </body>
    <body name="pusher" pos="0 0 {_f(spec.thickness / 2)}">
      <inertial pos="0 0 0" mass="{_f(solver.pusher_mass)}" diaginertia="1 1 1"/>
      <joint name="pusher_x" type="slide" axis="1 0 0"/>
      <joint name="pusher_y" type="slide" axis="0 1 0"/>
{fingers}
    </body>
  </worldbody>
  <contact>
{pairs}
  </contact>
  <sensor>
{sensors}
  </sensor>
  <actuator>
    <position name="drive_x" joint="pusher_x" kp="{_f(kp)}" ctrllimited="false"/>
    <position name="drive_y" joint="pusher_y" kp="{_f(kp)}" ctrllimited="false"/>
    <velocity name="damp_x" joint="pusher_x" kv="{_f(kv)}" ctrllimited="false"/>
    <velocity name="damp_y" joint="pusher_y" kv="{_f(kv)}" ctrllimited="false"/>
  </actuator>
</mujoco>
"""


def without_load_sensors(scene: Scene) -> mujoco.MjModel:
    """The scene's model compiled without its load sensors, for MJX: its JAX backend refuses
    contact sensors that match a body, and MJX reads the loads from efc_force instead (the
    sensors come last in the model, so every other id and address is the same)."""
    start, end = scene.xml.index("  <sensor>"), scene.xml.index("  </sensor>\n")
    return mujoco.MjModel.from_xml_string(
        scene.xml[:start] + scene.xml[end + len("  </sensor>\n") :]
    )


def _scene(spec, config, xml, model, outline, pieces, pads, com_template, n_fingers, ground):
    """The Scene of a compiled model: the MuJoCo ids of its bodies, joints, geoms and pairs."""

    def ids(kind, names):
        return np.array([mujoco.mj_name2id(model, kind, n) for n in names], dtype=int)

    def normal_slots(names):
        # data="force": three numbers per slot in the contact frame, the normal first.
        slots = []
        for name in names:
            k = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            adr, dim = int(model.sensor_adr[k]), int(model.sensor_dim[k])
            slots.append(np.arange(adr, adr + dim, 3))
        return np.concatenate(slots)

    slider_joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "slider")
    pusher_joints = ids(mujoco.mjtObj.mjOBJ_JOINT, ["pusher_x", "pusher_y"])
    return Scene(
        spec=spec,
        config=config,
        xml=xml,
        model=model,
        outline=outline,
        pieces=tuple(pieces),
        pads=pads,
        com_template=com_template,
        slider_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "slider"),
        slider_qpos=int(model.jnt_qposadr[slider_joint]),
        slider_qvel=int(model.jnt_dofadr[slider_joint]),
        pusher_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pusher"),
        pusher_qpos=model.jnt_qposadr[pusher_joints].astype(int),
        pusher_qvel=model.jnt_dofadr[pusher_joints].astype(int),
        finger_geoms=ids(mujoco.mjtObj.mjOBJ_GEOM, [f"finger{k}" for k in range(n_fingers)]),
        finger_pairs=ids(
            mujoco.mjtObj.mjOBJ_PAIR,
            [f"push{f}_{k}" for f in range(n_fingers) for k in range(len(pieces))],
        ),
        ground_pairs=ids(mujoco.mjtObj.mjOBJ_PAIR, [f"ground_{g}" for g in ground]),
        ground_load_slots=normal_slots(["ground_load"]),
        finger_load_slots=normal_slots([f"finger_load{k}" for k in range(n_fingers)]),
    )


def _prism_vertices(polygon: np.ndarray, height: float) -> str:
    bottom = np.column_stack([polygon, np.zeros(len(polygon))])
    top = np.column_stack([polygon, np.full(len(polygon), height)])
    return " ".join(_f(v) for v in np.concatenate([bottom, top]).ravel())


def _f(value: float) -> str:
    return f"{float(value):.9g}"
