"""Cluster traversals for many analytic objects, against testing every object (a negative result).

    python benchmarks/cluster_search.py [--count 1000] [--size 256] [--cluster 16] [--packet 1024]

The closest hit of the primary rays of `many_spheres.py`'s scene, jitted, steady medians of 3:
the library's fold over every sphere (`_intersect._closest_item` without a BVH) against three
two-level searches over clusters of `--cluster` Morton-ordered spheres with one box each:
`walk` (each ray visits the clusters it enters, nearest remaining first, the cluster's spheres
gathered per ray), `packets` (packets of `--packet` consecutive rays, a `cond` per cluster any
ray of the packet enters) and `rounds` (per packet, the entered clusters nearest first, 8 at a
time, tested densely over the packet). Prints the times, the ratio to the fold, and how many
rays' hits differ from the fold's. docs/speed.md, "Many analytic objects", has the figures.
"""

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
from _timing import first_and_median

from raytrace_jax import _intersect
from raytrace_jax._math import safe_div
from raytrace_jax.geometry import Sphere
from raytrace_jax.geometry._bvh import _box_entry, _morton
from raytrace_jax.geometry._group import ball_bounds, nearest, stacked_placement

sys.path.insert(0, str(Path(__file__).resolve().parent))
from many_spheres import spheres  # noqa: E402

INF = float("inf")
TMIN = 1e-4
ROUND = 8  # clusters per round of `rounds`


def clusters(group, transforms, reach, size: int):
    """The spheres in Morton order, padded to whole clusters: the order (m * size,), the
    clusters' boxes (m, 3) twice, and the spheres' kernel data (m, size, ...)."""
    lo, hi = ball_bounds(transforms, reach)
    order = jnp.argsort(_morton(0.5 * (lo + hi))).astype(jnp.int32)
    m = -(-group.size // size)
    order = jnp.concatenate([order, jnp.repeat(order[-1:], m * size - group.size)])
    box_lo = jnp.min(lo[order].reshape(m, size, 3), 1)
    box_hi = jnp.max(hi[order].reshape(m, size, 3), 1)
    items = jax.tree.map(
        lambda x: x[order].reshape(m, size, *x.shape[1:]), (group.params, group.world_to_object)
    )
    return order, box_lo, box_hi, items


def sphere_t(group):
    """The nearest hit beyond TMIN of one ray on one sphere (object data, o, d)."""
    return lambda p, w, o, d: nearest(group.local(p, w, o, d)[0], TMIN)[0]


def nearest_of(t, ids, best, which):
    """Fold the candidates t (..., c) with item ids (..., c) into (best, which)."""
    j = jnp.argmin(t, -1)
    t = jnp.take_along_axis(t, j[..., None], -1)[..., 0]
    better = t < best
    return jnp.where(better, t, best), jnp.where(
        better, jnp.take_along_axis(ids, j[..., None], -1)[..., 0], which
    )


def walk(group, transforms, reach, o, d, size):
    order, box_lo, box_hi, items = clusters(group, transforms, reach, size)
    m = box_lo.shape[0]
    entry = _box_entry(box_lo[None], box_hi[None], o[:, None], safe_div(1.0, d, INF)[:, None])
    test = jax.vmap(jax.vmap(sphere_t(group), (0, 0, None, None)), (0, 0, 0, 0))
    columns, lanes = jnp.arange(m, dtype=jnp.int32), jnp.arange(size, dtype=jnp.int32)

    def step(state):
        best, which, entry = state
        c = jnp.argmin(entry, 1).astype(jnp.int32)
        live = jnp.min(entry, 1) < best
        entry = jnp.where(columns[None] == c[:, None], INF, entry)
        t = jnp.where(live[:, None], test(*jax.tree.map(lambda x: x[c], items), o, d), INF)
        return (*nearest_of(t, c[:, None] * size + lanes, best, which), entry)

    state = (jnp.full(o.shape[0], INF), jnp.zeros(o.shape[0], jnp.int32), entry)
    state = jax.lax.while_loop(lambda s: jnp.any(jnp.min(s[2], 1) < s[0]), step, state)
    return state[0], order[state[1]]


def packets(group, transforms, reach, o, d, size, packet):
    order, box_lo, box_hi, items = clusters(group, transforms, reach, size)
    test = jax.vmap(jax.vmap(sphere_t(group), (0, 0, None, None)), (None, None, 0, 0))
    lanes = jnp.arange(size, dtype=jnp.int32)

    def one(rays):
        o, d = rays[:, :3], rays[:, 3:]
        entry = _box_entry(box_lo[None], box_hi[None], o[:, None], safe_div(1.0, d, INF)[:, None])
        first = jnp.min(entry, 0)
        need, count = jnp.argsort(first).astype(jnp.int32), jnp.sum(jnp.isfinite(first))

        def step(state):
            i, best, which = state
            c = need[i]
            live = entry[:, c] < best

            def hit(best, which):
                t = jnp.where(live[:, None], test(*jax.tree.map(lambda x: x[c], items), o, d), INF)
                return nearest_of(t, jnp.broadcast_to(c * size + lanes, t.shape), best, which)

            return i + 1, *jax.lax.cond(jnp.any(live), hit, lambda *s: s, best, which)

        state = (0, jnp.full(packet, INF), jnp.zeros(packet, jnp.int32))
        return jax.lax.while_loop(lambda s: s[0] < count, step, state)[1:]

    best, which = jax.lax.map(one, jnp.concatenate([o, d], 1).reshape(-1, packet, 6))
    return best.reshape(-1), order[which.reshape(-1)]


def rounds(group, transforms, reach, o, d, size, packet):
    order, box_lo, box_hi, items = clusters(group, transforms, reach, size)
    m = box_lo.shape[0]
    op, dp = o.reshape(-1, packet, 3), d.reshape(-1, packet, 3)
    inv = safe_div(1.0, dp, INF)
    entry = _box_entry(box_lo[None, None], box_hi[None, None], op[:, :, None], inv[:, :, None])
    first = jnp.min(entry, 1)  # (packets, m)
    rank, count = jnp.argsort(first, 1).astype(jnp.int32), jnp.sum(jnp.isfinite(first), 1)
    rank = jnp.pad(rank, ((0, 0), (0, -m % ROUND)))
    test = jax.vmap(jax.vmap(jax.vmap(sphere_t(group), (0, 0, None, None)), (None, None, 0, 0)))
    lanes = jnp.arange(size, dtype=jnp.int32)

    def step(state):
        r, best, which = state
        chosen = jax.lax.dynamic_slice_in_dim(rank, r * ROUND, ROUND, 1)  # (packets, ROUND)
        valid = r * ROUND + jnp.arange(ROUND) < count[:, None]
        block = jax.tree.map(
            lambda x: x[chosen].reshape(chosen.shape[0], ROUND * size, *x.shape[2:]), items
        )
        t = jnp.where(jnp.repeat(valid, size, 1)[:, None], test(*block, op, dp), INF)
        ids = (chosen[:, :, None] * size + lanes).reshape(chosen.shape[0], 1, ROUND * size)
        return r + 1, *nearest_of(t, jnp.broadcast_to(ids, t.shape), best, which)

    state = (0, jnp.full(op.shape[:2], INF), jnp.zeros(op.shape[:2], jnp.int32))
    state = jax.lax.while_loop(lambda s: s[0] * ROUND < jnp.max(count), step, state)
    return state[1].reshape(-1), order[state[2].reshape(-1)]


def main(count: int, size: int, cluster: int, packet: int) -> None:
    scene = spheres(count, size)
    objects = tuple(o for o in scene.objects if type(o) is Sphere)
    group = _intersect.build_groups(objects, (Sphere,), accelerate=False)[0]
    transforms, reach = stacked_placement(list(objects))
    o, d, _ = scene.camera.primary_rays(1)
    fold = jax.jit(lambda g, o, d: _intersect._closest_item(g, o, d, TMIN))
    (t_fold, _), _, base = first_and_median(lambda: fold(group, o, d))
    print(
        f"{count} spheres, {size}x{size} primary rays, clusters of {cluster}, packets of {packet}"
    )
    print("| search | s | / every sphere | rays whose t differs |")
    print("|---|---|---|---|")
    print(f"| every sphere (fold) | {base:.3f} | 1 | - |")
    variants = {
        "walk": lambda g, m, r, o, d: walk(g, m, r, o, d, cluster),
        "packets": lambda g, m, r, o, d: packets(g, m, r, o, d, cluster, packet),
        "rounds": lambda g, m, r, o, d: rounds(g, m, r, o, d, cluster, packet),
    }
    for name, fn in variants.items():
        f = jax.jit(fn)
        (t, _), _, seconds = first_and_median(lambda f=f: f(group, transforms, reach, o, d))
        differ = int(jnp.sum(t != t_fold))
        print(f"| {name} | {seconds:.3f} | {base / seconds:.2f}x | {differ} |", flush=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--cluster", type=int, default=16)
    parser.add_argument("--packet", type=int, default=1024)
    args = parser.parse_args()
    main(args.count, args.size, args.cluster, args.packet)
