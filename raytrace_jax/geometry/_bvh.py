"""A bounding volume hierarchy over triangles: built on the host with NumPy (binned SAH), flattened
into a *threaded* depth-first array, and traversed in JAX without a stack.

Threaded layout: node i's first child is node i + 1, and `skip[i]` is the node to visit after
node i's subtree (or -1 at the end). A ray walks `node = i + 1` when it enters an inner node's box
and `node = skip[i]` when it misses the box or has tested a leaf, so each ray's state is one
integer and every step processes one node per ray (no per-lane stack, no divergent loops).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float, Int
from .._math import safe_div

INF = float("inf")
BINS = 16


class BVH(eqx.Module):
    """Flattened BVH: node boxes `lo`, `hi` (nodes, 3), `skip` (nodes,), leaf triangle ranges
    `start`, `count` (nodes,; count 0 for inner nodes), and `order`, the triangle permutation
    (triangles,) that makes every leaf a contiguous range."""

    lo: Float[Array, "nodes 3"]
    hi: Float[Array, "nodes 3"]
    skip: Int[Array, " nodes"]
    start: Int[Array, " nodes"]
    count: Int[Array, " nodes"]
    order: Int[Array, " triangles"]
    leaf_size: int = eqx.field(static=True)


def _sah_split(cmin, cmax, centroids, tri_lo, tri_hi):
    """The binned surface-area-heuristic split (Wald 2007): axis, threshold, or None."""
    best = (np.inf, None, None)
    extent = cmax - cmin
    for axis in range(3):
        if extent[axis] <= 0:
            continue
        b = np.minimum(
            ((centroids[:, axis] - cmin[axis]) / extent[axis] * BINS).astype(int), BINS - 1
        )
        counts = np.bincount(b, minlength=BINS)
        lo = np.full((BINS, 3), np.inf)
        hi = np.full((BINS, 3), -np.inf)
        np.minimum.at(lo, b, tri_lo)
        np.maximum.at(hi, b, tri_hi)

        def areas(lo_acc, hi_acc):
            d = np.maximum(hi_acc - lo_acc, 0)
            return 2 * (d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0])

        left_n = np.cumsum(counts)[:-1]
        right_n = np.cumsum(counts[::-1])[::-1][1:]
        left_a = areas(np.minimum.accumulate(lo)[:-1], np.maximum.accumulate(hi)[:-1])
        right_a = areas(
            np.minimum.accumulate(lo[::-1])[::-1][1:], np.maximum.accumulate(hi[::-1])[::-1][1:]
        )
        cost = np.where((left_n > 0) & (right_n > 0), left_n * left_a + right_n * right_a, np.inf)
        k = int(np.argmin(cost))
        if cost[k] < best[0]:
            best = (cost[k], axis, cmin[axis] + extent[axis] * (k + 1) / BINS)
    return best[1], best[2]


def build_bvh(triangles: np.ndarray, leaf_size: int = 4) -> BVH:
    """Build a BVH over triangles (T, 3, 3) on the host: binned SAH splits, falling back to a
    median split along the widest axis when SAH finds none (or the tree gets deep)."""
    tris = np.asarray(triangles, dtype=np.float64)
    tri_lo, tri_hi = tris.min(axis=1), tris.max(axis=1)
    centroids = tris.mean(axis=1)
    order = np.arange(len(tris))
    lo, hi, start, count, skip = [], [], [], [], []

    def build(b: int, e: int, depth: int) -> None:
        node = len(lo)
        idx = order[b:e]
        lo.append(tri_lo[idx].min(0))
        hi.append(tri_hi[idx].max(0))
        start.append(b)
        count.append(0)
        skip.append(-1)
        if e - b <= leaf_size:
            count[node] = e - b
        else:
            c = centroids[idx]
            axis, threshold = (None, None)
            if depth < 48:
                axis, threshold = _sah_split(c.min(0), c.max(0), c, tri_lo[idx], tri_hi[idx])
            if axis is None:
                widest = int(np.argmax(c.max(0) - c.min(0)))
                order[b:e] = idx[np.argsort(c[:, widest], kind="stable")]
                mid = (b + e) // 2
            else:
                left = c[:, axis] < threshold
                order[b:e] = np.concatenate([idx[left], idx[~left]])
                mid = b + int(left.sum())
            build(b, mid, depth + 1)
            build(mid, e, depth + 1)
        skip[node] = len(lo)  # the first node after this subtree

    build(0, len(tris), 0)
    n = len(lo)
    return BVH(
        lo=jnp.asarray(np.array(lo)),
        hi=jnp.asarray(np.array(hi)),
        skip=jnp.asarray(np.where(np.array(skip) >= n, -1, skip).astype(np.int32)),
        start=jnp.asarray(np.array(start, dtype=np.int32)),
        count=jnp.asarray(np.array(count, dtype=np.int32)),
        order=jnp.asarray(order.astype(np.int32)),
        leaf_size=leaf_size,
    )


def _box_entry(lo, hi, o, inv_d):
    """Slab test (Kay-Kajiya) for one ray: entry distance, +inf on a miss."""
    t0 = (lo - o) * inv_d
    t1 = (hi - o) * inv_d
    near = jnp.max(jnp.minimum(t0, t1))
    far = jnp.min(jnp.maximum(t0, t1))
    return jnp.where((near <= far) & (far >= 0), near, INF)


def bvh_closest(
    bvh: BVH, triangle_t, o: Array, d: Array, tmin, tmax=None, chunk: int = 2048
) -> tuple[Array, Array]:
    """Nearest triangle hit beyond tmin of each ray, via the threaded BVH: distance (n,) and the
    triangle index (n,) in the original order. `triangle_t(index, o, d)` is the per-ray triangle
    kernel. No gradient flows through the search."""
    bvh, o, d = jax.lax.stop_gradient((bvh, o, d))
    inv_d = safe_div(1.0, d, INF)  # +-inf for axis-parallel rays: the slab test stays exact
    inv_d = jnp.where((d == 0) & jnp.signbit(d), -INF, inv_d)
    far = jnp.full(o.shape[0], INF, o.dtype) if tmax is None else tmax

    def one_ray(o, inv_d, d, t_far):
        def step(state):
            node, best_t, best = state
            entry = _box_entry(bvh.lo[node], bvh.hi[node], o, inv_d)
            enter = entry < best_t
            count = bvh.count[node]
            leaf = count > 0
            slots = bvh.start[node] + jnp.arange(bvh.leaf_size)
            tri = bvh.order[jnp.minimum(slots, bvh.order.shape[0] - 1)]
            t = jax.vmap(lambda k: triangle_t(k, o, d))(tri)
            t = jnp.where((jnp.arange(bvh.leaf_size) < count) & (t > tmin) & enter & leaf, t, INF)
            j = jnp.argmin(t)
            better = t[j] < best_t
            best_t = jnp.where(better, t[j], best_t)
            best = jnp.where(better, tri[j], best)
            node = jnp.where(enter & ~leaf, node + 1, bvh.skip[node])
            return node, best_t, best

        state = (jnp.zeros((), jnp.int32), t_far, jnp.zeros((), jnp.int32))
        _, best_t, best = jax.lax.while_loop(lambda s: s[0] >= 0, step, state)
        return best_t, best

    n = o.shape[0]
    pad = (-n) % chunk if n > chunk else 0
    rays = [
        jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]) if pad else x for x in (o, inv_d, d, far)
    ]
    if n <= chunk:
        return jax.vmap(one_ray)(*rays)
    shaped = [x.reshape(-1, chunk, *x.shape[1:]) for x in rays]
    t, idx = jax.lax.map(lambda xs: jax.vmap(one_ray)(*xs), shaped)
    return t.reshape(-1)[:n], idx.reshape(-1)[:n]
