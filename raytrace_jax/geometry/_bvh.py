"""A bounding volume hierarchy over triangles: built on the host with NumPy (binned SAH), flattened
into a depth-first array, and traversed in JAX as a wavefront of (ray, node) pairs.

Layout: node i's first child is node i + 1, and `skip[i]` is the node after node i's subtree
(-1 at the end), so an inner node's second child is `skip[i + 1]`.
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
    depth: int = eqx.field(static=True)  # levels below the root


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
    deepest = [0]

    def build(b: int, e: int, depth: int) -> None:
        deepest[0] = max(deepest[0], depth)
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
        depth=deepest[0],
    )


def _box_entry(lo, hi, o, inv_d):
    """Slab test (Kay-Kajiya) for rays (..., 3): entry distance (...), +inf on a miss. Written per
    axis: XLA:CPU does not fuse reductions over a trailing axis of 3."""
    t0 = (lo - o) * inv_d
    t1 = (hi - o) * inv_d
    a, b = jnp.minimum(t0, t1), jnp.maximum(t0, t1)
    near = jnp.maximum(jnp.maximum(a[..., 0], a[..., 1]), a[..., 2])
    far = jnp.minimum(jnp.minimum(b[..., 0], b[..., 1]), b[..., 2])
    return jnp.where((near <= far) & (far >= 0), near, INF)


def bvh_closest(
    bvh: BVH, triangle_t, triangles, o: Array, d: Array, tmin, tmax=None, chunk: int = 16384
) -> tuple[Array, Array]:
    """Nearest triangle hit beyond tmin of each ray: distance (n,) and the triangle index (n,) in
    the original order. `triangles` is a pytree of per-triangle data (leading axis: triangles, in
    the original order) and `triangle_t(one_triangle, o, d)` the hit distance of one ray (inf for
    none). No gradient flows through the search.

    Wavefront traversal: each chunk of rays shares one stack of (ray, node) pairs whose boxes the
    ray enters; every step pops up to `chunk` pairs, tests the leaves' triangles (lowering each
    ray's best t) and pushes the children whose boxes are entered before it, the nearer one on
    top. A step works on `chunk` pairs whatever rays they belong to, so no lane waits for the
    ray with the longest path (a loop per ray did: 227 steps for a mean of 36 on an
    81,920-triangle sphere).
    """
    bvh, triangles, o, d = jax.lax.stop_gradient((bvh, triangles, o, d))
    inv_d = safe_div(1.0, d, INF)  # +-inf for axis-parallel rays: the slab test stays exact
    inv_d = jnp.where((d == 0) & jnp.signbit(d), -INF, inv_d)
    n = o.shape[0]
    far = jnp.full(n, INF, o.dtype) if tmax is None else tmax
    # node data packed per row, so each (ray, node) pair reads one row: the two children's boxes
    # and [left, right, first triangle, count]; triangles in leaf order, padded for the last leaf
    left = jnp.minimum(jnp.arange(bvh.skip.shape[0], dtype=jnp.int32) + 1, bvh.skip.shape[0] - 1)
    right = jnp.maximum(bvh.skip[left], 0)
    boxes = jnp.concatenate([bvh.lo[left], bvh.hi[left], bvh.lo[right], bvh.hi[right]], 1)
    links = jnp.stack([left, right, bvh.start, bvh.count], 1).astype(jnp.int32)
    pad = bvh.leaf_size
    in_order = jax.tree.map(
        lambda x: jnp.concatenate([x[bvh.order], jnp.zeros((pad, *x.shape[1:]), x.dtype)]),
        triangles,
    )
    c = min(chunk, n)
    extra = (-n) % c
    rays = jnp.concatenate([o, inv_d, d, far[:, None]], 1)
    rays = jnp.concatenate([rays, jnp.repeat(rays[-1:], extra, 0)]) if extra else rays
    root = (bvh.lo[0], bvh.hi[0])
    t, idx = jax.lax.map(
        lambda r: _wavefront(bvh, boxes, links, root, triangle_t, in_order, r, tmin),
        rays.reshape(-1, c, rays.shape[1]),
    )
    t, idx = t.reshape(-1)[:n], idx.reshape(-1)[:n]
    return t, bvh.order[idx]


def _wavefront(bvh, boxes, links, root, triangle_t, triangles, rays, tmin):
    """`bvh_closest` for one chunk of c rays (c, 10): origin, 1 / direction, direction, far.
    Returns the best t (c,) and the triangle's position in leaf order (c,)."""
    c = rays.shape[0]
    o, far = rays[:, 0:3], rays[:, 9]
    size = c * 2 * (bvh.depth + 2)  # pending pairs: about depth per ray at most in LIFO order
    lanes = jnp.arange(c, dtype=jnp.int32)
    entry = _box_entry(*root, o, rays[:, 3:6])
    pending = entry < far
    # the stack starts at offset c, so the top c pairs are always one contiguous slice
    slot = jnp.where(pending, c + jnp.cumsum(pending, dtype=jnp.int32) - 1, c + size)
    stack_ray = jnp.zeros(c + size, jnp.int32).at[slot].set(lanes, mode="drop")
    stack_node = jnp.zeros(c + size, jnp.int32)
    stack_t = jnp.zeros(c + size, o.dtype).at[slot].set(entry, mode="drop")
    top = c + jnp.sum(pending, dtype=jnp.int32)
    leaf_lanes = jnp.arange(bvh.leaf_size)

    def step(state):
        stack_ray, stack_node, stack_t, top, best_t, best = state
        k = jnp.clip(jnp.minimum(top - c, c + size - top), 1, c)  # pop k, push at most 2k
        r = jax.lax.dynamic_slice(stack_ray, (top - c,), (c,))
        node = jax.lax.dynamic_slice(stack_node, (top - c,), (c,))
        t_enter = jax.lax.dynamic_slice(stack_t, (top - c,), (c,))
        top = top - k
        ray = rays[r]
        ro, rinv, rd = ray[:, 0:3], ray[:, 3:6], ray[:, 6:9]
        valid = (lanes >= c - k) & (t_enter < best_t[r])
        link = links[node]
        count = link[:, 3]

        leaf = valid & (count > 0)
        block = jax.tree.map(
            lambda x: jax.vmap(lambda s: jax.lax.dynamic_slice_in_dim(x, s, bvh.leaf_size))(
                link[:, 2]
            ),
            triangles,
        )
        t = jax.vmap(jax.vmap(triangle_t, (0, None, None)), (0, 0, 0))(block, ro, rd)
        t = jnp.where((leaf_lanes < count[:, None]) & (t > tmin) & leaf[:, None], t, INF)
        j = jnp.argmin(t, axis=1).astype(jnp.int32)
        t_leaf = jnp.take_along_axis(t, j[:, None], axis=1)[:, 0]
        old = best_t[r]
        best_t = best_t.at[r].min(t_leaf)
        won = (t_leaf < old) & (t_leaf == best_t[r])
        best = best.at[jnp.where(won, r, c)].set(link[:, 2] + j, mode="drop")

        inner = valid & (count == 0)
        box = boxes[node]
        e_left = _box_entry(box[:, 0:3], box[:, 3:6], ro, rinv)
        e_right = _box_entry(box[:, 6:9], box[:, 9:12], ro, rinv)
        limit = best_t[r]
        near_left = e_left <= e_right
        near = jnp.where(near_left, link[:, 0], link[:, 1])
        far_ = jnp.where(near_left, link[:, 1], link[:, 0])
        e_near = jnp.minimum(e_left, e_right)
        e_far = jnp.maximum(e_left, e_right)
        # the farther child first, so the nearer one ends on top of the stack
        push = jnp.stack([inner & (e_far < limit), inner & (e_near < limit)], 1).reshape(-1)
        slot = jnp.where(push, top + jnp.cumsum(push, dtype=jnp.int32) - 1, c + size)
        stack_ray = stack_ray.at[slot].set(jnp.repeat(r, 2), mode="drop")
        stack_node = stack_node.at[slot].set(jnp.stack([far_, near], 1).reshape(-1), mode="drop")
        stack_t = stack_t.at[slot].set(jnp.stack([e_far, e_near], 1).reshape(-1), mode="drop")
        top = jnp.minimum(top + jnp.sum(push, dtype=jnp.int32), c + size)
        return stack_ray, stack_node, stack_t, top, best_t, best

    state = (stack_ray, stack_node, stack_t, top, far, jnp.zeros(c, jnp.int32))
    state = jax.lax.while_loop(lambda s: s[3] > c, step, state)
    return state[4], state[5]
