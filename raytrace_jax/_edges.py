"""Edge-aware gradients: the boundary term that plain AD of a sampled image misses.

A pixel is the integral of the radiance f over its area. Its derivative in a parameter theta is the
integral of df/dtheta, which plain AD of the stratified samples estimates, plus, along every curve
where f jumps, the integral of (f+ - f-) v dl with v the curve's normal speed (the Reynolds
transport theorem; Li et al. 2018). In a Whitted tracer each sample's ray tree is a fixed function
of its image point, so every edge, seen directly or through any chain of mirrors and glass, is a
curve in the image plane where the *signature* of a sample changes: what each node of its ray tree
meets (object and face) and whether each of its shadow rays is blocked. Here (docs/edges.md):

1. the signature of every point of a lattice over the image, with a border of one point, and of
   a finer lattice in each pixel where segments whose ends differ crowd (`_signatures.py`,
   `_lattice`);
2. neighbours whose signatures first differ at one node, its ancestors alike, are a crossing of
   one edge with that lattice segment (`_crossings`); only the segments whose ends' keys (a hash
   of each point's signature, `_signatures.hashes`) differ are compared node by node;
3. an edge function h(x, theta), smooth across the edge, 0 on it and > 0 on the first point's
   side: the margin of an object whose outline it is, a depth difference, a face edge, Snell's
   discriminant (total internal reflection), or a blocker's margin along the shadow ray; all on
   the node's ray *rebuilt differentiably* from the image point through the recorded chain of
   reflections and refractions (`_edge_values`);
4. its root on the segment (`_root`), the colours just either side of it, and per crossing
   dI/dtheta += s (f+ - f-) (dh/dtheta) / (|dh/dx| + |dh/dy|): the curve's length per lattice
   crossing is s / (|n_x| + |n_y|) for spacing s and unit normal n = grad h / |grad h|, and its
   normal speed is (dh/dtheta) / |grad h| (`edge_term`).

The camera's frame (fov, aspect, view and up directions) moves every edge at once and none
against another: `_warp.py` differentiates it apart, by the divergence theorem.
"""

import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array
from ._intersect import closest, hit_on
from ._level import Rays, World, primary, relative_index, spawn, surface, world_of
from ._math import safe_div, safe_normalize, snell_discriminant
from ._replay import replay
from ._search import search
from ._shading import shadow_ray
from ._signatures import (
    CROWDING_COLUMN,
    Trees,
    children_of,
    level_count,
    object_of,
    read,
    signatures,
)

# What an edge function measures (the columns of `_edge_values`)
OUTLINE_A, OUTLINE_B, DEPTH, FACE, TIR, SHADOW = range(6)
KINDS = 6
# Where the colours either side of an edge are taken: this fraction of a segment from its root
SIDE = 0.02
# Crossings a step resolves: the steps past a round's crossings are skipped, so that its time
# follows the crossings found, not the slots held
CHUNK = 4096
# Segments whose ends' keys differ that a step compares node by node
SEGMENTS = 1024
# A root is an edge of its function where h's slope along the segment there is at least this
# fraction of h's change over the segment (h(a) - h(b) > 0); below it, h jumps in the bracket
SMOOTH = 1e-3


class EdgeGradients(NamedTuple):
    """The settings of `render(..., gradients=EdgeGradients(...))` (`gradients="edges"` takes
    these defaults).

    - `spp`: lattice points per pixel that look for edges (a perfect square; the spacing is
      1 / sqrt(spp) pixels): edges closer than that to each other may be missed.
    - `capacity`: crossings held, as a fraction of the lattice points, in whole chunks of
      CHUNK where there are more (more are retried).
    - `iterations`: root-finding steps per crossing (each pair halves the bracket at least).
    - `rounds`: searches per segment: each after the first looks for another edge between
      the last one found and the segment's far end (edges closer than the lattice spacing,
      as near a refracting rim).
    - `refine`: lattice points per pixel (a perfect square) in the pixels where crossings
      crowd, found on the first lattice: a refracting rim compresses the edges seen through
      it below any uniform spacing (docs/edges.md). At most `spp`: no refinement. None: a
      spacing of about 1/1024 of the image's larger side, at most 1024 points a pixel (1024
      up to 32 pixels a side, 256 at 64, 64 at 128), none where that is not at least twice as
      fine as `spp`'s (above 128 pixels a side at `spp=16`): the rims' compressed edges keep
      their size in the image, not in pixels.
    - `crowded`: how many pixels are refined, per pixel of the image's width + height (the
      edges' length grows with the image's side, not its area): those with the most crossing
      segments. The default, 1, refines 32 pixels at 16x16 (1/8 of them), 128 at 64x64.
    - `warp`: the camera frame's term (`_warp.py`) samples the image at warp^2 points on each
      pixel side and warp^2 inside each pixel: the derivative in the fov, aspect, view and up
      directions by the divergence theorem, from the image's values only. 0: the frame's
      derivative comes from plain AD and the edges instead.
    - `trees`: live rays a level of the lattice points' ray trees, and of the colours either
      side of each crossing, holds after the first, as a fraction of the points: the searches
      visit only those. More are retried outside transformations and raise under them, as
      with `capacity`.
    """

    spp: int = 16
    capacity: float = 0.5
    iterations: int = 12
    rounds: int = 2
    refine: int | None = None
    crowded: float = 1.0
    warp: int = 6
    trees: float = 2.5


def _grid(camera, k: int) -> tuple[np.ndarray, tuple[int, int]]:
    """The image points (n, 2) of k x k stratified samples per pixel and a border of one point,
    in pixel units (x right, y up from the image's bottom edge), row by row; (rows, columns)."""
    shift = 0.0 if camera.sampling == "corner" else 0.5
    cols, rows = camera.width * k + 2, camera.height * k + 2
    gx, gy = np.meshgrid((np.arange(cols) - 1 + shift) / k, (np.arange(rows) - 1 + shift) / k)
    return np.stack([gx.ravel(), gy.ravel()], axis=-1), (rows, cols)


def refinement(camera, edges: EdgeGradients) -> int:
    """The refined lattice's points per pixel (a perfect square; at most `edges.spp`: none)."""
    if edges.refine is not None:
        return edges.refine
    side = min(32, 1024 // max(camera.width, camera.height))  # strata along a pixel's side
    return side * side if side >= 2 * math.isqrt(edges.spp) else 1


def refined_pixels(camera, edges: EdgeGradients) -> int:
    """How many pixels get the finer lattice (0: none)."""
    if refinement(camera, edges) <= edges.spp or edges.crowded <= 0:
        return 0
    n = camera.width * camera.height
    return min(n, max(1, math.ceil(edges.crowded * (camera.width + camera.height))))


def crossing_slots(camera, edges: EdgeGradients) -> int:
    """Crossings a round holds: `edges.capacity` times the lattice's points, refined ones too,
    in whole chunks of CHUNK where there are more."""
    k, m = math.isqrt(edges.spp), math.isqrt(refinement(camera, edges))
    points = (camera.width * k + 2) * (camera.height * k + 2)
    points += refined_pixels(camera, edges) * (m + 2) ** 2
    slots = max(1, math.ceil(edges.capacity * points))
    return slots if slots <= CHUNK else -(-slots // CHUNK) * CHUNK


def camera_rays(camera, xy: Array) -> tuple[Array, Array]:
    """The primary rays (origins, unit directions; (n, 3)) through image points xy (n, 2)."""
    look, u, v = camera.frame()
    x = xy[:, :1] / camera.width - 0.5
    y = xy[:, 1:] / camera.height - 0.5
    d = safe_normalize(look + x * u + y * v)
    return jnp.broadcast_to(camera.position, d.shape), d


def _segments(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """The lattice's horizontal then vertical neighbour pairs (first point, second point)."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    a = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    b = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    return a, b


class Crossings(eqx.Module):
    """Lattice segments (a, b) whose signatures first differ at one node (C,) each: at which
    `level` and `node` of the tree (node q of level l: branch q // B^(l-1) of node q mod B^(l-1)),
    for the node's own hit (`light` -1) or one light's shadow ray; and per level of a's tree
    (C, levels) the `group`, `item`, `hit`, `face` its chain of ancestors met, with b's at the
    crossing's node (`*_b`, (C,)); for a shadow crossing, whether a's shadow ray meets an
    object (`blocked_a`: one that blocks, or one that lets light through). No gradient."""

    valid: Array
    a: Array
    b: Array
    level: Array
    node: Array
    light: Array
    group: Array
    item: Array
    hit: Array
    face: Array
    group_b: Array
    item_b: Array
    hit_b: Array
    face_b: Array
    active_differs: Array
    blocked_a: Array
    count: Array


def _first_differences(a_trees: Trees, b_trees: Trees, seg_a, seg_b, branches: int):
    """Candidate crossings of the segments from points seg_a of the trees `a_trees` to points
    seg_b of `b_trees`: per level, a mask (nodes, segments) of the nodes whose signatures
    first differ along each segment (ancestors alike) for the node's own hit, then one per
    light for its shadow ray (the node's hit alike); and each mask's (level, light)."""
    masks, meta = [], []
    alike = jnp.ones((1, seg_a.shape[0]), bool)  # the ancestors of each node agree
    rows_a, rows_b = seg_a[None, :], seg_b[None, :]  # the nodes' rows (level l: B^l, segments)
    levels = level_count(a_trees)
    for l in range(levels):
        node, other = read(a_trees, l, rows_a), read(b_trees, l, rows_b)
        same = (
            (node.level.active == other.level.active)
            & (node.object == other.object)
            & ((node.face == other.face) | (node.object < 0))
        )
        masks.append(alike & ~same)
        meta.append((l, -1))
        if node.level.blocked is not None:
            for j in range(node.level.blocked.shape[-1]):
                differs = node.level.blocked[..., j] != other.level.blocked[..., j]
                if node.level.crossed is not None:
                    crossed = node.level.crossed[..., j, :] != other.level.crossed[..., j, :]
                    differs = differs | jnp.any(crossed, axis=-1)
                masks.append(alike & same & (node.object >= 0) & differs)
                meta.append((l, j))
        alike = jnp.tile(alike & same, (branches, 1))
        if l + 1 < levels:  # slot b B^l + q of level l + 1: branch b of slot q
            down = lambda trees, rows: jnp.concatenate(
                [children_of(trees, l, rows, b) for b in range(branches)]
            )
            rows_a, rows_b = down(a_trees, rows_a), down(b_trees, rows_b)
    return masks, meta


class Pairs(NamedTuple):
    """Segments (S,) to search for crossings: from the points `a` of the trees `a_trees` (and
    their keys `a_keys`, `signatures`) to the points `b` of `b_trees` (`b_keys`)."""

    a_trees: Trees
    a_keys: Array
    a: Array
    b_trees: Trees
    b_keys: Array
    b: Array


def _crossings(pairs: Pairs, branches: int, capacity: int) -> Crossings:
    """The first differing nodes (`_first_differences`) of the segments `pairs` whose ends'
    keys differ, compacted into `capacity` slots (`_crossing_columns`), with what both ends'
    rays meet at the node and its ancestors."""
    (level, light, node, seg), found, count = _crossing_columns(pairs, branches, capacity)
    a, b = jnp.asarray(pairs.a, jnp.int32)[seg], jnp.asarray(pairs.b, jnp.int32)[seg]
    columns = {k: [] for k in ("group", "item", "hit", "face")}
    at_b = {k: [] for k in ("group", "item", "hit", "face", "active")}
    active_a, blocked_a = [], []
    levels = level_count(pairs.a_trees)
    rows_a, rows_b = a, b  # the rows of the node's ancestor at level l (deeper: unused)
    for l in range(levels):
        nd, other = read(pairs.a_trees, l, rows_a), read(pairs.b_trees, l, rows_b)
        if l + 1 < levels:
            branch = (node // branches**l) % branches
            rows_a = children_of(pairs.a_trees, l, rows_a, branch)
            rows_b = children_of(pairs.b_trees, l, rows_b, branch)
        lev, lev_b = nd.level, other.level
        for key in ("group", "item", "hit"):
            columns[key].append(getattr(lev, key))
            at_b[key].append(getattr(lev_b, key))
        columns["face"].append(nd.face)
        at_b["face"].append(other.face)
        active_a.append(lev.active)
        at_b["active"].append(lev_b.active)
        if lev.blocked is not None:  # a's shadow ray meets an object that blocks or tints it
            of_light = lambda x: x[jnp.arange(capacity), jnp.maximum(light, 0)]
            shadowed = of_light(lev.blocked)
            if lev.crossed is not None:
                shadowed = shadowed | jnp.any(of_light(lev.crosses()), axis=-1)
            blocked_a.append(shadowed)
    pick = lambda xs: jnp.take_along_axis(jnp.stack(xs, 1), level[:, None], axis=1)[:, 0]
    stack = lambda xs: jnp.stack(xs, axis=1)
    return Crossings(
        valid=jnp.arange(capacity) < found,
        a=a,
        b=b,
        level=level,
        node=node,
        light=light,
        **{k: stack(v) for k, v in columns.items()},
        group_b=pick(at_b["group"]),
        item_b=pick(at_b["item"]),
        hit_b=pick(at_b["hit"]),
        face_b=pick(at_b["face"]),
        active_differs=pick(active_a) != pick(at_b["active"]),
        blocked_a=pick(blocked_a) if blocked_a else jnp.zeros(capacity, bool),
        count=count,
    )


def _crossing_columns(pairs: Pairs, branches: int, capacity: int):
    """The (level, light, node, segment) columns (capacity,) of the first differing nodes of
    the segments whose ends' keys differ (those segments compared SEGMENTS at a time, up to the
    last one: alike ends have no crossing), how many were found, and how many there are (more
    than `capacity`: an overflow)."""
    seg_a, seg_b = jnp.asarray(pairs.a, jnp.int32), jnp.asarray(pairs.b, jnp.int32)
    key = slice(0, CROWDING_COLUMN)  # the 64-bit key
    differs = jnp.any(pairs.a_keys[seg_a, key] != pairs.b_keys[seg_b, key], axis=-1)
    total, S = jnp.sum(differs, dtype=jnp.int32), seg_a.shape[0]
    k = min(S, SEGMENTS)
    held = -(-min(S, capacity) // k) * k  # each differing segment holds a crossing at least
    (compared,) = jnp.nonzero(differs, size=held, fill_value=0)

    def step(i, state):
        """The crossings (level, light, node, segment) of the segments compared[i k: (i + 1) k]
        into `columns` (capacity, 4) after the `found` before."""
        columns, found = state
        seg = jax.lax.dynamic_slice_in_dim(compared, i * k, k).astype(jnp.int32)
        real = i * k + jnp.arange(k) < total
        differences = _first_differences(
            pairs.a_trees, pairs.b_trees, seg_a[seg], seg_b[seg], branches
        )
        flat = jnp.concatenate([(mask & real).ravel() for mask in differences[0]])
        at = jnp.where(flat, found + jnp.cumsum(flat, dtype=jnp.int32) - 1, capacity)
        values = []
        for mask, (l, j) in zip(*differences):
            node = jax.lax.broadcasted_iota(jnp.int32, mask.shape, 0)
            fixed = lambda v: jnp.full(mask.shape, v, jnp.int32)
            segment = jnp.broadcast_to(seg, mask.shape)
            values.append(jnp.stack([fixed(l), fixed(j), node, segment], -1).reshape(-1, 4))
        columns = columns.at[at].set(jnp.concatenate(values), mode="drop")
        return columns, found + jnp.sum(flat, dtype=jnp.int32)

    steps = -(-jnp.minimum(total, held) // k)
    init = (jnp.zeros((capacity, 4), jnp.int32), jnp.zeros((), jnp.int32))
    columns, found = jax.lax.fori_loop(0, steps, step, init)
    return columns.T, found, jnp.maximum(found, total)  # more than held: an overflow


def dense_branches(world: World) -> int:
    """Children per ray in the dense tree: one per branch the scene compiles (at least 1)."""
    return max(1, int(world.features.reflection) + int(world.features.refraction))


def _chain(world: World, camera, xy: Array, cr: Crossings, levels: int):
    """The rays, hits and surfaces (stacked: (levels, C, ...)) of the chain of a's ancestors,
    rebuilt from the image points xy (C, 2): differentiable in the scene and the camera. One
    `lax.scan` body for every level, as in the replay."""
    o, d = camera_rays(camera, xy)
    C = o.shape[0]
    ones = jnp.ones_like(o)
    rays = Rays(o, d, ones, ones, jnp.zeros(C, jnp.int32), jnp.ones(C, bool))
    B = dense_branches(world)
    power = B ** jnp.arange(levels)
    branch = (cr.node[None] % (power * B)[:, None]) // power[:, None]  # (levels, C)

    def step(rays, xs):
        l, found, branch = xs
        tmin = jnp.where(l > 0, world.eps, 0.0)
        hit = hit_on(world.groups, found, rays.origin, rays.direction, tmin, world.barycentrics)
        s = surface(world, rays, hit)
        children, _ = spawn(world, rays, hit, s)
        if children is not None:
            rays_next = jax.tree.map(lambda x: x[branch * C + jnp.arange(C)], children)
        else:
            rays_next = rays
        return rays_next, (rays, hit, s)

    found = (cr.hit.T, cr.group.T, cr.item.T)
    return jax.lax.scan(step, rays, (jnp.arange(levels), found, branch))[1]


def _on_items(world: World, edge_function, group, item, o, d, *extra):
    """`edge_function(group)` (a kind's function and its params getter) (C,) on each line's
    item (`group`, `item`), in the item's object space (world space for triangles), and where
    the kind has it."""
    value = jnp.zeros(o.shape[0], o.dtype)
    known = jnp.zeros(o.shape[0], bool)
    for gi, g in enumerate(world.groups):
        function, params_of = edge_function(g)
        if function is None:
            continue
        chosen = group == gi
        it = jnp.where(chosen, item, 0)
        params = params_of(it)
        local_o, local_d = g.item_rays(it, o, d)
        value = jnp.where(chosen, jax.vmap(function)(params, local_o, local_d, *extra), value)
        known = known | chosen
    return value, known


def _margin_on(world: World, group, item, o, d) -> tuple[Array, Array]:
    """The outline margin (C,) of each line's item, and whether its kind has one."""
    return _on_items(world, lambda g: (g.shape.margin, g.outline_params), group, item, o, d)


def _face_edge_on(world: World, group, item, o, d, fa, fb) -> tuple[Array, Array]:
    """`face_edge` (C,) between faces fa and fb of each line's item, and whether it has one."""
    return _on_items(world, lambda g: (g.shape.face_edge, g.item_params), group, item, o, d, fa, fb)


def _edge_values(world: World, camera, xy: Array, cr: Crossings, blocker, levels: int):
    """Every candidate edge function (C, KINDS) at image points xy (C, 2) along a's chain, and
    where each is defined (C, KINDS); `blocker` from `_blockers` (None without lights)."""
    chain = _chain(world, camera, xy, cr, levels)
    rays, hit, s = _node_of(chain, cr.level)
    up_rays, up_hit, up_s = _node_of(chain, jnp.maximum(cr.level - 1, 0))
    at = lambda x: jnp.take_along_axis(x, cr.level[:, None], axis=1)[:, 0]
    group_a, item_a, hit_a = at(cr.group), at(cr.item), at(cr.hit)
    o, d = rays.origin, rays.direction
    outline_a, known_a = _margin_on(world, group_a, item_a, o, d)
    outline_b, known_b = _margin_on(world, cr.group_b, cr.item_b, o, d)
    tmin = jnp.where(cr.level > 0, world.eps, 0.0)
    t_b = hit_on(world.groups, (cr.hit_b, cr.group_b, cr.item_b), o, d, tmin).t
    # both items lie ahead on the ray (a mesh's outline is > 0 where its neighbours do)
    both = hit_a & cr.hit_b & (outline_a > 0) & (outline_b > 0) & (hit.t > tmin) & (t_b > tmin)
    face, known_face = _face_edge_on(world, group_a, item_a, o, d, at(cr.face), cr.face_b)
    # total internal reflection: Snell's discriminant at the parent of the refracted node
    eta = relative_index(up_rays.direction, up_hit.normal, up_s.material.index)[1]
    tir = snell_discriminant(up_rays.direction, up_s.normal, eta)
    values = [outline_a, outline_b, t_b - hit.t, face, tir]
    known = [known_a & hit_a, known_b & cr.hit_b, both, known_face & hit_a, cr.level > 0]
    if blocker is None:
        values.append(jnp.zeros_like(tir))
        known.append(jnp.zeros_like(hit_a))
    else:
        light = jax.tree.map(lambda x: x[jnp.maximum(cr.light, 0)], world.lights)
        so, sd, _ = jax.vmap(lambda lt, p, n: _shadow(lt, p, n, world.eps))(light, s.p, s.normal)
        shadow, known_s = _margin_on(world, blocker[0], blocker[1], so, sd)
        values.append(shadow)
        known.append(known_s & blocker[2])
    return jnp.stack(values, 1), jnp.stack(known, 1)


def _shadow(light, p, n, eps):
    return jax.tree.map(lambda x: x[0], shadow_ray(light, p[None], n[None], eps))


def _node_of(chain, level):
    """The rays, hits and surfaces of a stacked chain at each crossing's `level` (C,)."""
    return jax.tree.map(lambda x: x[level, jnp.arange(level.shape[0])], chain)


def _blockers(world: World, camera, xy: Array, cr: Crossings, levels: int):
    """For shadow crossings: the item (group, item) that blocks the shadow ray at the blocked
    end of each segment (xy: that end's image point), and whether there is one other than the
    node's own object (an object's shadow on itself ends at its terminator, where Phong shading
    is continuous: no term). No gradient."""
    world, camera, xy = jax.lax.stop_gradient((world, camera, xy))
    rays, hit, s = _node_of(_chain(world, camera, xy, cr, levels), cr.level)
    light = jax.tree.map(lambda x: x[jnp.maximum(cr.light, 0)], world.lights)
    o, d, tmax = jax.vmap(lambda lt, p, n: _shadow(lt, p, n, world.eps))(light, s.p, s.normal)
    found = closest(world.groups, o, d, world.eps)
    t = hit_on(world.groups, found, o, d, world.eps).t
    other = object_of(world, found[1], found[2]) != hit.object_id
    return found[1], found[2], found[0] & (t < tmax) & other & (cr.light >= 0)


def _choose(world: World, cr: Crossings, at_a, at_b) -> tuple[Array, Array, Array]:
    """Which edge function each crossing follows (C,), the sign that makes it > 0 on a's side,
    and whether it is a crossing: the function must change sign along the segment. For the
    node's own hit: Snell's where a refracted ray appears, a face edge within one object, else
    the outline of a's object, of b's, or their depth order, the first that changes sign."""
    (va, ka), (vb, kb) = at_a, at_b
    flips = ka & kb & (jnp.sign(va) * jnp.sign(vb) < 0)
    at = lambda x: jnp.take_along_axis(x, cr.level[:, None], axis=1)[:, 0]
    same = at(cr.hit) & cr.hit_b
    same = same & (
        object_of(world, at(cr.group), at(cr.item)) == object_of(world, cr.group_b, cr.item_b)
    )
    first = jnp.where(
        flips[:, OUTLINE_A], OUTLINE_A, jnp.where(flips[:, OUTLINE_B], OUTLINE_B, DEPTH)
    )
    # a face edge where the kind has one (a flat mesh's facets: their triangles' own outlines)
    kind = jnp.where(same & (at(cr.face) != cr.face_b) & ka[:, FACE], FACE, first)
    kind = jnp.where(cr.active_differs, TIR, kind)
    kind = jnp.where(cr.light >= 0, SHADOW, kind)
    take = lambda x: jnp.take_along_axis(x, kind[:, None], axis=1)[:, 0]
    return kind, jnp.sign(take(va)), cr.valid & take(flips)


def _twice(blocker):
    return None if blocker is None else tuple(jnp.concatenate([x, x]) for x in blocker)


def _root(h, h_lo, h_hi, iterations: int) -> Array:
    """The root (C,) of h on [0, 1], h(0) > 0 > h(1): secant steps alternating with bisections
    (each pair at least halves the bracket), then the secant root of the final bracket."""
    zero = jnp.zeros_like(h_lo)

    def step(i, state):
        lo, hi, f_lo, f_hi = state
        secant = lo + (hi - lo) * safe_div(f_lo, f_lo - f_hi, 0.5)
        u = jnp.where((i % 2 == 0) & jnp.isfinite(secant), secant, 0.5 * (lo + hi))
        u = jnp.clip(u, lo, hi)
        f = h(u)
        pos = f > 0
        return (
            jnp.where(pos, u, lo),
            jnp.where(pos, hi, u),
            jnp.where(pos, f, f_lo),
            jnp.where(pos, f_hi, f),
        )

    lo, hi, f_lo, f_hi = jax.lax.fori_loop(0, iterations, step, (zero, zero + 1, h_lo, h_hi))
    root = lo + (hi - lo) * safe_div(f_lo, f_lo - f_hi, 0.5)
    return jnp.where(jnp.isfinite(root), jnp.clip(root, lo, hi), 0.5 * (lo + hi))


def colours_held(world: World, camera, xy: Array, depth: int, capacity: float, active=None):
    """The colours (n, 3) of the samples at image points xy (n, 2) where `active` (n,; None:
    all), no gradient, through a ray buffer of `capacity` x n slots a level; and the rays a
    level needed, over n (more than `capacity`: some were dropped)."""
    o, d = camera_rays(camera, xy)
    rays = primary(o, d, jnp.arange(xy.shape[0]), active)
    record = search(world, rays, depth, capacity, camera.position)  # rays leave the eye
    return replay(world, rays, record, xy.shape[0]), record.needed / record.size


class EdgeFunction(eqx.Module):
    """The edge function h of each crossing (no gradient in its fields): which candidate of
    `_edge_values` it is (`kind`, (C,)) and the `sign` (C,) that makes it positive on a's side."""

    crossings: Crossings
    blocker: tuple | None
    kind: Array
    sign: Array
    levels: int = eqx.field(static=True)

    def __call__(self, world: World, camera, x: Array) -> Array:
        """h (C,) at image points x (C, 2): differentiable in the world and the camera."""
        return _edge_function(self, world, camera, x)


@jax.jit  # h's calls of one shape (the root's steps, its slopes, the term) share one trace
def _edge_function(h: EdgeFunction, world: World, camera, x: Array) -> Array:
    values = _edge_values(world, camera, x, h.crossings, h.blocker, h.levels)[0]
    return h.sign * jnp.take_along_axis(values, h.kind[:, None], axis=1)[:, 0]


class Edges(eqx.Module):
    """The edges a lattice found (no gradient), per crossing (C,): its edge function `h`, the
    point `x` (C, 2) on the edge, the `weight` (C, 3) of its derivative, s (f+ - f-) /
    (|h_x| + |h_y|) (0 where it counts for no pixel), its `pixel`, and the `count` of
    crossings the lattice had."""

    h: EdgeFunction
    x: Array
    weight: Array
    pixel: Array
    count: Array


class Lattice(NamedTuple):
    """Image points `xy` (n, 2) and their signatures' `trees`; per point the `spacing` of its
    lattice and the pixel it refines (`owner`, -1 for the first lattice): a segment's crossings
    take its far end's, the one point of it every round keeps; which pixels (H W,) are
    `refined`, where the first lattice's crossings count for nothing; and the live rays its
    signatures `needed` a level, over its points; the points' keys (n, 3) (`signatures`)."""

    xy: Array
    trees: Trees
    keys: Array
    spacing: Array
    owner: Array
    refined: Array
    needed: Array


class Ends(NamedTuple):
    """The segments of a round's crossings (C,): the image points of their first and far ends
    `a`, `b` (C, 2), and the far end's lattice `spacing` (C,), `owner` (C,) and index in the
    lattice `far` (C,), which every later round keeps."""

    a: Array
    b: Array
    spacing: Array
    owner: Array
    far: Array


def find_edges(scene, options, edges: EdgeGradients) -> tuple[Edges, Array]:
    """Steps 1-4 of the module docstring on `scene` (taken without gradient): the search side
    of the term, as `_search.search` is of the image. Each of `edges.rounds` after the first
    looks for further edges between each crossing found and its segment's far end. The rounds
    are one `lax.scan` body: the `Edges`' leaves are stacked, (rounds, C, ...); with them, per
    round (rounds,), the live rays a level its lattice's signatures and its colours needed,
    over their points (more than `edges.trees`: some were dropped)."""
    scene = jax.lax.stop_gradient(scene)
    cam = scene.camera
    world = world_of(scene, options.features, options.threshold, options.accelerate)
    B, C = dense_branches(world), crossing_slots(cam, edges)

    def signatures_at(xy, room=0, into=None, active=None):
        o, d = camera_rays(cam, xy)
        rays = primary(o, d, jnp.arange(xy.shape[0]), active)
        return signatures(world, rays, options.depth, edges.trees, room, into)

    lat, seg_a, seg_b = _lattice(world, cam, edges, signatures_at)
    cr = _crossings(Pairs(lat.trees, lat.keys, seg_a, lat.trees, lat.keys, seg_b), B, C)
    far_end = lambda cr: (lat.xy[cr.b], lat.spacing[cr.b], lat.owner[cr.b], cr.b)
    ends = Ends(lat.xy[cr.a], *far_end(cr))

    def further(beyond, ends, valid):
        """The crossings of the segments from just beyond each crossing to its far end; where
        there is none (`valid` false, packed last), beyond is the far end: its tree is not
        searched and its key is the far end's."""
        trees, keys, needed = signatures_at(beyond, active=valid)
        keys = jnp.where(valid[:, None], keys, lat.keys[ends.far])
        pairs = Pairs(trees, keys, np.arange(C), lat.trees, lat.keys, ends.far)
        cr = _crossings(pairs, B, C)
        ends = Ends(beyond[cr.a], *far_end(cr))
        return cr, ends, needed

    def one_round(carry, r):
        cr, ends, needed = carry
        resolve = functools.partial(_on_segments, world, cam, edges, options.depth, lat.refined)
        found, beyond, held = _in_chunks(resolve, cr, ends)
        if edges.rounds > 1:  # a cond: the last round skips it
            next_round = lambda: further(beyond, ends, cr.valid)
            carry = jax.lax.cond(r + 1 < edges.rounds, next_round, lambda: carry)
        return carry, (found, jnp.maximum(needed, held))

    init = (cr, ends, lat.needed)
    return jax.lax.scan(one_round, init, jnp.arange(edges.rounds))[1]


def _lattice(world: World, cam, edges: EdgeGradients, signatures):
    """The lattice of `edges.spp` points per pixel, joined by one of `edges.refine` points per
    pixel in each crowded pixel (`_crowded`), with its border of one point in the neighbours so
    that its segments cover the whole pixel; and the segments (a, b) of both."""
    k, m = math.isqrt(edges.spp), math.isqrt(refinement(cam, edges))
    grid, (rows, cols) = _grid(cam, k)
    seg_a, seg_b = _segments(rows, cols)
    xy = jnp.asarray(grid, cam.position.dtype)
    n, n_pixels, count = xy.shape[0], cam.width * cam.height, refined_pixels(cam, edges)
    side = m + 2  # a refined pixel's lattice's side, its border included
    trees, keys, needed = signatures(xy, count * side * side)  # room for the refined points
    spacing, owner = jnp.full(n, 1.0 / k, xy.dtype), jnp.full(n, -1, jnp.int32)
    if not count:
        lat = Lattice(xy, trees, keys, spacing, owner, jnp.zeros(n_pixels, bool), needed)
        return lat, seg_a, seg_b
    differs = keys[seg_a, CROWDING_COLUMN] != keys[seg_b, CROWDING_COLUMN]  # facets left out
    pixels = _crowded(cam, differs, grid, seg_a, seg_b, count)
    local = _pixel_grid(m)
    corner = jnp.stack([pixels % cam.width, cam.height - 1 - pixels // cam.width], -1)
    fine = (corner[:, None, :].astype(xy.dtype) + jnp.asarray(local, xy.dtype)).reshape(-1, 2)
    sub_a, sub_b = _segments(side, side)
    start = side * side * np.arange(count)[:, None]  # in the fine points
    fine_a, fine_b = (start + sub_a).ravel(), (start + sub_b).ravel()
    trees, more_keys, more_needed = signatures(fine, 0, trees)
    lat = Lattice(
        jnp.concatenate([xy, fine]),
        trees,
        jnp.concatenate([keys, more_keys]),
        jnp.concatenate([spacing, jnp.full(fine.shape[0], 1.0 / m, xy.dtype)]),
        jnp.concatenate([owner, jnp.repeat(pixels, side * side)]),
        jnp.zeros(n_pixels, bool).at[pixels].set(True),
        jnp.maximum(needed, more_needed),
    )
    seg_a, seg_b = np.concatenate([seg_a, n + fine_a]), np.concatenate([seg_b, n + fine_b])
    return lat, seg_a, seg_b


def _pixel_of(cam, x: Array) -> tuple[Array, Array]:
    """The pixel (n,) of image points x (n, 2) (row-major, row 0 at the top; clipped into the
    image), and whether x lies in the image (n,)."""
    inside = (x[:, 0] >= 0) & (x[:, 0] < cam.width) & (x[:, 1] >= 0) & (x[:, 1] < cam.height)
    col = jnp.clip(jnp.floor(x[:, 0]), 0, cam.width - 1).astype(jnp.int32)
    row = jnp.clip(cam.height - 1 - jnp.floor(x[:, 1]), 0, cam.height - 1).astype(jnp.int32)
    return row * cam.width + col, inside


def _pixel_grid(m: int) -> np.ndarray:
    """The points ((m + 2)^2, 2) of m x m strata of the unit pixel and a border of one point,
    row by row."""
    u = (np.arange(m + 2) - 0.5) / m
    gx, gy = np.meshgrid(u, u)
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


def _crowded(cam, differs: Array, grid: np.ndarray, seg_a, seg_b, count: int) -> Array:
    """The `count` pixels (count,) (row-major indices, row 0 at the top) that the most segments
    whose signatures differ (`differs`, per segment) cross: each counts for the pixel of its
    midpoint."""
    pixel, inside = _pixel_of(cam, jnp.asarray(0.5 * (grid[seg_a] + grid[seg_b])))
    pixel = jnp.where(inside, pixel, cam.width * cam.height)  # outside: dropped
    crossed = jnp.zeros(cam.width * cam.height).at[pixel].add(differs, mode="drop")
    return jax.lax.top_k(crossed, count)[1].astype(jnp.int32)


def _on_segments(world, cam, edges, depth, refined, cr: Crossings, ends: Ends):
    """The crossings `cr` of the segments `ends` resolved into `Edges`, and for a further
    round, the point just beyond each crossing (its segment's far end where there is none),
    and the rays a level of its colours needed, over their points; `refined` (H W,) marks the
    pixels where only refined lattices' crossings count."""
    levels, capacity = cr.group.shape[1], cr.valid.shape[0]
    xa, xb = ends.a, ends.b
    blocker = None
    if world.lights is not None and not world.shadows_searched_in_replay:
        blocked_end = jnp.where(cr.blocked_a[:, None], xa, xb)
        blocker = _blockers(world, cam, blocked_end, cr, levels)
    twice = jax.tree.map(lambda x: jnp.concatenate([x, x]) if x.ndim else x, cr)  # a, b at once
    both = _edge_values(world, cam, jnp.concatenate([xa, xb]), twice, _twice(blocker), levels)
    at_a = jax.tree.map(lambda x: x[:capacity], both)
    at_b = jax.tree.map(lambda x: x[capacity:], both)
    kind, sign, valid = _choose(world, cr, at_a, at_b)
    h = EdgeFunction(cr, blocker, kind, sign, levels)
    pick = lambda values: sign * jnp.take_along_axis(values[0], kind[:, None], axis=1)[:, 0]
    along = lambda u: xa + u[:, None] * (xb - xa)
    h_a, h_b = pick(at_a), pick(at_b)
    root = _root(lambda u: h(world, cam, along(u)), h_a, h_b, edges.iterations)
    # the colours either side, SIDE of the segment away: the bracket's ends are as close to the
    # edge as rounding allows, where the renderer's own tests may fall either way
    sides = [along(jnp.maximum(root - SIDE, 0.0)), along(jnp.minimum(root + SIDE, 1.0))]
    colours, needed = colours_held(
        world, cam, jnp.concatenate(sides), depth, edges.trees, jnp.concatenate([valid, valid])
    )
    jump = colours[:capacity] - colours[capacity:]  # f+ - f-: a's side is h > 0
    x = along(root)
    tangent = lambda e: jnp.broadcast_to(e, x.shape)
    slope = lambda e: jax.jvp(lambda x: h(world, cam, x), (x,), (tangent(e),))[1]
    grad_h = jax.vmap(slope)(jnp.eye(2, dtype=x.dtype))  # (2, C): h_x, h_y at the root
    length = jnp.sum(jnp.abs(grad_h), axis=0)  # |h_x| + |h_y|
    pixel, inside = _pixel_of(cam, x)
    mine = jnp.where(ends.owner < 0, ~refined[pixel], pixel == ends.owner)  # one lattice a pixel
    # a root where h is smooth: its slope along the segment is not negligible against the
    # change of h over the segment; else h jumps there (the chain it is rebuilt along changes
    # within the bracket) and the root is no edge of h: 1 / |grad h| would be unbounded
    along_segment = jnp.abs(jnp.sum(grad_h * (xb - xa).T, axis=0))
    smooth = along_segment > SMOOTH * (h_a - h_b)
    counted = valid & inside & mine & smooth & (length > 0) & jnp.isfinite(length)
    weight = ends.spacing[:, None] * jump / jnp.where(counted, length, 1.0)[:, None]
    weight = jnp.where(counted[:, None], weight, 0.0)
    beyond = jnp.where(valid[:, None], sides[1], xb)  # no crossing: the far end, alike to itself
    return Edges(h, x, weight, pixel, cr.count), beyond, needed


def _in_chunks(on_segments, cr: Crossings, ends: Ends):
    """`on_segments(cr, ends)` (`_on_segments` with its first arguments given) of the
    crossings in chunks of CHUNK (one `lax.scan` body), skipping the chunks past the
    crossings' count: they hold no crossing (the search packs them first)."""
    slots = cr.valid.shape[0]
    chunk = min(slots, CHUNK)
    split = lambda x: x.reshape(slots // chunk, chunk, *x.shape[1:])
    steps = jnp.arange(slots // chunk)
    crs = jax.tree.map(lambda x: split(x) if x.ndim else jnp.broadcast_to(x, steps.shape), cr)
    on_segments = jax.jit(on_segments)  # its shapes (for `none`) and its call: one trace

    def step(_, xs):
        i, cr, part = xs
        found, _, needed = jax.eval_shape(on_segments, cr, part)
        zeros = lambda tree: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), tree)
        none = lambda: (zeros(found), part.b, zeros(needed))  # beyond: the far ends
        return None, jax.lax.cond(i * chunk < cr.count, lambda: on_segments(cr, part), none)

    found, beyond, needed = jax.lax.scan(step, None, (steps, crs, jax.tree.map(split, ends)))[1]
    merge = lambda x: x.reshape(-1, *x.shape[2:])
    found = jax.tree.map(merge, found)
    return (
        Edges(found.h, found.x, found.weight, found.pixel, cr.count),
        merge(beyond),
        jnp.max(needed),
    )


OVERFLOW = (
    "edge crossing buffer overflow under a transformation: pass "
    "gradients=EdgeGradients(capacity=..., trees=...) larger, or render the scene once outside "
    "jit (the sizes it grew to are remembered)"
)


def edge_term(scene, options, edges: EdgeGradients, strict: bool = False):
    """The boundary term (height, width, 3): value 0, derivative the boundary part of the
    pixel integrals' (the module docstring); the most crossings a round of the search had, and
    the most live rays a level of its lattices' trees had, over their points (if more than the
    buffers held, `render` retries with larger ones). `strict` (under a transformation, where
    nothing can be retried) raises on an overflow instead, through the weights, which the
    derivative reads (a check on the term's value, 0, is pruned from a gradient)."""
    live = world_of(scene, options.features, options.threshold, False)
    cam = scene.camera
    image = jnp.zeros((cam.height * cam.width, 3), live.eps.dtype)
    found, needed = find_edges(scene, options, edges)
    count, needed = jnp.max(found.count), jnp.max(needed)
    # the rounds' crossings as one batch (R C, ...): one rebuild of their chains; h reads no
    # count
    found = eqx.tree_at(lambda f: f.h.crossings.count, found, count)
    found = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]) if x.ndim else x, found)
    weight = found.weight
    if strict:
        overflow = (count > crossing_slots(cam, edges)) | (needed > edges.trees)
        weight = eqx.error_if(weight, overflow, OVERFLOW)
    image = image.at[found.pixel].add(_term(live, cam, found.h, found.x, weight))
    return image.reshape(cam.height, cam.width, 3), count, needed


def _term(world: World, cam, h: EdgeFunction, x: Array, weight: Array) -> Array:
    """Each crossing's weight (C, 3) times h - stop_gradient(h) at its point x (C, 2): value 0,
    derivative the weight times dh/dtheta; in chunks of CHUNK crossings (one `lax.scan` body),
    skipping those that count for no pixel, in the backward pass too."""
    slots = x.shape[0]
    chunk = min(slots, CHUNK)
    steps = -(-slots // chunk)

    def split(x):  # per-crossing leaves in chunks; the crossings' count to each chunk
        if not x.ndim:
            return jnp.broadcast_to(x, (steps,))
        x = jnp.pad(x, [(0, steps * chunk - slots)] + [(0, 0)] * (x.ndim - 1))
        return x.reshape(steps, chunk, *x.shape[1:])

    @jax.checkpoint  # the backward pass rebuilds a chunk's chains rather than keeping them all
    def term(h, x, weight):
        value = h(world, cam, x)
        return weight * (value - jax.lax.stop_gradient(value))[:, None]

    def step(_, chunk):
        weight = chunk[2]
        skip = lambda *_: jnp.zeros_like(weight)
        return None, jax.lax.cond(jnp.any(weight != 0), term, skip, *chunk)

    chunks = jax.tree.map(split, (h, x, weight))
    return jax.lax.scan(step, None, chunks)[1].reshape(-1, 3)[:slots]
