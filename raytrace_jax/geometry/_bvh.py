"""A bounding volume hierarchy over triangles or whole objects: its layout built on the host with
NumPy (binned SAH) from a mesh's concrete vertices, or in JAX from the Morton order of objects'
boxes (traceable, for groups of many analytic primitives); its boxes refitted in JAX from the
items as they are (traced too: fitted vertices, a transform under jit), and traversed in JAX as a
wavefront of (packet, node) pairs, a packet being 8 consecutive rays, four children (a node's
grandchildren) per popped node.

Layout: a depth-first array in which node i's first child is node i + 1 and `skip[i]` is the node
after node i's subtree (-1 at the end), so an inner node's second child is `skip[i + 1]`.
"""

import functools
import hashlib
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float, Int
from .._math import safe_div

INF = float("inf")
BINS = 16
LEAF_SIZE = 4
BVH_MIN_TRIANGLES = 64  # below this, testing every triangle is cheaper than traversal
# the same for analytic objects, whose kernels are cheaper still; their primary and shadow rays go
# through light buffers from 64. For the other rays, at 100 and 300 small spheres (256x256, depth
# 3) the BVH did not pay (`benchmarks/many_spheres.py --bvh-from 64`); at 1,000 every
# ray through it is 2.8x faster than every ray testing every sphere
BVH_MIN_OBJECTS = 1000
MORTON_BITS = 10  # per axis: 30-bit codes
# leaf pairs a traversal step pops, per inner pair: most pairs are inner nodes' (2 of 16 per ray
# on benchmarks/bvh_throughput.py's icosphere), and testing items on every lane of a step took a
# quarter of it (docs/speed.md)
LEAF_SHARE = 0.5
LEAF_STACK = 8  # pending leaf pairs the traversal holds, per inner pair a step pops
INNER_STACK = 3  # pending inner pairs it holds per packet and 4-wide level (4 pushed, 1 popped)
# consecutive rays traversed as one packet: one node fetch, stack entry and push per packet, each
# ray's own slab and item tests. Camera-ordered rays (a render's) share most nodes: 8 took
# 16.7 pairs per packet against 12.8 per ray on an icosphere, and 1.7x to 1.9x less time; random
# rays share few and take 2x longer (benchmarks/bvh_throughput.py, docs/speed.md)
PACKET = 8
CHUNK = 8192  # rays per chunk: one stack, one while loop (chunks of 4,096 to 32,768 measured alike)


class BVHLayout(eqx.Module):
    """The topology of a BVH, without its boxes: `skip` (nodes,), leaf item ranges `start`,
    `count` (nodes,; count 0 for inner nodes) and `order`, the item permutation (items,) that
    makes every leaf a contiguous range. Valid for any positions of the same items (a poor fit
    only costs traversal time), so a mesh's is built once from concrete vertices and kept."""

    skip: Int[Array, " nodes"]
    start: Int[Array, " nodes"]
    count: Int[Array, " nodes"]
    order: Int[Array, " items"]
    leaf_size: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)  # levels below the root


class BVH(eqx.Module):
    """A `BVHLayout` with node boxes `lo`, `hi` (nodes, 3)."""

    lo: Float[Array, "nodes 3"]
    hi: Float[Array, "nodes 3"]
    skip: Int[Array, " nodes"]
    start: Int[Array, " nodes"]
    count: Int[Array, " nodes"]
    order: Int[Array, " items"]
    leaf_size: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)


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


def _tree(n: int, leaf_size: int, split) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """`skip`, `start`, `count` and depth of the depth-first layout over n items that
    `split(b, e, depth) -> mid` divides (items [b, e) into [b, mid) and [mid, e)) down to leaves
    of at most `leaf_size`."""
    start, count, skip = [], [], []
    deepest = 0

    def build(b: int, e: int, depth: int) -> None:
        nonlocal deepest
        deepest = max(deepest, depth)
        node = len(start)
        start.append(b)
        count.append(e - b if e - b <= leaf_size else 0)
        skip.append(-1)
        if e - b > leaf_size:
            mid = split(b, e, depth)
            build(b, mid, depth + 1)
            build(mid, e, depth + 1)
        skip[node] = len(start)  # the first node after this subtree

    build(0, n, 0)
    skip = np.array(skip)
    skip = np.where(skip >= len(skip), -1, skip)
    return skip.astype(np.int32), np.array(start, np.int32), np.array(count, np.int32), deepest


def _build(tris: np.ndarray, leaf_size: int) -> BVHLayout:
    """Binned SAH splits of triangles (T, 3, 3), falling back to a median split along the widest
    axis when SAH finds none (or the tree gets deep)."""
    tri_lo, tri_hi = tris.min(axis=1), tris.max(axis=1)
    centroids = tris.mean(axis=1)
    order = np.arange(len(tris))

    def split(b: int, e: int, depth: int) -> int:  # reorders order[b:e] around the split
        idx = order[b:e]
        c = centroids[idx]
        axis, threshold = (None, None)
        if depth < 48:
            axis, threshold = _sah_split(c.min(0), c.max(0), c, tri_lo[idx], tri_hi[idx])
        if axis is None:
            widest = int(np.argmax(c.max(0) - c.min(0)))
            order[b:e] = idx[np.argsort(c[:, widest], kind="stable")]
            return (b + e) // 2
        left = c[:, axis] < threshold
        order[b:e] = np.concatenate([idx[left], idx[~left]])
        return b + int(left.sum())

    skip, start, count, depth = _tree(len(tris), leaf_size, split)
    as_jnp = functools.partial(jnp.asarray, dtype=jnp.int32)
    return BVHLayout(as_jnp(skip), as_jnp(start), as_jnp(count), as_jnp(order), leaf_size, depth)


_layouts: dict[tuple, BVHLayout] = {}


def build_layout(triangles: np.ndarray, leaf_size: int = LEAF_SIZE) -> BVHLayout:
    """The BVH layout of concrete triangles (T, 3, 3), built on the host (memoised by content:
    a mesh loaded, then placed, is built once)."""
    tris = np.asarray(triangles, dtype=np.float64)
    key = (tris.shape, leaf_size, hashlib.sha1(tris.tobytes()).hexdigest())
    if key not in _layouts:
        if len(_layouts) > 16:
            _layouts.clear()
        _layouts[key] = _build(tris, leaf_size)
    return _layouts[key]


def combine_layouts(layouts: list[BVHLayout]) -> BVHLayout:
    """One layout over several meshes' triangles, stacked in the given order: a chain of joint
    nodes whose first child is one mesh's root and whose second child is the next joint (the
    last mesh's root ends the chain). Traceable: offsets come from the static shapes."""
    if len(layouts) == 1:
        return layouts[0]
    skips, starts, counts, orders, depth = [], [], [], [], 0
    node_base, tri_base, k = 0, 0, len(layouts)
    for j, lay in enumerate(layouts):
        last = j == k - 1
        base = node_base + (0 if last else 1)  # the mesh's nodes follow its joint
        size = lay.skip.shape[0]
        if not last:  # the joint: its subtree runs to the end
            skips.append(jnp.array([-1], jnp.int32))
            starts.append(jnp.zeros(1, jnp.int32))
            counts.append(jnp.zeros(1, jnp.int32))
        skip = jnp.where(lay.skip >= 0, lay.skip + base, -1)
        if not last:  # the mesh's root is followed by the next joint (its parent's second child)
            skip = skip.at[0].set(base + size)
        skips.append(skip.astype(jnp.int32))
        starts.append(lay.start + tri_base)
        counts.append(lay.count)
        orders.append(lay.order + tri_base)
        depth = max(depth, lay.depth + min(j + 1, k - 1))
        node_base = base + size
        tri_base += lay.order.shape[0]
    cat = lambda xs: jnp.concatenate(xs).astype(jnp.int32)
    return BVHLayout(cat(skips), cat(starts), cat(counts), cat(orders), layouts[0].leaf_size, depth)


def _morton(points: Float[Array, "k 3"]) -> Array:
    """30-bit Morton codes (k,) of points quantised in their bounding box (Karras 2012): the
    bits of the three cell coordinates interleaved, so nearby points get nearby codes."""
    lo, hi = jnp.min(points, axis=0), jnp.max(points, axis=0)
    cells = 2**MORTON_BITS
    unit = safe_div(points - lo, hi - lo, 0.0)
    q = jnp.clip((unit * cells).astype(jnp.uint32), 0, cells - 1)
    # spread the 10 bits of q three apart (the "expandBits" masks)
    for shift, mask in ((16, 0x030000FF), (8, 0x0300F00F), (4, 0x030C30C3), (2, 0x09249249)):
        q = (q | (q << shift)) & jnp.uint32(mask)
    return (q[:, 0] << 2) | (q[:, 1] << 1) | q[:, 2]


def box_layout(lo: Float[Array, "k 3"], hi: Float[Array, "k 3"], leaf_size: int = LEAF_SIZE):
    """A layout over k items' boxes, traceable: the items in Morton order of their centres, halved
    down to leaves (a linear BVH with median splits; the order is computed in the program, so
    it follows the items under jit). No gradient."""
    lo, hi = jax.lax.stop_gradient((lo, hi))
    skip, start, count, depth = _tree(lo.shape[0], leaf_size, lambda b, e, _: (b + e) // 2)
    order = jnp.argsort(_morton(0.5 * (lo + hi))).astype(jnp.int32)
    as_jnp = functools.partial(jnp.asarray, dtype=jnp.int32)
    return BVHLayout(as_jnp(skip), as_jnp(start), as_jnp(count), order, leaf_size, depth)


def refit(layout: BVHLayout, items: Float[Array, "T P 3"]) -> BVH:
    """The boxes of `layout` around `items` (T, P, 3), each item given by P points it lies within
    (a triangle's corners, or a box's two corners): each leaf's box from its items, each inner
    node's from its children, one level per pass (`depth` passes). No gradient."""
    tris = jax.lax.stop_gradient(items)
    t_lo, t_hi = jnp.min(tris, axis=1), jnp.max(tris, axis=1)
    lanes = jnp.arange(layout.leaf_size)
    pos = jnp.clip(layout.start[:, None] + lanes, 0, tris.shape[0] - 1)
    in_leaf = (lanes < layout.count[:, None])[..., None]
    idx = layout.order[pos]
    leaf_lo = jnp.min(jnp.where(in_leaf, t_lo[idx], INF), axis=1)
    leaf_hi = jnp.max(jnp.where(in_leaf, t_hi[idx], -INF), axis=1)
    n = layout.skip.shape[0]
    left = jnp.minimum(jnp.arange(n, dtype=jnp.int32) + 1, n - 1)
    right = jnp.maximum(layout.skip[left], 0)
    leaf = (layout.count > 0)[:, None]

    def up(_, boxes):
        lo, hi = boxes
        return (
            jnp.where(leaf, leaf_lo, jnp.minimum(lo[left], lo[right])),
            jnp.where(leaf, leaf_hi, jnp.maximum(hi[left], hi[right])),
        )

    lo, hi = jax.lax.fori_loop(0, layout.depth, up, (leaf_lo, leaf_hi))
    return BVH(
        lo,
        hi,
        *(getattr(layout, f) for f in ("skip", "start", "count", "order")),
        leaf_size=layout.leaf_size,
        depth=layout.depth,
    )


def build_bvh(triangles: np.ndarray, leaf_size: int = LEAF_SIZE) -> BVH:
    """Build a BVH over concrete triangles (T, 3, 3): the host layout, refitted."""
    return refit(build_layout(triangles, leaf_size), jnp.asarray(triangles))


def _box_entry(lo, hi, o, inv_d, axis: int = -1):
    """Slab test (Kay-Kajiya) for rays whose `axis` holds x, y, z (3,): entry distance (the
    shape without `axis`), +inf on a miss.

    Near and far over the three axes are one reduction of two operands. A reduction ends an XLA
    fusion, so where several computations use the entries (the BVH traversal's children order
    and pushes) they read them instead of each recomputing the slabs; as two reductions XLA:CPU
    handed them to YNNPACK, which took 27% of a traversal step (docs/speed.md).

    The far distance (the minimum over the axes) is widened once by its rounding error bound,
    2 gamma_3 (pbrt-v4, section 6.8.2), so a ray that grazes a box, as one along a mesh's edge
    on a face of its leaf's box does, is never culled by rounding."""
    t0 = (lo - o) * inv_d
    t1 = (hi - o) * inv_d
    u = jnp.finfo(t0.dtype).eps / 2
    widened = 1 + 2 * (3 * u / (1 - 3 * u))
    near, far = jax.lax.reduce(
        (jnp.minimum(t0, t1), jnp.maximum(t0, t1)),
        (jnp.array(-INF, t0.dtype), jnp.array(INF, t0.dtype)),
        lambda x, y: (jnp.maximum(x[0], y[0]), jnp.minimum(x[1], y[1])),
        (axis % t0.ndim,),
    )
    far = far * widened  # after the minimum: a positive factor's rounding is monotonic
    return jnp.where((near <= far) & (far >= 0), near, INF)


class _Tree(NamedTuple):
    """What the traversal reads of a BVH: the root's box, `_grandchildren`'s rows, the leaves'
    item ranges (nodes,)."""

    root_lo: Array
    root_hi: Array
    kids: Array
    boxes: Array
    start: Array
    count: Array
    leaf_size: int
    depth: int


def _grandchildren(bvh: BVH) -> tuple[Int[Array, "n1 4"], Float[Array, "n1 24"]]:
    """Each node's four grandchildren in the binary layout (a child that is a leaf stands for
    itself beside a dead slot; a leaf l is written ~l, negative) and their boxes (lo, hi), one
    row per node: the binary tree read as a 4-wide one. Node n is the dead one (never entered)."""
    n = bvh.skip.shape[0]
    dead = n
    skip = jnp.concatenate([bvh.skip, jnp.array([-1], jnp.int32)])
    ends = jnp.concatenate([bvh.count > 0, jnp.array([True])])  # leaves and the dead node
    nodes = [jnp.arange(n + 1, dtype=jnp.int32)]
    for _ in range(2):
        below = []
        for s in nodes:
            first = jnp.minimum(s + 1, n)
            below += [jnp.where(ends[s], s, first), jnp.where(ends[s], dead, skip[first])]
        nodes = below
    kids = jnp.stack(nodes, 1)
    lo = jnp.concatenate([bvh.lo, jnp.zeros((1, 3), bvh.lo.dtype)])
    hi = jnp.concatenate([bvh.hi, jnp.zeros((1, 3), bvh.hi.dtype)])
    boxes = jnp.stack([lo[kids], hi[kids]], 2).reshape(n + 1, -1)
    leaf = jnp.concatenate([bvh.count > 0, jnp.array([False])])[kids]
    return jnp.where(leaf, ~kids, kids), boxes


def bvh_closest(
    bvh: BVH, item_t, items, o: Array, d: Array, tmin, tmax=None
) -> tuple[Array, Array]:
    """Nearest item hit beyond tmin of each ray: distance (n,) and the item index (n,) in the
    original order. `items` is a pytree of per-item data (leading axis: items, in the original
    order: triangles, or objects) and `item_t(one_item, o, d)` the hit distance of one ray (inf
    for none). No gradient flows through the search (see `_traverse`)."""
    t, idx = _traverse(bvh, item_t, items, (o, d, tmin, tmax), _Nearest())
    return t, bvh.order[idx]


def bvh_crossings(
    bvh: BVH, item_t, items, o: Array, d: Array, tmin, tmax, slots: int
) -> tuple[Array, Array]:
    """Every item each ray hits in (tmin, tmax), in no particular order: how many (n,) (a count
    above `slots` stands for any larger one) and the first `slots` found (n, slots), indices in
    the original order (unspecified past the count). Arguments as for `bvh_closest`; one
    traversal, which enters every node a ray's segment enters."""
    most = 2 ** (31 - bvh.leaf_size)  # a leaf's first position and its hits pack into an int32
    if bvh.order.shape[0] >= most:
        raise ValueError(f"a BVH's crossings are searched over fewer than {most:,} items")
    count, _, leaves = _traverse(bvh, item_t, items, (o, d, tmin, tmax), _Crossings(slots))
    return count, bvh.order[_leaf_items(leaves, bvh.leaf_size, slots)]


def _traverse(bvh: BVH, item_t, items, ray_batch: tuple, visitor):
    """The traversal behind `bvh_closest` and `bvh_crossings`: what the `visitor` keeps of the
    leaves' items, per ray (leading axis n).

    Wavefront traversal of packets of `PACKET` consecutive rays (nearby rays, in a render's
    order, visit nearly the same nodes): each chunk of `CHUNK` rays shares one stack of
    (packet, node) pairs whose boxes a ray of the packet enters; every step pops up to
    CHUNK / PACKET pairs, hands the leaves' items to the visitor and pushes the four
    grandchildren of each inner node whose boxes a ray enters before the visitor's limit, the
    nearest on top. A step works on its pairs whatever packets they belong to, so no lane waits
    for the longest path (a loop per ray did: 227 steps for a mean of 36 on an 81,920-triangle
    sphere). A chunk holds at most 2**31 / nodes packets, so a pair packs into one int32.
    """
    bvh, items, ray_batch = jax.lax.stop_gradient((bvh, items, ray_batch))
    o, d, tmin, tmax = ray_batch
    inv_d = safe_div(1.0, d, INF)  # +-inf for axis-parallel rays: the slab test stays exact
    inv_d = jnp.where((d == 0) & jnp.signbit(d), -INF, inv_d)
    n = o.shape[0]
    far = jnp.full(n, INF, o.dtype) if tmax is None else tmax
    kids, boxes = _grandchildren(bvh)
    pad = bvh.leaf_size  # copies of the last item: never tested, but finite for every kind
    in_order = jax.tree.map(
        lambda x: jnp.concatenate([x[bvh.order], jnp.repeat(x[bvh.order[-1:]], pad, 0)]),
        items,
    )

    def leaf_t(start, o, d):  # (m,), (m, 3, w), (m, 3, w) -> distances (m, leaf_size, w) > tmin
        slices = jax.vmap(lambda s, x: jax.lax.dynamic_slice_in_dim(x, s, pad), (0, None))
        block = jax.tree.map(lambda x: slices(start, x), in_order)
        per_ray = jax.vmap(item_t, (None, 1, 1))  # one item, a packet's rays
        t = jax.vmap(jax.vmap(per_ray, (0, None, None)), (0, 0, 0))(block, o, d)
        return jnp.where(t > tmin, t, INF)

    w = max(1, min(PACKET, CHUNK, n))
    c = min(max(1, min(CHUNK, n + w - 1) // w), 2 ** (31 - kids.shape[0].bit_length()))
    extra = (-n) % (c * w)
    rays = jnp.concatenate([o, inv_d, d, far[:, None]], 1)
    rays = jnp.concatenate([rays, jnp.repeat(rays[-1:], extra, 0)]) if extra else rays
    rays = rays.reshape(-1, c, w, rays.shape[1]).transpose(0, 1, 3, 2)  # chunks, packets, 10, w
    tree = _Tree(bvh.lo[0], bvh.hi[0], kids, boxes, bvh.start, bvh.count, bvh.leaf_size, bvh.depth)
    kept = jax.lax.map(lambda r: _wavefront(tree, leaf_t, r, visitor), rays)
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[3:])[:n], kept)


def _wavefront(tree: _Tree, leaf_t, rays, visitor):
    """`_traverse` for one chunk of c packets of w rays (c, 10, w): origin, 1 / direction,
    direction, far. Returns what the visitor keeps (c, w, ...).

    Two stacks in one array, so that one scatter pushes to both: inner nodes' pairs from offset
    c, leaves' pairs from `base`. A step pops up to c inner pairs and `leaves` leaf pairs, so no
    lane tests items it does not need and the leaves do not hold back the inner pops. Leaf
    pairs the visitor defers go back on the leaf stack."""
    c, _, w = rays.shape
    shift = max(1, (c - 1).bit_length())  # a pair is node << shift | packet
    leaves = max(1, int(c * LEAF_SHARE))
    levels = (tree.depth + 1) // 2 + 2  # 4-wide levels, and a margin
    path = 3 * levels  # room for one packet's path down the tree, depth first (see `step`)
    size = c * max(1, INNER_STACK * levels) + path  # pending inner pairs (at least the roots)
    base = c + size + leaves  # the leaf stack's bottom (its top `leaves` are one slice too)
    end = base + max(4, LEAF_STACK * c)  # room for one pop's four leaves, at least
    lanes = jnp.arange(c, dtype=jnp.int32)
    entry = _box_entry(tree.root_lo[:, None], tree.root_hi[:, None], rays[:, 0:3], rays[:, 3:6], 1)
    pending = jnp.any(entry < rays[:, 9], axis=1)
    slot = jnp.where(pending, c + jnp.cumsum(pending, dtype=jnp.int32) - 1, end)
    stack = jnp.zeros(end, jnp.int32).at[slot].set(lanes, mode="drop")  # the roots
    top = (c + jnp.sum(pending, dtype=jnp.int32), jnp.array(base, jnp.int32))

    def top_pairs(stack, top):  # the next pops, carried: no read of the stack before its update,
        # so XLA updates it in place instead of copying it every step
        return (
            jax.lax.dynamic_slice(stack, (top[0] - c,), (c,)),
            jax.lax.dynamic_slice(stack, (top[1] - leaves,), (leaves,)),
        )

    def step(state):
        stack, (top, leaf_top), kept, (pairs, leaf_pairs) = state
        k_leaf = jnp.minimum(leaf_top - base, leaves)
        leaf_top = leaf_top - k_leaf
        # inner pops: room for 3 more inner and 4 more leaf pairs per pop (and the leaf pops, if
        # the visitor may defer them), `path` kept back. When none fits and no leaf is pending,
        # one pop still goes, so that the loop moves on: such pops take the top pair, the
        # nearest grandchild of the last, so they go down one path (3 pending per level at
        # most) until one pushes no inner pair and the stack shrinks
        room = (c + size - path - top) // 3
        leaf_room = (end - leaf_top - (k_leaf if visitor.defers else 0)) // 4
        k = jnp.minimum(jnp.minimum(top - c, room), leaf_room)
        k = jnp.clip(jnp.maximum(k, (k_leaf == 0).astype(jnp.int32)), 0, c)
        top = top - k
        unpack = lambda p: (p & ((1 << shift) - 1), p >> shift)
        popped = jnp.arange(leaves) >= leaves - k_leaf
        kept, deferred = visitor.visit(tree, leaf_t, rays, unpack(leaf_pairs), popped, kept)
        p, node = unpack(pairs)
        limit = visitor.limit(kept, rays)[p]
        push, pushed, to_leaf = _children(tree, rays, lanes >= c - k, p, node, limit, shift)
        pushes = (push & ~to_leaf, push & to_leaf, pushed)
        stack, top = _push(stack, (top, leaf_top), pushes, (deferred, leaf_pairs), end)
        return stack, top, kept, top_pairs(stack, top)

    state = (stack, top, visitor.init(rays), top_pairs(stack, top))
    state = jax.lax.while_loop(lambda s: (s[1][0] > c) | (s[1][1] > base), step, state)
    return state[2]


def _push(stack, tops, pushes, deferred, end: int):
    """The stack and its two tops after a step's pushes: `pushes` (inner, leaf, pair: (4c,)
    each, `_children`'s), and first, where `deferred` holds a mask (m,) of the popped leaf pairs
    (m,) the visitor deferred (None: none), those, back on the leaf stack."""
    top, leaf_top = tops
    inner, leaf, pushed = pushes
    waiting, leaf_pairs = deferred
    if waiting is not None:  # each pair's four pushes side by side, after the deferred pairs
        inner, leaf, pushed = (x.reshape(4, -1).T.reshape(-1) for x in (inner, leaf, pushed))
        back = jnp.where(waiting, leaf_top + jnp.cumsum(waiting, dtype=jnp.int32) - 1, end)
        stack = stack.at[back].set(leaf_pairs, mode="drop")
        leaf_top = leaf_top + jnp.sum(waiting, dtype=jnp.int32)
    # both stacks' slots from one cumulative sum over the two masks stacked (as two sums:
    # 137 to 165 against 116 to 155 thread-ms per cast of benchmarks/xla_profile.py bvh)
    before = jnp.cumsum(jnp.stack([inner, leaf]), axis=1, dtype=jnp.int32) - 1
    slot = jnp.where(inner, top + before[0], jnp.where(leaf, leaf_top + before[1], end))
    stack = stack.at[slot].set(pushed, mode="drop")
    return stack, (top + jnp.sum(inner, dtype=jnp.int32), leaf_top + jnp.sum(leaf, dtype=jnp.int32))


class _Nearest(NamedTuple):
    """`_wavefront`'s visitor for `bvh_closest`: each ray's best t (c, w) and its item's
    position in leaf order (c, w); a node is entered before the best t."""

    defers = False  # a class attribute, not a field

    def init(self, rays):
        return rays[:, 9], jnp.zeros(rays[:, 9].shape, jnp.int32)

    def limit(self, kept, rays):
        return kept[0]

    def visit(self, tree, leaf_t, rays, pairs, popped, kept):
        return _test_leaves(tree, leaf_t, rays, pairs, popped, kept), None


class _Crossings(NamedTuple):
    """`_wavefront`'s visitor for `bvh_crossings`: each ray's count of items hit (c, w) and the
    leaves they are in, `slots` at most (c, w, slots): a leaf's first position in leaf order
    and a bit per item hit, packed (`leaf_size` low bits); a node is entered before the ray's
    far end, until the count passes `slots`. A node's leaves are pushed side by side, so the
    leaf pairs of one packet popped together form a run: each ray's leaves go to the slots
    after its last, in the run's order. A packet's later runs in the same pop are deferred, so
    that no two pairs write one slot."""

    slots: int
    defers = True  # a class attribute, not a field

    def init(self, rays):
        c, _, w = rays.shape
        zeros = jnp.zeros((c, w), jnp.int32)
        return zeros, zeros, jnp.zeros((c, w, self.slots), jnp.int32)

    def limit(self, kept, rays):
        return jnp.where(kept[0] > self.slots, -INF, rays[:, 9])

    def visit(self, tree, leaf_t, rays, pairs, popped, kept):
        count, used, found = kept  # items hit, slots used, the slots
        c, w = count.shape
        pair = jnp.arange(popped.shape[0], dtype=jnp.int32)
        p, node = (jnp.where(popped, x, 0) for x in pairs)
        starts = popped & ((pair == 0) | (p != jnp.roll(p, 1)) | ~jnp.roll(popped, 1))
        run = jnp.cumsum(starts, dtype=jnp.int32)
        first = jnp.full(c + 1, run[-1] + 1).at[jnp.where(popped, p, c)].min(run)
        tested = popped & (first[p] == run)  # each packet's first run
        start, size = tree.start[node], tree.count[node]
        ray = rays[p]
        t = leaf_t(start, ray[:, 0:3], ray[:, 6:9])  # (m, leaf_size, w)
        counting = tested[:, None] & (count[p] <= self.slots)  # (m, w)
        item = jnp.arange(tree.leaf_size, dtype=jnp.int32)
        bit = jnp.left_shift(1, item)
        hit = (t < ray[:, None, 9]) & (item < size[:, None])[..., None] & counting[:, None]
        mask = jnp.sum(jnp.where(hit, bit[:, None], 0), axis=1, dtype=jnp.int32)  # (m, w)
        met = mask > 0
        before = jnp.cumsum(met, axis=0, dtype=jnp.int32) - met
        run_start = jax.lax.cummax(jnp.where(starts, pair, 0))
        slot = used[p] + before - before[run_start]  # the leaves met before the pair's
        to = (p[:, None] * w + jnp.arange(w)) * self.slots + slot
        to = jnp.where(met & (slot < self.slots), to, c * w * self.slots).reshape(-1)
        entry = ((start[:, None] << tree.leaf_size) | mask).reshape(-1)
        found = found.reshape(-1).at[to].set(entry, mode="drop").reshape(found.shape)
        to_packet = jnp.where(tested, p, c)
        count = count.at[to_packet].add(jax.lax.population_count(mask), mode="drop")
        used = used.at[to_packet].add(met.astype(jnp.int32), mode="drop")
        return (count, used, found), popped & ~tested


def _leaf_items(leaves, leaf_size: int, slots: int) -> Array:
    """The first `slots` item positions (n, slots) in the packed leaves (n, s) of `_Crossings`
    (0 past the last)."""
    mask, first = leaves & ((1 << leaf_size) - 1), leaves >> leaf_size
    within = jax.lax.population_count(mask)  # (n, s): items hit in each leaf
    upto = jnp.cumsum(within, axis=1, dtype=jnp.int32)  # ... in it and the leaves before
    j = jnp.arange(slots, dtype=jnp.int32)
    leaf = jnp.sum(upto[:, None, :] <= j[:, None], axis=2, dtype=jnp.int32)  # item j's leaf
    found = leaf < leaves.shape[1]
    of_leaf = lambda x: jnp.take_along_axis(x, jnp.minimum(leaf, leaves.shape[1] - 1), axis=1)
    rank = j - of_leaf(upto - within)  # item j is the rank-th bit set of its leaf's mask
    mask = of_leaf(mask)[..., None]
    bit = jnp.arange(leaf_size, dtype=jnp.int32)
    below = jax.lax.population_count(mask & ((1 << bit) - 1))  # (n, slots, leaf_size)
    is_item = ((mask >> bit) & 1 == 1) & (below == rank[..., None])
    item = of_leaf(first) + jnp.sum(jnp.where(is_item, bit, 0), axis=2, dtype=jnp.int32)
    return jnp.where(found, item, 0)


def _test_leaves(tree, leaf_t, rays, pairs, popped, best):
    """Lower the best t (c, w) and item (c, w) of `best` by the items of the leaves of `pairs`
    (packet, node; (m,) each) where `popped` (m,)."""
    best_t, best = best
    c, w = best_t.shape
    p, node = (jnp.where(popped, x, 0) for x in pairs)
    start, count = tree.start[node], tree.count[node]
    ray = rays[p]
    t = leaf_t(start, ray[:, 0:3], ray[:, 6:9])  # (m, leaf_size, w)
    t = jnp.where((jnp.arange(tree.leaf_size) < count[:, None])[..., None], t, INF)
    # the leaf's minimum unrolled, the first of equal t winning: argmin's variadic reduction over
    # the items with the packet innermost took 38% of a step (docs/speed.md)
    t_leaf, j = t[:, 0], jnp.zeros(t.shape[::2], jnp.int32)
    for i in range(1, tree.leaf_size):
        nearer = t[:, i] < t_leaf
        t_leaf, j = jnp.where(nearer, t[:, i], t_leaf), jnp.where(nearer, i, j)
    p = jnp.where(popped, p, c)
    old = best_t[p]
    best_t = best_t.at[p].min(t_leaf, mode="drop")
    won = (t_leaf < old) & (t_leaf == best_t[p]) & popped[:, None]
    ray_of = jnp.where(won, p[:, None] * w + jnp.arange(w), c * w)  # best, flattened
    best = (
        best.reshape(-1).at[ray_of.reshape(-1)].set((start[:, None] + j).reshape(-1), mode="drop")
    )
    return best_t, best.reshape(c, w)


def _children(tree, rays, inner, p, node, limit, shift: int):
    """The pushes (4c,) of the popped inner nodes (`inner`, (c,)): whether each goes, its
    packed pair, and whether it is a leaf's. Block b holds each node's grandchild of rank 3 - b
    by the packet's nearest entry (the farthest first), so the nearest is popped first; a
    grandchild is pushed when a ray of the packet enters its box before its `limit` (c, w)."""
    c = p.shape[0]
    ray = rays[p]  # (c, 10, w)
    code = tree.kids[node]  # ~leaf for a leaf
    kid = jnp.where(code < 0, ~code, code)
    box = tree.boxes[node].reshape(c, 4, 2, 3, 1)  # (pair, grandchild, lo/hi, axis, ray)
    e = _box_entry(box[:, :, 0], box[:, :, 1], ray[:, None, 0:3], ray[:, None, 3:6], 2)
    e = jnp.min(jnp.where(e < limit[:, None], e, INF), axis=2)  # (c, 4)
    dead = tree.kids.shape[0] - 1
    e = jnp.where(inner[:, None] & (kid != dead), e, INF)
    # ranks by pairwise comparison (ties by slot), and the grandchildren by rank: both sums, so
    # both end an XLA fusion and are computed once (a sorting network was recomputed by each of
    # the pushes' three consumers, docs/speed.md)
    w = jnp.arange(4)
    earlier = (e[:, None, :] < e[:, :, None]) | (
        (e[:, None, :] == e[:, :, None]) & (w[None, :] < w[:, None])
    )
    rank = jnp.sum(earlier, axis=2, dtype=jnp.int32)  # (c, 4): 0 the nearest, misses last
    by_rank = jnp.sum(
        jnp.where(rank[:, None, :] == w[None, :, None], code[:, None, :], 0), 2, dtype=jnp.int32
    )
    entered = jnp.sum(e < INF, axis=1, dtype=jnp.int32)
    push = jnp.concatenate([m < entered for m in (3, 2, 1, 0)])
    code = jnp.concatenate([by_rank[:, m] for m in (3, 2, 1, 0)])
    kid = jnp.where(code < 0, ~code, code)
    return push, (kid << shift) | jnp.concatenate([p] * 4), code < 0
