"""Half-plane updates per second of the raster CoM region against shapely 2's vectorised clip.

An update intersects one region with one half-plane (a point and a direction): the raster path
is `region.intersect(A, region.half_plane(...))`, jitted and vmapped over a batch of regions at
N x N cells (default 256), timed after compilation with `block_until_ready` on every call. The
reference is `shapely.intersection` on numpy arrays of the same regions as exact polygons and of
the half-planes as prebuilt quadrilaterals (their construction is not timed), on the largest
batch; no Python loop over regions. Its repeats are interleaved with the raster's at that batch,
so a change in the machine's load hits both. Both start from the object's hull (default
rectangle: the fewest vertices, shapely's fastest case) cut by the same random half-planes.
"""

from __future__ import annotations

import time

BATCHES = (1, 64, 1024)


def add_arguments(parser) -> None:
    from evtjax.commands.flags import count, number, seed

    parser.add_argument("--object", default="rectangle", help="object whose hull is the region")
    # 1024 regions of 1024 x 1024 bits are 128 MB per copy; larger grids would not fit.
    parser.add_argument(
        "--n", type=count("cells per side", 8, 1024), default=256, help="8-1024 (default 256)"
    )
    parser.add_argument(
        "--repeats", type=count("repeats", 1, 1000), default=15, help="1-1000 (default 15)"
    )
    parser.add_argument("--seed", type=seed, default=0, help="seed of the random cuts (default 0)")
    parser.add_argument(
        "--min-repeat-s",
        type=number("a time per repeat", 0.0, 60.0, unit="s", lo_open=True),
        default=0.2,
        help="least time per repeat, (0, 60] (default 0.2 s)",
    )


def _best_seconds(calls: dict, repeats: int, min_repeat_s: float) -> dict:
    """Seconds per call of each callable in its fastest repeat, the repeats interleaved (A, B,
    A, B, ...) so that a change in the machine's load hits all of them alike; each repeat loops
    its call until about min_repeat_s has passed. The fastest repeat, not the median: on a
    shared machine the slow ones measure the other jobs."""
    loops = {}
    for name, call in calls.items():
        call()  # compile, allocate
        start = time.perf_counter()
        call()
        loops[name] = max(1, int(min_repeat_s / max(time.perf_counter() - start, 1e-7)))
    samples = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            start = time.perf_counter()
            for _ in range(loops[name]):
                call()
            samples[name].append((time.perf_counter() - start) / loops[name])
    return {name: min(times) for name, times in samples.items()}


def run(args) -> None:
    import jax
    import jax.numpy as jnp

    from evtjax import region
    from evtjax.commands.flags import print_json
    from evtjax.errors import input_error
    from evtjax.objects import get_object

    if args.repeats < 1:
        raise input_error("evtjax bench region", "--repeats", "a positive integer", args.repeats)
    spec = get_object(args.object)
    (grid,) = region.make_grid([spec.hull], n=args.n)
    hull = spec.hull
    start_region = region.from_convex_polygon(grid, jnp.asarray(hull))
    largest = max(BATCHES)
    points, directions = _random_cuts(hull, args.seed, largest)
    raster_rates, fused_rates, shapely_rate = _measure(
        grid, start_region, points, directions, _shapely_inputs(spec, points, directions), args
    )
    ratio = raster_rates[str(largest)] / shapely_rate

    if args.json:
        print_json(
            {
                "raster_updates_per_s": raster_rates,
                "shapely_updates_per_s": shapely_rate,
                "ratio_at_1024": ratio,
            }
        )
        return
    print(
        f"half-plane updates per second, {args.object} hull ({len(hull)} vertices), "
        f"{args.n} x {args.n} cells, {jax.devices()[0].platform}"
    )
    print(f"{'batch':>6}{'raster':>14}{'fused area':>14}{'shapely':>14}")
    for batch in BATCHES:
        key = str(batch)
        ref = f"{shapely_rate:>14,.0f}" if batch == largest else f"{'':>14}"
        print(f"{batch:>6}{raster_rates[key]:>14,.0f}{fused_rates[key]:>14,.0f}{ref}")
    print(f"raster / shapely at batch {largest}: {ratio:.1f}x (goal 10x)")
    print("fused area: area_in_half_plane, the push-score path (no region written)")


def _random_cuts(hull, seed: int, n: int):
    """n cuts through the hull's bounding box: base points (n, 2) uniform in its middle 60 %,
    directions (n, 2) uniform in [0, 2 pi) (side +1)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    lo, hi = hull.min(axis=0), hull.max(axis=0)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    points = mid + 0.6 * half * rng.uniform(-1.0, 1.0, (n, 2))
    angles = rng.uniform(0.0, 2 * np.pi, n)
    return points, np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _shapely_inputs(spec, points, directions):
    """The exact reference's inputs: the hull as one polygon per cut, and the same left
    half-planes as quadrilaterals reaching far beyond the object."""
    import numpy as np
    import shapely

    far = 10.0 * spec.size
    normals = np.stack([-directions[:, 1], directions[:, 0]], axis=1)
    quads = np.stack(
        [
            points - far * directions,
            points + far * directions,
            points + far * directions + far * normals,
            points - far * directions + far * normals,
        ],
        axis=1,
    )
    half_planes = shapely.polygons(quads)
    polygons = shapely.polygons(np.broadcast_to(spec.hull, (len(points), *spec.hull.shape)))
    return polygons, half_planes


def _measure(grid, start_region, points, directions, reference, args):
    """Updates per second of the raster cut and of the fused area at each batch size, and of
    shapely's intersection at the largest (its repeats interleaved with the raster's there)."""
    import jax
    import jax.numpy as jnp
    import shapely

    from evtjax import region

    def cut(r, p, d):
        return region.intersect(r, region.half_plane(grid, p, d, 1.0))

    def cut_area(r, p, d):
        return region.area_in_half_plane(grid, r, p, d, 1.0)

    polygons, half_planes = reference
    largest = max(BATCHES)
    update = jax.jit(jax.vmap(cut))
    fused = jax.jit(jax.vmap(cut_area))
    raster_rates, fused_rates = {}, {}
    shapely_rate = float("nan")
    for batch in BATCHES:
        regions = jax.tree.map(
            lambda b, batch=batch: jnp.broadcast_to(b, (batch, *b.shape)), start_region
        )
        p = jnp.asarray(points[:batch], jnp.float32)
        d = jnp.asarray(directions[:batch], jnp.float32)
        calls = {
            "raster": lambda r=regions, p=p, d=d: update(r, p, d).bits.block_until_ready(),
            "fused": lambda r=regions, p=p, d=d: fused(r, p, d).block_until_ready(),
        }
        if batch == largest:
            calls["shapely"] = lambda: shapely.intersection(polygons, half_planes)
        seconds = _best_seconds(calls, args.repeats, args.min_repeat_s)
        raster_rates[str(batch)] = batch / seconds["raster"]
        fused_rates[str(batch)] = batch / seconds["fused"]
        if batch == largest:
            shapely_rate = batch / seconds["shapely"]
    return raster_rates, fused_rates, shapely_rate
