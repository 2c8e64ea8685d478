"""Algorithm 1 rounds per second (scoring 64 candidates + one update per trial), raster vs shapely.

Both sides do the same round for every trial: split the region by each candidate's band (+C_n)
into left / inside / right areas, score Eq. 2 + Eq. 4 with the region's minor axis, take the best
candidate, and update the region for a sense of rotation. The raster side is
evtjax.estimate.algorithm1's jitted choose/update on B bit-packed regions; the reference does it
with shapely 2's vectorised functions on polygons, over all trials and candidates at once (the
fastest shapely way).
Physics is excluded.
"""

from __future__ import annotations

import math
import time


def add_arguments(parser) -> None:
    from evtjax.commands.flags import count

    # Bounds keep B x M cuts (and shapely's polygons for them) within a few GB.
    parser.add_argument(
        "--trials",
        type=count("trials", 1, 8192),
        default=1024,
        help="trials per round (batch), 1-8192",
    )
    parser.add_argument(
        "--candidates", type=count("candidates", 1, 512), default=64, help="1-512 (default 64)"
    )
    parser.add_argument("--object", default="rectangle")
    parser.add_argument(
        "--repeats", type=count("repeats", 1, 1000), default=5, help="1-1000 (default 5)"
    )


def _raster_round(spec, batch: int, m: int, repeats: int):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from evtjax import region
    from evtjax.estimate.algorithm1 import apply_updates, choose_pushes, initial_regions
    from evtjax.estimate.contacts import outline_contacts

    grid = region.make_grid([spec.hull])[0]
    contacts = outline_contacts(spec, m, delta=math.radians(2.0))
    contacts = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), contacts)
    regions = initial_regions(grid, spec, batch)
    weights = jnp.asarray([0.5, 0.5])
    sense = jnp.asarray(np.where(np.arange(batch) % 2 == 0, 1, -1), jnp.int32)
    active = jnp.ones(batch, bool)
    d_e, theta_e = 2e-3, math.radians(3.0)

    def one_round(regions):
        best, _, _ = choose_pushes(grid, regions, contacts, "band", d_e, theta_e, weights)
        return apply_updates(grid, regions, contacts, best, sense, active, "band", d_e, theta_e)[0]

    start = time.perf_counter()
    jax.block_until_ready(one_round(regions))
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(one_round(regions))
        times.append(time.perf_counter() - start)
    return batch / min(times), compile_s, out


def _shapely_round(spec, batch: int, m: int, repeats: int):
    """The same round on shapely polygons: one vectorised call per stage for all B x M cuts."""
    import jax
    import numpy as np
    import shapely

    from evtjax import voting
    from evtjax.estimate.contacts import outline_contacts
    from evtjax.objects import polygon_area_moments

    contacts = outline_contacts(spec, m, delta=math.radians(2.0))
    bands = jax.vmap(voting.normal_band, in_axes=(0, 0, 0, None, None))(
        contacts.p, contacts.n, contacts.delta, 2e-3, math.radians(3.0)
    )
    far = 1.0
    lines = {
        sense: [(np.asarray(line.point), np.asarray(line.direction)) for line in pair]
        for sense in (1.0, -1.0)
        for pair in [jax.vmap(voting.rule_lines, in_axes=(0, None))(bands, sense)]
    }

    def half_plane(p, d, side):
        normal = side * np.stack([-d[:, 1], d[:, 0]], axis=1)  # towards the kept side
        corners = np.stack(
            [p - far * d, p + far * d, p + far * d + far * normal, p - far * d + far * normal], 1
        )
        return shapely.polygons(corners)

    hull = shapely.Polygon(spec.hull)
    regions = np.array([hull] * batch, dtype=object)
    directions = np.asarray(contacts.n)
    sense = np.where(np.arange(batch) % 2 == 0, 1, -1)

    def one_round(regions):
        # The cuts are rebuilt each round, as the raster side rebuilds its bands: what each
        # sense keeps is the union of its two half-planes (voting.rule_lines).
        ccw, cw = (
            shapely.union(*(half_plane(p, d, sense) for p, d in lines[sense]))
            for sense in (1.0, -1.0)
        )
        tiled = np.repeat(regions, m)
        total = shapely.area(tiled).reshape(batch, m)
        a_l = total - shapely.area(shapely.intersection(tiled, np.tile(cw, batch))).reshape(
            batch, m
        )
        a_r = total - shapely.area(shapely.intersection(tiled, np.tile(ccw, batch))).reshape(
            batch, m
        )
        a_b = total - a_l - a_r
        split = 2 * a_l * a_r / np.maximum(a_l**2 + a_r**2 + a_b**2, 1e-30)
        minor = np.empty((batch, 2))
        for i, poly in enumerate(regions):  # second moments: shapely has none; shoelace per region
            mom = polygon_area_moments(np.asarray(poly.exterior.coords)[:-1])
            cov = np.array([[mom.xx, mom.xy], [mom.xy, mom.yy]])
            minor[i] = np.linalg.eigh(cov)[1][:, 0]
        s_dir = np.abs(minor @ directions.T)
        best = np.argmax(0.5 * split + 0.5 * s_dir, axis=1)
        return shapely.intersection(regions, np.where(sense == 1, ccw[best], cw[best]))

    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = one_round(regions)
        times.append(time.perf_counter() - start)
    return batch / min(times), out


def run(args) -> None:
    import json

    import jax
    import numpy as np

    from evtjax import region
    from evtjax.objects import get_object

    spec = get_object(args.object)
    raster, compile_s, raster_out = _raster_round(spec, args.trials, args.candidates, args.repeats)
    reference, shapely_out = _shapely_round(
        spec, args.trials, args.candidates, max(1, args.repeats // 2)
    )
    # Same round, same answer: the raster areas cover the exact ones.
    grid = region.make_grid([spec.hull])[0]
    raster_area = np.asarray(jax.vmap(region.area, in_axes=(None, 0))(grid, raster_out))
    exact_area = np.array([g.area for g in shapely_out])
    result = {
        "trials": args.trials,
        "candidates": args.candidates,
        "object": args.object,
        "raster_rounds_per_s": raster,
        "shapely_rounds_per_s": reference,
        "ratio": raster / reference,
        "raster_compile_s": compile_s,
        "raster_over_exact_area_median": float(
            np.median(raster_area / np.maximum(exact_area, 1e-30))
        ),
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(
        f"Algorithm 1 round ({args.candidates} candidates scored + 1 update) for {args.trials} trials, "
        f"{args.object}, 256 x 256 raster"
    )
    print(f"  raster (jit)          : {raster:10.1f} trial-rounds/s   (compile {compile_s:.1f} s)")
    print(f"  shapely 2 vectorised  : {reference:10.1f} trial-rounds/s")
    print(f"  ratio                 : {raster / reference:10.1f}x")
    print(
        f"  raster / exact area after the round (median): {result['raster_over_exact_area_median']:.4f}"
    )
