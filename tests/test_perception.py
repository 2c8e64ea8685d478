"""Perception: synthetic camera, contour, sharp-point removal, covariance normals and the Eq. 1
bounds, checked against the known outline (shapely, closed forms) and a brute-force search."""

from __future__ import annotations

import itertools
import math

import jax
import numpy as np
import pytest
import shapely

from evtjax import perception as P
from evtjax.errors import EvtjaxError
from evtjax.objects import PAPER_OBJECTS as OBJECTS
from evtjax.objects import load_library

# Noise levels of the synthetic segmentation, weakest first (px).
NOISE_LEVELS = {
    "none": P.SegmentationNoise(),
    "mild": P.SegmentationNoise(jitter_px=0.1, blur_px=0.7),
    "moderate": P.SegmentationNoise(jitter_px=0.2, blur_px=1.0),
}
CONTAINMENT_MIN = 0.99  # the bar for the true normal inside [n_r, n_l]
ANGLE_TOL_RAD = 1e-5  # float32 round-off of unit vectors
BRUTE_TOL_RAD = 1e-4  # the solver may not fall short of the best feasible box corner by more
CORNER_CLEAR_PX = 8  # no kept contour point within this many pixels of a sharp corner


@pytest.fixture(scope="module")
def library():
    return load_library()


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


SHARP_ANGLE_RAD = math.radians(30.0)  # the default sharp-point threshold


def _sharp_vertices(spec, angle=SHARP_ANGLE_RAD) -> np.ndarray:
    """(C, 2) m, outline vertices where the outline turns by more than `angle`."""
    a = spec.outline - np.roll(spec.outline, 1, axis=0)
    b = np.roll(spec.outline, -1, axis=0) - spec.outline
    turn = np.arctan2(_cross(a, b), np.sum(a * b, axis=1))
    return spec.outline[np.abs(turn) > angle]


def _random_camera(spec, rng, px_per_m=P.DEFAULT_PX_PER_M):
    # Pose: theta ~ U(0, 2 pi), sub-pixel offset ~ U(0, 1)^2 px.
    return P.Camera.fit(
        spec, px_per_m, theta=rng.uniform(0, 2 * math.pi), offset_px=tuple(rng.uniform(0, 1, 2))
    )


def _straight_truth(spec, p, margin):
    """For points p (M, 2) m: the inward normal of the nearest outline segment, and whether that
    segment is straight with the point's foot at least `margin` m from both of its ends."""
    a = spec.outline
    ab = np.roll(a, -1, axis=0) - a
    length = np.linalg.norm(ab, axis=1)
    ap = p[:, None, :] - a[None]
    s = np.clip(np.sum(ap * ab, axis=-1) / length**2, 0, 1)
    nearest = np.argmin(np.sum((ap - s[..., None] * ab) ** 2, axis=-1), axis=1)
    d = ab[nearest] / length[nearest, None]
    inward = np.stack([-d[:, 1], d[:, 0]], axis=1)  # left of travel on a CCW outline
    along = s[np.arange(len(p)), nearest] * length[nearest]
    away = (along > margin) & (length[nearest] - along > margin)
    return inward, spec.segment_straight[nearest] & away


def test_camera_round_trip_and_frames(library):
    spec = library["l-shape"]
    camera = P.Camera.fit(spec, theta=0.7, offset_px=(0.25, 0.6))
    q = camera.object_to_q(spec.outline)
    assert np.allclose(camera.q_to_object(q), spec.outline, atol=1e-12)
    # A rotation keeps counter-clockwise counter-clockwise; the image (y down) flips it.
    area_q = shapely.Polygon(q).area
    assert np.isclose(area_q, spec.area * camera.px_per_m**2, rtol=1e-9)
    uv = camera.object_to_image(spec.outline)
    assert not shapely.LinearRing(uv).is_ccw and shapely.LinearRing(q).is_ccw
    rows, cols = camera.shape
    assert uv[:, 0].min() > 0 and uv[:, 0].max() < cols - 1
    assert uv[:, 1].min() > 0 and uv[:, 1].max() < rows - 1


def test_mask_matches_outline_area(library):
    """The noise-free mask samples pixel centres exactly: its area matches the polygon's within
    the boundary pixels' share; the jittered mask moves the boundary by about jitter_px."""
    spec = library["crescent"]
    camera = P.Camera.fit(spec, theta=0.4, offset_px=(0.3, 0.8))
    area_px = spec.area * camera.px_per_m**2
    perimeter_px = spec.polygon.length * camera.px_per_m
    mask = P.render_mask(spec, camera)
    uv = camera.object_to_image(spec.outline)
    rows, cols = np.nonzero(mask)
    inside = shapely.contains_xy(shapely.Polygon(uv), cols.astype(float), rows.astype(float))
    assert inside.all()
    assert abs(mask.sum() - area_px) < 0.1 * perimeter_px
    noisy = P.render_mask(spec, camera, jax.random.key(3), P.SegmentationNoise(jitter_px=0.5))
    changed = np.sum(noisy != mask)
    assert 0.1 * perimeter_px < changed < 1.0 * perimeter_px
    with pytest.raises(EvtjaxError):
        P.render_mask(spec, camera, None, P.SegmentationNoise(jitter_px=0.5))


def test_true_normal_within_bounds_on_straight_edges(library):
    """Statistical: the ten OBJECTS, 3 noise levels (NOISE_LEVELS), 2 poses each (seed 20261213:
    theta ~ U(0, 2 pi), offset ~ U(0, 1)^2 px), 64 evenly spaced contacts per image at 2 px/mm;
    contacts whose nearest outline segment is straight and at least k px from its ends (N about
    2450 of the 3840). The true (inward) normal of that segment must lie in [n_r, n_l] for at
    least 99% of them (measured: 2443 of 2446)."""
    rng = np.random.default_rng(20261213)
    key = jax.random.key(20261213)
    params = P.PerceptionParams()
    margin = params.k / P.DEFAULT_PX_PER_M
    hits, totals = {}, {}
    for level, noise in NOISE_LEVELS.items():
        for name in OBJECTS:
            spec = library[name]
            for _ in range(2):
                key, key_image = jax.random.split(key)
                camera = _random_camera(spec, rng)
                contacts = P.perceive(spec, camera, key_image, noise, params, m=64)
                valid = np.asarray(contacts.valid)
                p = np.asarray(contacts.p)[valid]
                truth, straight = _straight_truth(spec, p, margin)
                n_l = np.asarray(contacts.n_l)[valid][straight]
                n_r = np.asarray(contacts.n_r)[valid][straight]
                truth = truth[straight]
                inside = (
                    (_cross(n_r, truth) >= -ANGLE_TOL_RAD)
                    & (_cross(truth, n_l) >= -ANGLE_TOL_RAD)
                    & (np.sum(truth * (n_l + n_r), axis=1) > 0)
                )
                hits[level] = hits.get(level, 0) + int(inside.sum())
                totals[level] = totals.get(level, 0) + len(inside)
    for level in NOISE_LEVELS:
        print(
            f"containment on straight edges, noise {level}: {hits[level]}/{totals[level]} "
            f"= {hits[level] / totals[level]:.4f}"
        )
    rate = sum(hits.values()) / sum(totals.values())
    print(
        f"containment on straight edges, all: {sum(hits.values())}/{sum(totals.values())} "
        f"= {rate:.4f}"
    )
    assert sum(totals.values()) > 2000
    assert rate >= CONTAINMENT_MIN


def test_points_near_corners_are_removed(library):
    """Over the OBJECTS with sharp corners, 3 noise levels, 2 poses each (seed 7): no kept
    contour point within CORNER_CLEAR_PX px (4 mm at 2 px/mm) of an outline vertex that turns by
    more than 30 deg, while most of the contour is kept."""
    rng = np.random.default_rng(7)
    key = jax.random.key(7)
    params = P.PerceptionParams()
    checked = 0
    for name in OBJECTS:
        spec = library[name]
        corners = _sharp_vertices(spec)
        if len(corners) == 0:
            continue
        for noise in NOISE_LEVELS.values():
            for _ in range(2):
                key, key_image = jax.random.split(key)
                camera = _random_camera(spec, rng)
                mask = P.render_mask(spec, camera, key_image, noise)
                analysis = P.analyse_contour(P.extract_contour(mask), params)
                p = camera.q_to_object(analysis.q)
                gap = np.min(np.linalg.norm(p[:, None] - corners[None], axis=-1), axis=1)
                gap_px = gap * camera.px_per_m
                assert np.any(gap_px < CORNER_CLEAR_PX), name  # the contour does reach corners
                assert np.all(gap_px[analysis.keep] >= CORNER_CLEAR_PX), name
                assert analysis.keep.mean() > 0.5, name
                checked += 1
    assert checked >= 30


def _brute_force(w, n, sense, box):
    """Best left and right rotations (rad) over all 4^k box-corner assignments of a window that
    meet the convexity constraint exactly (None when none does); the normal from numpy's eigh."""
    k = len(w)
    corners = box * np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], float)
    v = w[None] + corners[np.array(list(itertools.product(range(4), repeat=k)))]
    psi = _eigh_rotation(v, n)
    bend = ((v[:, :-2] + v[:, 2:]) / 2 - v[:, 1:-1]) @ n
    ok = np.all(sense * bend >= -1e-9, axis=1)
    return (psi[ok].max(), psi[ok].min()) if ok.any() else None


def _eigh_rotation(v, n):
    """(B,) rad, signed angle from n to the smallest-eigenvalue eigenvector of each window
    v (B, k, 2), the eigenvector turned to n's side."""
    c = v - v.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("bki,bkj->bij", c, c))
    m = vectors[:, :, 0]
    m = m * np.where(m @ n < 0, -1.0, 1.0)[:, None]
    return np.arctan2(_cross(n, m), m @ n)


@pytest.mark.parametrize("k", [5, 7])
def test_eq1_no_worse_than_box_corners(library, k):
    """On 32 windows (4 objects, 8 each) the solver's left/right rotations reach at least the
    best of the 4^k box corners that keep the convexity constraint, and its own solution is
    inside the boxes, meets the constraint, and has the rotation it reports (numpy eigh)."""
    params = P.PerceptionParams(k=k)
    w_all, n_all, s_all = [], [], []
    for name in ("hexagon", "rectangle", "ellipse", "crescent"):
        spec = library[name]
        camera = P.Camera.fit(spec, theta=0.3, offset_px=(0.3, 0.7))
        analysis = P.analyse_contour(P.extract_contour(P.render_mask(spec, camera)), params)
        rows = np.flatnonzero(analysis.keep)[3::17][:8]
        w_all.append(P.windows(analysis.q, k)[rows])
        n_all.append(analysis.normal[rows])
        s_all.append(analysis.sense[rows])
    w, n, sense = np.concatenate(w_all), np.concatenate(n_all), np.concatenate(s_all)
    bounds = P.normal_bounds(w, n, sense, jax.random.key(11), params)
    assert np.all(bounds.feasible)
    for side, v, psi in (("l", bounds.v_l, bounds.psi_l), ("r", bounds.v_r, bounds.psi_r)):
        v = np.asarray(v, float)
        assert np.all(np.abs(v - w) <= params.box_px + 1e-6), side
        bend = np.einsum("bjd,bd->bj", (v[:, :-2] + v[:, 2:]) / 2 - v[:, 1:-1], n)
        assert np.all(sense[:, None] * bend >= -P.FEASIBLE_TOL_PX - 1e-6), side
        own = np.array([_eigh_rotation(v[i : i + 1], n[i])[0] for i in range(len(v))])
        assert np.allclose(own, np.asarray(psi), atol=1e-4), side
    shortfall = []
    for i in range(len(w)):
        best = _brute_force(w[i], n[i], sense[i], params.box_px)
        if best is not None:
            shortfall.append(max(best[0] - bounds.psi_l[i], bounds.psi_r[i] - best[1]))
    print(
        f"k={k}: {len(shortfall)} windows with feasible corners, worst shortfall "
        f"{math.degrees(max(shortfall)):.4f} deg"
    )
    assert len(shortfall) >= 16
    assert max(shortfall) <= BRUTE_TOL_RAD


def test_bounds_orientation_in_object_frame(library):
    """n_l is counter-clockwise of n and n_r clockwise, in O, by delta; and n_l is the normal of
    the perturbed pixels Eq. 1 found, mapped to O through the camera (so a left/right swap by
    the image's y-down axis would show)."""
    spec = library["hexagon"]
    params = P.PerceptionParams()
    key = jax.random.key(5)
    compiled = None
    for theta in (0.0, 1.1, 2.5):
        camera = P.Camera.fit(spec, theta=theta, offset_px=(0.4, 0.1))
        mask = P.render_mask(spec, camera)
        contacts = P.contacts_from_mask(mask, camera, spec, key, params, m=64)
        # New poses give new contour lengths and image sizes, never a new compile.
        cache = P._normal_bounds_chunk._cache_size()
        assert compiled is None or cache == compiled
        compiled = cache
        valid = np.asarray(contacts.valid)
        n, n_l, n_r = (np.asarray(x)[valid] for x in (contacts.n, contacts.n_l, contacts.n_r))
        delta = np.asarray(contacts.delta)[valid]
        assert np.all(_cross(n, n_l) > 0) and np.all(_cross(n_r, n) > 0)
        assert np.allclose(np.arctan2(_cross(n, n_l), np.sum(n * n_l, axis=1)), delta, atol=1e-5)
        assert np.allclose(np.arctan2(_cross(n_r, n), np.sum(n * n_r, axis=1)), delta, atol=1e-5)
        # Inward: towards the centroid of the convex hexagon.
        assert np.all(np.sum(n * -np.asarray(contacts.p)[valid], axis=1) > 0)

        analysis = P.analyse_contour(P.extract_contour(mask), params)
        rows, _ = P.evenly_spaced(analysis.q, analysis.keep, 64)
        bounds = P.normal_bounds(
            P.windows(analysis.q, params.k)[rows],
            analysis.normal[rows],
            analysis.sense[rows],
            key,
            params,
        )
        v_l = np.asarray(bounds.v_l, float)
        c = v_l - v_l.mean(axis=1, keepdims=True)
        _, vectors = np.linalg.eigh(np.einsum("bki,bkj->bij", c, c))
        m_q = vectors[:, :, 0]
        m_o = camera.q_direction_to_object(m_q)
        m_o = m_o * np.where(np.sum(m_o * np.asarray(contacts.n_l), axis=1) < 0, -1, 1)[:, None]
        assert np.allclose(m_o[valid], n_l, atol=1e-4)


def test_contact_points_lie_on_outline_with_edge_ids(library):
    """Every kept contour pixel (m None): contact points lie within a pixel of the true outline
    (shapely), on average within 0.3 px; their edge ids are the ids of the nearest outline edge
    (shapely distances)."""
    spec = library["stadium"]
    camera = P.Camera.fit(spec, theta=0.9, offset_px=(0.7, 0.2))
    contacts = P.perceive(spec, camera, jax.random.key(2))
    assert np.asarray(contacts.valid).mean() > 0.95
    p = np.asarray(contacts.p, float)
    distance_px = shapely.distance(spec.polygon.exterior, shapely.points(p)) * camera.px_per_m
    assert distance_px.max() < 1.0 and distance_px.mean() < 0.3
    ends = np.stack([spec.outline, np.roll(spec.outline, -1, axis=0)], axis=1)
    segments = shapely.linestrings(ends)
    nearest = np.argmin(shapely.distance(segments[None, :], shapely.points(p)[:, None]), axis=1)
    assert np.array_equal(np.asarray(contacts.edge_id), spec.segment_edge[nearest])
    assert len(set(np.asarray(contacts.edge_id).tolist())) == len(spec.edges)


def test_select_contacts_even_spacing(library):
    spec = library["ellipse"]
    camera = P.Camera.fit(spec, theta=0.2)
    key = jax.random.key(4)
    mask = P.render_mask(spec, camera)
    contacts = P.contacts_from_mask(mask, camera, spec, key, m=64)
    chosen = P.select_contacts(contacts, 16)
    assert chosen.p.shape == (16, 2) and bool(np.all(chosen.valid))
    p = np.asarray(chosen.p)
    gaps = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
    expected = spec.polygon.length / 16
    assert np.all(np.abs(gaps - expected) < 0.35 * expected)
    with pytest.raises(EvtjaxError):
        P.analyse_contour(np.zeros((10, 2)))


def test_report_delta_distribution(library):
    """Report (printed, not asserted): delta's median and 95th percentile per px/mm (1, 2, 4),
    per k (5, 7, 9) and per noise level, over the rectangle and the ellipse at one random pose
    each per px/mm and noise level (seed 99; the three k read the same image, so they differ by
    k alone), 64 contacts per image. Asserted: every delta is finite and within (0, 45) deg."""
    rng = np.random.default_rng(99)
    key = jax.random.key(99)
    ks = (5, 7, 9)
    print("\npx/mm  k  noise     delta median  p95 (deg)  valid")
    for px_per_mm in (1, 2, 4):
        deltas = {(k, level): [] for k in ks for level in NOISE_LEVELS}
        for level, noise in NOISE_LEVELS.items():
            for name in ("rectangle", "ellipse"):
                spec = library[name]
                key, key_noise, key_starts = jax.random.split(key, 3)
                camera = _random_camera(spec, rng, px_per_mm * 1e3)
                mask = P.render_mask(spec, camera, key_noise, noise)  # once for the three k
                for k in ks:
                    params = P.PerceptionParams(k=k)
                    contacts = P.contacts_from_mask(mask, camera, spec, key_starts, params, m=64)
                    valid = np.asarray(contacts.valid)
                    deltas[k, level].append(np.degrees(np.asarray(contacts.delta)[valid]))
        for k in ks:
            for level in NOISE_LEVELS:
                d = np.concatenate(deltas[k, level])
                assert np.all(np.isfinite(d)) and np.all(d > 0) and np.all(d < 45)
                print(
                    f"{px_per_mm:5d} {k:2d}  {level:9s} {np.median(d):8.2f} "
                    f"{np.percentile(d, 95):10.2f}  {len(d):5d}/128"
                )
