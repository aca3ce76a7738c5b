"""Signatures: what every node of the dense ray tree of each point of a lattice meets.

The edge term (`_edges.py`) compares neighbouring image points by their *signature*: per node of
the dense ray tree, whether it exists, the object and face it meets, and whether each of its
shadow rays is blocked. The dense tree of depth d has B^l n nodes at level l (B branches, n
points; node q of level l + 1 is branch q // (B^l) of node q mod B^l, so branch b of the node
at dense index s is at b B^l n + s), but most of them are empty: a ray that meets a diffuse
surface or nothing spawns no child. So the search visits only the live nodes, level after level
in one `lax.scan` body:

1. a level's live rays (level 0: the active primary rays), compacted into one buffer with their
   dense indices, are searched in chunks up to the last live one (a level after the first holds
   `slots` x n of them and drops the rest, and `signatures` says how many it needed);
2. what each live node met is kept in the level's rows (`Trees`), and its live children are
   compacted for the next level, each node keeping its children's rows there; a node that is
   not held (empty, or dropped) reads "none".

Most neighbours' signatures are alike, so each point also gets a *key*, the sum of its live
nodes' `hashes`, which the edge term compares first: only the segments whose ends' keys
differ are compared node by node.
"""

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import Array
from ._level import Rays, World
from ._search import Level, search_level

# Held rays a step of a level searches: the steps past the level's live rays are skipped, so
# that its time follows the live nodes, not the rays held
CHUNK = 8192


class Node(NamedTuple):
    """Nodes of the lattice's ray trees as signatures see them (a chunk's rays, or the trees'
    rows): the search's `level`, and per node the scene `object` met (-1: none) and its
    `face`."""

    level: Level
    object: Array
    face: Array


def object_of(world: World, group: Array, item: Array) -> Array:
    """Scene index (n,) of the objects of (group, item) pairs."""
    obj = jnp.zeros(group.shape, jnp.int32)
    for gi, g in enumerate(world.groups):
        obj = jnp.where(group == gi, g.object_id[jnp.clip(item, 0, g.size - 1)], obj)
    return obj


def _face_on(world: World, found, o, d, tmin) -> Array:
    """The face (n,) of its item each ray meets (`AbstractGroup.faces`); 0 where none is met."""
    mask, group, item = found
    face = jnp.zeros(o.shape[0], jnp.int32)
    for gi, g in enumerate(world.groups):
        chosen = mask & (group == gi)
        face = jnp.where(chosen, g.faces(jnp.where(chosen, item, 0), o, d, tmin), face)
    return face


def _node(world: World, rays: Rays, tmin) -> tuple[Node, Rays | None]:
    """The `Node` of a batch of rays, and their children (None: the scene spawns none)."""
    level, children, _ = search_level(world, rays, tmin)
    found = (level.hit, level.group, level.item)
    face = _face_on(world, found, rays.origin, rays.direction, tmin)
    obj = jnp.where(level.hit, object_of(world, level.group, level.item), -1)
    return Node(level, obj, face), children


def _points_first(node: Node) -> Node:
    """`node` with its per-light arrays (lights, m, ...) laid out points first, (m, lights, ...)."""
    move = lambda x: None if x is None else jnp.moveaxis(x, 1, 0)
    lv = node.level
    level = Level(lv.active, lv.hit, lv.group, lv.item, move(lv.blocked), move(lv.crossed), None)
    return node._replace(level=level)


def _empty(node: Node, size: int) -> Node:
    """`size` nodes (the trees' rows), each reading "none" (as the leaves of `node`, points
    first)."""

    empty = jax.tree.map(lambda x: jnp.zeros((size, *x.shape[1:]), x.dtype), node)
    crossed = empty.level.crossed
    if crossed is not None and crossed.dtype != jnp.bool_:  # the triangle crossed; -1: none
        empty = empty._replace(level=eqx.tree_at(lambda lv: lv.crossed, empty.level, crossed - 1))
    return empty._replace(object=empty.object - 1)


def _narrowed(world: World, node: Node) -> Node:
    """The shapes of `node` (`jax.ShapeDtypeStruct`s) as the trees keep it: its integers (groups,
    items, objects, faces and the items a shadow ray crossed, at most the largest group's size
    or the objects' count in magnitude: a mesh's facets are -1 - item, an analytic shape's
    faces a few) in the narrowest integer type that holds them; `read` gives them back as
    int32."""
    objects = len(world.slots)  # one slot per object
    bound = max([g.size for g in world.groups] + [objects, len(world.groups)]) + 1
    dtype = next(t for t in (jnp.int8, jnp.int16, jnp.int32) if bound <= jnp.iinfo(t).max)
    narrow = lambda x: jax.ShapeDtypeStruct(x.shape, dtype)
    return jax.tree.map(lambda x: narrow(x) if jnp.issubdtype(x.dtype, jnp.integer) else x, node)


def _compacted(children: Rays, dense: Array, slots: int, limit: int) -> tuple[Rays, Array, Array]:
    """The first `limit` live `children` (B m,) gathered into `slots` rays, their dense indices
    (slots,; -1: an empty slot), and how many were live."""
    (index,) = jnp.nonzero(children.active, size=slots, fill_value=0)
    count = jnp.sum(children.active, dtype=jnp.int32)
    held = jnp.arange(slots) < jnp.minimum(count, limit)
    rays = jax.tree.map(lambda x: x[index], children)
    return rays._replace(active=rays.active & held), jnp.where(held, dense[index], -1), count


class Trees(eqx.Module):
    """The ray trees of a lattice's points, stored by the nodes the search held, so that memory
    follows them, not the B^l slots of the dense tree: `rows` rows a level, level l's at
    l rows + r in `nodes` (a `Node`, its integers `_narrowed`, the per-light arrays points
    first, (levels rows, lights, ...)), level 0's row p point p's root, and each level's last
    row a node that reads "none"; in `children` ((levels - 1) rows, B), the rows in level l + 1
    of each row's children, in `spawn` order (-1: none). `points`: the points searched into
    them so far; `filled`: the rows a level after the first their batches took (a later batch
    goes after both, into the rows the first batch left as `room`). `read` gives a level's
    nodes by row; `children_of` walks from a node to a child."""

    nodes: Node
    children: Array
    points: int = eqx.field(static=True)
    rows: int = eqx.field(static=True)
    filled: int = eqx.field(static=True)


def level_count(trees: Trees) -> int:
    """How many levels `trees` hold (depth + 1)."""
    return trees.nodes.object.shape[0] // trees.rows


def _flat(trees: Trees, level: int, rows: Array) -> Array:
    """Where level `level`'s `rows` (-1: none, the level's last row) lie in the trees' arrays."""
    return level * trees.rows + jnp.where(rows < 0, trees.rows - 1, rows)


def read(trees: Trees, level: int, rows: Array) -> Node:
    """The nodes of level `level` at `rows` (any shape; -1: none), their per-light arrays'
    lights after it."""
    at = _flat(trees, level, rows)
    widened = lambda x: x.astype(jnp.int32) if jnp.issubdtype(x.dtype, jnp.integer) else x
    return jax.tree.map(lambda x: widened(x[at]), trees.nodes)


def children_of(trees: Trees, level: int, rows: Array, branch) -> Array:
    """The rows in level `level` + 1 of branch `branch` (broadcast with `rows`) of the nodes of
    level `level` at `rows` (-1: none); the last level has no children."""
    return trees.children[_flat(trees, level, rows), branch]


class _Layout(NamedTuple):
    """Where `signatures` puts things: `held` rays a level searches in chunks of `chunk`
    (a level after the first: the first `limit` of its live ones), `levels` levels of B
    `branches` each, for n points; the rays' dense slots a level `widths[l]` (B^l n); the
    trees' `rows` a level, and the first row of these points' nodes at level 0 (`first`, the
    points before them) and after it (`after`)."""

    n: int
    held: int
    limit: int
    chunk: int
    levels: int
    branches: int
    widths: list
    rows: int
    first: int
    after: int


def _search_chunk(node_of, layout: _Layout, l, rays, dense, i, state):
    """Search chunk i of level l's held `rays` (at their `dense` indices q n + p): its nodes
    into the trees' `flat` nodes (level 0: point p's row, else the ray's place in the buffer)
    and their hashes into their points' `keys`, its children into `kids` (B, held) at the
    chunk's columns, with their dense indices (`below`)."""
    flat, keys, kids, below = state
    n, chunk = layout.n, layout.chunk
    # the last chunk's start is clamped to held - chunk: it searches again some rays of the
    # chunk before, and writes what they met again, unchanged
    start = jnp.minimum(i * chunk, layout.held - chunk)
    part = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, start, chunk), rays)
    q = jax.lax.dynamic_slice_in_dim(dense, start, chunk)
    node, children = node_of(part, l)
    again = start + jnp.arange(chunk) < i * chunk
    point = jnp.where((q >= 0) & ~again, q % n, n)  # n: dropped (searched before)
    keys = keys.at[point].add(hashes(l, q // n, node), mode="drop")
    where = _row_of(layout, l, q, start + jnp.arange(chunk))
    where = jnp.where(q >= 0, where, flat.object.shape[0])  # past the end: dropped
    keep = lambda f, x: f.at[where].set(x.astype(f.dtype), mode="drop")
    flat = jax.tree.map(keep, flat, _points_first(node))
    if kids is None:
        return flat, keys, kids, below
    B = layout.branches
    put = lambda k, x: jax.lax.dynamic_update_slice_in_dim(
        k, x.reshape(B, chunk, *x.shape[1:]), start, axis=1
    )
    kids = jax.tree.map(put, kids, children)
    index = jnp.arange(B)[:, None] * jnp.asarray(layout.widths, jnp.int32)[l] + q[None, :]
    below = put(below, jnp.where(q >= 0, index, -1).astype(jnp.int32).ravel())
    return flat, keys, kids, below


def _row_of(layout: _Layout, l, dense: Array, place: Array) -> Array:
    """Where in the trees' arrays the held rays of level l (at their `dense` indices, in the
    buffer's `place`s) keep their nodes: level 0 by point, the others by place."""
    row = jnp.where(l == 0, layout.first + dense, layout.after + place)
    return l * layout.rows + row


def _search_level(node_of, layout: _Layout, carry, l):
    """Level l's held rays (the first `count` of them live), searched chunk by chunk up to the
    last chunk holding one, their nodes kept in the trees' `flat` arrays; their children
    compacted for level l + 1, and their rows there kept in `table` (a `lax.scan` body)."""
    rays, dense, count, flat, table, keys, most = carry
    kids = below = None
    if layout.levels > 1:
        kids = jax.tree.map(lambda x: jnp.zeros((layout.branches, *x.shape), x.dtype), rays)
        below = jnp.full((layout.branches, layout.held), -1, jnp.int32)
    step = lambda i, state: _search_chunk(node_of, layout, l, rays, dense, i, state)
    state = jax.lax.fori_loop(0, -(-count // layout.chunk), step, (flat, keys, kids, below))
    flat, keys, kids, below = state
    if layout.levels == 1:
        return (rays, dense, count, flat, table, keys, most), None
    flatten = lambda x: x.reshape(layout.branches * layout.held, *x.shape[2:])
    live = flatten(kids.active)
    rank = jnp.cumsum(live, dtype=jnp.int32) - 1  # a child's place in the next level's buffer
    row = jnp.where(live & (rank < layout.limit), layout.after + rank, -1)
    where = _row_of(layout, l, dense, jnp.arange(layout.held))
    # past the end (as every row of the last level, which keeps no children): dropped
    where = jnp.where(dense >= 0, where, table.shape[0])
    table = table.at[where].set(row.reshape(layout.branches, -1).T, mode="drop")
    rays, dense, count = _compacted(
        jax.tree.map(flatten, kids), flatten(below), layout.held, layout.limit
    )
    most = jnp.where(l + 1 < layout.levels, jnp.maximum(most, count), most)  # deepest's: unsearched
    return (rays, dense, jnp.minimum(count, layout.limit), flat, table, keys, most), None


def held_rows(n: int, slots: float) -> int:
    """The rays (and trees' rows) a level of n points' search holds: `slots` x n after the
    first level, at least the n of the first."""
    return max(n, max(1, math.ceil(slots * n)))


def signatures(world: World, rays: Rays, depth: int, slots: float, room: int = 0, into=None):
    """The `Trees` (depth + 1 levels at most) of the primary `rays` (n,), searching at most
    `slots` x n live rays a level after the first (the inactive primary rays: none), with rows
    for `room` points after them for a later call to fill (`into`: the trees to fill, those of
    the points before these); the points' keys (n, 3) (the sums of their live nodes'
    `hashes`); and the most live rays a searched level had, over n (at most `slots`: none
    dropped). No gradient."""
    world, rays = jax.lax.stop_gradient((world, rays))
    n = rays.active.shape[0]
    limit = max(1, math.ceil(slots * n))  # the live rays a level after the first holds
    held = held_rows(n, slots)  # the buffer: level 0 holds every point
    chunk = min(held, CHUNK)
    part = jax.tree.map(lambda x: jax.ShapeDtypeStruct((chunk, *x.shape[1:]), x.dtype), rays)
    # jit: the shapes of a chunk's nodes (here) and the chunks' calls share one trace
    node_of = jax.jit(lambda rays, l: _node(world, rays, jnp.where(l == 0, 0.0, world.eps)))

    def laid_out(rays, l):  # the nodes points first, as the trees hold them
        node, children = node_of(rays, l)
        return _points_first(node), children

    level_index = jax.ShapeDtypeStruct((), jnp.int32)
    empty, children = jax.eval_shape(laid_out, part, level_index)
    levels = 1 if children is None else depth + 1
    B = 1 if children is None else children.active.shape[0] // chunk
    if into is None:  # a "none" row a level, last
        rows = held + (held_rows(room, slots) if room else 0) + 1
        flat = _empty(_narrowed(world, empty), levels * rows)
        table = jnp.full(((levels - 1) * rows, B), -1, jnp.int32)  # the last level's: none
        first = after = 0
    else:
        rows, flat, table = into.rows, into.nodes, into.children
        first, after = into.points, into.filled
        # the "none" rows, last, stay unwritten: these points fit the room left for them
        assert not room and first + n < rows and after + held < rows, "no room for the points"
    widths = [B**l * n for l in range(levels)]
    layout = _Layout(n, held, limit, chunk, levels, B, widths, rows, first, after)
    rays, dense, count = _compacted(rays, jnp.arange(n, dtype=jnp.int32), held, n)
    keys = jnp.zeros((n, len(SEEDS) + 1), jnp.uint32)
    init = (rays, dense, count, flat, table, keys, jnp.zeros((), jnp.int32))
    level = lambda carry, l: _search_level(node_of, layout, carry, l)
    carry = jax.lax.scan(level, init, jnp.arange(levels, dtype=jnp.int32))[0]
    flat, table, keys, most = carry[3:]
    return Trees(flat, table, first + n, rows, after + held), keys, most / n


# The seeds of a key's two 32-bit halves (the golden ratio's and MurmurHash3's constants);
# the mixing function is MurmurHash3's finaliser, fmix32
SEEDS = (0x9E3779B9, 0x85EBCA6B)
# The seed of a third column that leaves out a flat mesh triangle's face: which pixels the
# edges crowd (`_edges._crowded`) follows what the rays meet, not the facets they meet it on
CROWDING = 0xC2B2AE35
CROWDING_COLUMN = len(SEEDS)  # where the keys hold it


def _mix(h: Array, field: Array) -> Array:
    """MurmurHash3's fmix32 of h ^ field (uint32, any shape)."""
    h = h ^ jax.lax.bitcast_convert_type(field.astype(jnp.int32), jnp.uint32)
    h = (h ^ (h >> 16)) * jnp.uint32(0x85EBCA6B)
    h = (h ^ (h >> 13)) * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def hashes(level: int, slot: Array, node: Node) -> Array:
    """Hashes (m, 3) uint32 of m nodes of `level` (a `Node` of the search's layout) at tree
    slots `slot` (m,): of the level and slot, and of what each met (object, face, and where it
    met one, its shadow rays' blocked and crossed); 0 for the nodes not live. A point's key is
    their sum (mod 2^32) over its tree: the first two columns, with two seeds; the third
    (`CROWDING`) leaves out the faces of a mesh's flat triangles (those < 0)."""
    lv, met = node.level, node.object >= 0
    shadows = []
    if lv.blocked is not None:
        shadows += [jnp.where(met, b, False) for b in lv.blocked]
    if lv.crossed is not None:  # one field a see-through object (or a triangle crossed)
        shadows += [jnp.where(met, c, 0) for crossed in lv.crossed for c in crossed.T]
    face = jnp.where(met, node.face, 0)
    columns = [(seed, face) for seed in SEEDS] + [(CROWDING, jnp.maximum(face, 0))]
    keys = []
    for seed, hashed_face in columns:
        h = _mix(jnp.full(slot.shape, seed, jnp.uint32), jnp.asarray(level))
        for field in [slot, node.object, hashed_face, *shadows]:
            h = _mix(h, field)
        keys.append(jnp.where(lv.active, h, jnp.uint32(0)))
    return jnp.stack(keys, axis=-1)
