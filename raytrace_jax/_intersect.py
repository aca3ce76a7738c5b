"""Ray batches against the scene's primitives: the closest hit, and the light let through along a
shadow ray.

The scene's objects are gathered into one group per primitive kind (`geometry.AbstractGroup`: a
structure of arrays), and each kind's per-ray kernel is vmapped over rays and items. Finding
*which* object a ray hits carries no gradient; *where* it hits is recomputed on that object
alone, so t, the point and the normal are differentiable in the object's parameters (pbrt-v4's
split of `Intersect`; DiffeRT's meshes).
"""

import functools
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import Array
from ._math import dot, safe_pow
from .geometry._bvh import bvh_closest, bvh_crossings
from .geometry._group import AbstractGroup, nearest
from .geometry._light_buffer import Pencil, candidate, candidates_of, light_buffer
from .geometry._mesh import blend_corners
from .geometry._shape import kinds_of

INF = float("inf")
FAR = 1e30  # the length to a directional light: finite, so k_t^FAR and its gradient are 0
CHUNK = 16  # objects tested per step; larger groups are folded with a scan over chunks


class Hit(eqx.Module):
    """Closest hits of a ray batch: `mask` (n,), `t` (n,) (0 on misses), unit world `normal`
    (n, 3) pointing out of the surface, and `object_id` (n,). With `barycentrics`, also the
    `triangle` (n,) (index in the mesh group; 0 off meshes) and its corners' weights `bary`
    (n, 3) at the hit (0 off meshes)."""

    mask: Array
    t: Array
    normal: Array
    object_id: Array
    triangle: Array | None = None
    bary: Array | None = None


def build_groups(
    objects: tuple, kinds: tuple[type, ...], accelerate: bool = True
) -> tuple[AbstractGroup, ...]:
    """One group per kind present, in the static order of `kinds` (traced: differentiable):
    each kind gathers its objects (`AbstractShape.gather`), with acceleration structures where
    `accelerate` and the group is large enough."""
    return tuple(
        kind.gather([(i, o) for i, o in enumerate(objects) if type(o) is kind], accelerate)
        for kind in kinds
    )


def scene_bvh(objects: tuple):
    """The BVH over the triangles of a scene's meshes (None without one); for tests."""
    groups = build_groups(objects, kinds_of(objects))
    return next((g.bvh for g in groups if g.piecewise), None)


def _fold(
    group: AbstractGroup, per_item: Callable, combine: Callable, init, rays: tuple, extra=None
):
    """Fold `per_item(params, w2o, extra, *ray)` over every (ray, item) pair of the group.

    `rays` is a tuple of per-ray arrays (leading axis n); `extra` per-item data (leading axis k).
    `combine(carry, values, item_ids)` reduces a chunk of values (n, c, ...) into the carry.
    Groups of at most CHUNK items take one vmapped step; larger ones a scan over chunks, so memory
    stays O(n * CHUNK) for any number of items.
    """
    k = group.size
    leaves = (group.params, group.world_to_object, extra)
    r = len(rays)
    pair = jax.vmap(
        jax.vmap(per_item, in_axes=(0, 0, 0) + (None,) * r), in_axes=(None, None, None) + (0,) * r
    )
    if k <= CHUNK:
        return combine(init, pair(*leaves, *rays), jnp.arange(k, dtype=jnp.int32))
    n_chunks = -(-k // CHUNK)
    pad = n_chunks * CHUNK - k

    def chunked(x):
        x = jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]) if pad else x
        return x.reshape(n_chunks, CHUNK, *x.shape[1:])

    chunks = jax.tree.map(chunked, leaves)
    chunk_ids = jnp.arange(n_chunks * CHUNK, dtype=jnp.int32).reshape(n_chunks, CHUNK)

    def step(carry, xs):
        leaves_c, ids_c = xs
        return combine(carry, pair(*leaves_c, *rays), ids_c), None

    return jax.lax.scan(step, init, (chunks, chunk_ids))[0]


def _pencil_fold(
    group: AbstractGroup,
    pencil: Pencil,
    per_item: Callable,
    combine: Callable,
    init,
    rays: tuple,
    extra,
):
    """`_fold` over each ray's candidates in the group's light buffer about the `pencil`'s point
    (the rays `rays[:2]` = (o, d) pass through it): `combine` gets the items (n, c) per ray, and
    padding candidates are k. Rounds of CHUNK candidates until every member ray has tested all of
    its own (usually one round)."""
    k, n = group.size, rays[0].shape[0]
    with jax.named_scope("light_buffer"):
        if pencil.buffers is not None:
            buffer = pencil.buffers[group.kind]
        else:
            buffer = light_buffer(pencil.point, *group.bounds, pencil.slack)
        first, count, most = candidates_of(
            buffer, -rays[1] if pencil.ends else rays[1], pencil.members
        )
    r = len(rays)
    pair = jax.vmap(jax.vmap(per_item, in_axes=(0, 0, 0) + (None,) * r), in_axes=(0,) * (3 + r))
    lanes = jnp.arange(CHUNK, dtype=jnp.int32)

    def step(state):
        round_, carry = state
        ids = candidate(
            buffer, first, count, jnp.broadcast_to(round_ * CHUNK + lanes, (n, CHUNK)), k
        )
        leaves = jax.tree.map(
            lambda x: x[jnp.minimum(ids, k - 1)], (group.params, group.world_to_object, extra)
        )
        return round_ + 1, combine(carry, pair(*leaves, *rays), ids)

    rounds = (most + CHUNK - 1) // CHUNK
    return jax.lax.while_loop(lambda state: state[0] < rounds, step, (jnp.int32(0), init))[1]


def _in_pencil(
    pencil: Pencil | None, group: AbstractGroup, searched: Callable, unsearched: Callable
):
    """`searched()` (through the light buffer) where the rays form the `pencil` and the group
    has bounds, else `unsearched()`."""
    if pencil is None or group.bounds is None:
        return unsearched()
    if isinstance(pencil.holds, bool):
        return searched() if pencil.holds else unsearched()
    return jax.lax.cond(pencil.holds, searched, unsearched)


def _item_t(group: AbstractGroup, tmin) -> Callable:
    """What a search folds over a group's (item, ray) pairs: `per_item(params, w2o, object_id,
    o, d)`, the item's nearest t > tmin along the ray (inf if none)."""
    return lambda params, w2o, object_id, o, d: nearest(group.local(params, w2o, o, d)[0], tmin)[0]


def _closest_item(
    group: AbstractGroup, o, d, tmin, tmax=None, only=None, pencil: Pencil | None = None
) -> tuple[Array, Array]:
    """Distance (n,) and index (n,) of the nearest item each ray hits in (tmin, tmax) (inf and
    0 if none), among the items of object `only` if given; no gradient. Through the group's
    light buffer where the rays form the `pencil`."""
    group, o, d = jax.lax.stop_gradient((group, o, d))
    k = group.size

    item_t = _item_t(group, tmin)

    def per_item(params, w2o, object_id, o, d):
        t = item_t(params, w2o, object_id, o, d)
        return t if only is None else jnp.where(object_id == only, t, INF)

    n = o.shape[0]
    far = jnp.full(n, INF, o.dtype) if tmax is None else tmax
    init = (far, jnp.zeros(n, jnp.int32))

    def nearest_candidate(carry, t, ids):  # ids (n, c), per ray; ties to the lower index
        t = jnp.where(ids < k, t, INF)
        best, item = carry
        for j in range(t.shape[1]):
            better = (t[:, j] < best) | ((t[:, j] == best) & (ids[:, j] < item))
            best = jnp.where(better, t[:, j], best)
            item = jnp.where(better, ids[:, j], item)
        return best, item

    def searched():
        t, item = _pencil_fold(
            group, pencil, per_item, nearest_candidate, init, (o, d), group.object_id
        )
        return jnp.where(t < far, t, INF), item

    return _in_pencil(
        pencil, group, searched, lambda: _closest_unbinned(group, per_item, o, d, tmin, tmax, init)
    )


def _closest_unbinned(group: AbstractGroup, per_item: Callable, o, d, tmin, tmax, init):
    """`_closest_item` through the group's BVH, or testing every item."""
    k = group.size
    if group.bvh is not None:
        items, item_t = group.bvh_items(per_item)
        with jax.named_scope("bvh"):
            t, item = bvh_closest(group.bvh, item_t, items, o, d, tmin, tmax)
        found = t < init[0]
        return jnp.where(found, t, INF), jnp.where(found, item, 0)

    def combine(carry, t, ids):
        t = jnp.where(ids < k, t, INF)  # padding items never win
        if k > CHUNK:  # a scan over chunks: unrolled minima, measured 1.3x faster (100 spheres)
            best, item = carry
            for j in range(t.shape[1]):  # the first of equal t wins, as with argmin
                better = t[:, j] < best
                best = jnp.where(better, t[:, j], best)
                item = jnp.where(better, ids[j], item)
            return best, item
        j = jnp.argmin(t, axis=-1)  # one step: argmin, measured 1.7x faster (showcase)
        t_best = jnp.take_along_axis(t, j[:, None], axis=-1)[:, 0]
        better = t_best < carry[0]
        return jnp.where(better, t_best, carry[0]), jnp.where(better, ids[j], carry[1])

    t, item = _fold(group, per_item, combine, init, (o, d), extra=group.object_id)
    return jnp.where(t < init[0], t, INF), item


def closest(
    groups: tuple[AbstractGroup, ...],
    o: Array,
    d: Array,
    tmin,
    pencil: Pencil | None = None,
    live: Array | None = None,
) -> tuple[Array, Array, Array]:
    """The search: which item each ray (o, d: (n, 3)) meets first beyond `tmin`, as integers (no
    gradient): `mask` (n,) whether it meets one, the `group` (n,) and the `item` (n,) within it.
    Rays that form a `pencil` are searched through light buffers; rays not `live` (n,), if
    given, meet nothing (in a BVH they enter no node). Of items of two groups at exactly the
    same distance, the earlier group's wins (groups are in the order their kinds first appear
    in the scene's objects)."""
    tmax = None if live is None else jnp.where(live, INF, -INF)
    best = []
    for g in groups:
        with jax.named_scope(g.kind):
            best.append(_closest_item(g, o, d, tmin, tmax, pencil=pencil))
    t_all = jnp.stack([b[0] for b in best])
    group = jnp.argmin(t_all, axis=0).astype(jnp.int32)
    item = functools.reduce(
        lambda acc, gi: jnp.where(group == gi, best[gi][1], acc), range(len(groups)), 0
    )
    return jnp.isfinite(jnp.min(t_all, axis=0)), group, jnp.asarray(item, jnp.int32)


def hit_on(
    groups: tuple[AbstractGroup, ...], found, o: Array, d: Array, tmin, barycentrics: bool = False
) -> Hit:
    """The recompute: t and the normal of each ray on the item the search `found` (a `closest`
    triple), differentiable in the items' parameters and the rays; no search."""
    mask, group, item = found
    n = o.shape[0]
    t = jnp.zeros(n, o.dtype)
    normal = jnp.zeros((n, 3), o.dtype)
    object_id = jnp.zeros(n, jnp.int32)
    corners = (None, None)
    for gi, g in enumerate(groups):
        chosen = mask & (group == gi)
        item_g = jnp.where(chosen, item, 0)
        t_g, n_g, bary = g.hit(item_g, o, d, tmin)
        if barycentrics and bary is not None:  # the group of all mesh triangles
            corners = (item_g, jnp.where(chosen[:, None], bary, 0.0))
        t = jnp.where(chosen, jnp.where(jnp.isfinite(t_g), t_g, 0.0), t)
        normal = jnp.where(chosen[:, None], n_g, normal)
        object_id = jnp.where(chosen, g.object_id[item_g], object_id)
    return Hit(mask, t, normal, object_id, *corners)


def intersect(
    groups: tuple[AbstractGroup, ...], o: Array, d: Array, tmin, barycentrics: bool = False
) -> Hit:
    """The closest hit beyond `tmin` of each ray (origins o and unit directions d, (n, 3)):
    `hit_on` the item that `closest` finds; `barycentrics` adds where on its triangle a ray hits
    a mesh."""
    found = closest(jax.lax.stop_gradient(groups), *jax.lax.stop_gradient((o, d)), tmin)
    return hit_on(groups, found, o, d, tmin, barycentrics)


def occluders(
    groups: tuple[AbstractGroup, ...],
    slots: tuple[int, ...],
    o: Array,
    d: Array,
    tmax: Array,
    tmin,
    pencil: Pencil | None = None,
) -> tuple[Array, Array | None]:
    """The shadow search: what the shadow rays o + t d, tmin < t < tmax, cross (no gradient);
    through light buffers where they form a `pencil` (towards a point light).

    `slots[i]` is object i's column among the objects whose k_t lets light through (-1: it
    blocks). Returns `blocked` (n,), whether a ray crosses an object that blocks, and `crossed`
    (n, T) (None when T = 0): for each object that lets light through, -1 where the ray misses
    it, else the item crossed (a mesh's nearest triangle, for blending its corners' k_t; 0 for
    other kinds). Meshes are surfaces: each counts once, however often it is crossed.
    """
    groups, o, d, tmax = jax.lax.stop_gradient((groups, o, d, tmax))
    n_slots = sum(s >= 0 for s in slots)
    n = o.shape[0]
    carry = (jnp.zeros(n, bool), jnp.full((n, n_slots), -1, jnp.int32))  # blocked, crossed
    for g in groups:
        if g.piecewise:  # a mesh's triangles: the light buffers hold analytic objects
            carry = _mesh_occluders(g, slots, carry, (o, d, tmax), tmin)
        else:
            carry = _solid_occluders(g, slots, carry, (o, d, tmax), tmin, pencil)
    blocked, crossed = carry
    return blocked, crossed if n_slots else None


def _mesh_occluders(g: AbstractGroup, slots, carry, rays, tmin) -> tuple[Array, Array]:
    """`occluders`' (blocked, crossed) after a group of triangles: one search over every
    triangle, unless some mesh lets light through (then one per mesh)."""
    blocked, crossed = carry
    o, d, tmax = rays
    see_through = [m for m in g.members if slots[m] >= 0]
    for m in g.members if see_through else (None,):
        t, item = _closest_item(g, o, d, tmin, tmax, only=m)
        found = jnp.isfinite(t)
        if m is not None and slots[m] >= 0:
            crossed = crossed.at[:, slots[m]].set(jnp.where(found, item, -1))
        else:
            blocked = blocked | found
    return blocked, crossed


def _solid_occluders(g: AbstractGroup, slots, carry, rays, tmin, pencil) -> tuple[Array, Array]:
    """`occluders`' (blocked, crossed) after a group of analytic objects: every crossing, through
    the group's BVH when nothing in it lets light through, through the light buffers where the
    rays form a pencil."""
    o, d, tmax = rays
    n_slots = carry[1].shape[1]
    slot_of = jnp.array([slots[i] for i in g.members] + [-1], jnp.int32)

    def per_item(params, w2o, _, o, d, tmax):
        t = g.local(params, w2o, o, d)[0]
        return functools.reduce(
            jnp.logical_or, [(t[j] > tmin) & (t[j] < tmax) for j in range(t.shape[0])]
        )

    def combine(carry, hits, ids):
        blocked, crossed = carry
        # ids: (c,) shared by the rays, or (n, c) per ray (a light buffer's candidates)
        slot = slot_of[jnp.minimum(ids, g.size)]  # padding items: slot -1, and never hit
        hits = hits & (ids < g.size)
        blocked = blocked | jnp.any(hits & (slot < 0), axis=1)
        if n_slots:
            columns = jnp.arange(n_slots)
            into = jnp.any(hits[:, :, None] & (slot[..., None] == columns), axis=1)
            crossed = jnp.where(into, 0, crossed)
        return blocked, crossed

    if g.bvh is not None and all(slots[m] < 0 for m in g.members):  # any hit blocks
        unsearched = lambda: (
            carry[0] | jnp.isfinite(_closest_item(g, o, d, tmin, tmax)[0]),
            carry[1],
        )
    else:
        unsearched = functools.partial(_fold, g, per_item, combine, carry, rays)
    searched = functools.partial(_pencil_fold, g, pencil, per_item, combine, carry, rays, None)
    return _in_pencil(pencil, g, searched, unsearched)


class ShadowModel(NamedTuple):
    """How `transmittance` lets light through (static): each object crossed multiplies by its
    k_t (`shadows="transmissive"`) or by 0 (`"opaque"`); with `absorb`, by k_t^s as the UT 2026
    reference walks the ray; `clear_meshes`: some mesh may let light through."""

    shadows: str = "transmissive"
    absorb: bool = False
    clear_meshes: bool = True


def transmittance(
    groups: tuple[AbstractGroup, ...],
    transmissive: Array,
    rays: tuple[Array, Array, Array],
    tmin,
    model: ShadowModel,
    inside_of: Array | None = None,
    corner_transmissive: Array | None = None,
) -> Array:
    """Fraction (n, 3) of light let through along the shadow rays `rays` = (o, d, tmax) (each
    (n, 3) or (n,)), o + t d for tmin < t < tmax, under the `model` (`ShadowModel`; `_walk` for
    `absorb`). `transmissive` is the per-object k_t table (objects, 3). Meshes are surfaces, not
    solids: each mesh crossed multiplies by its k_t once (blended at its nearest crossing
    from `corner_transmissive` (triangles, 3, 3) when given). Which objects are crossed carries
    no gradient.

    Open surfaces (uncapped cylinders and cones) enclose nothing. Given `inside_of` (n,), they
    shadow as in the UT 2026 reference, whose hits on them always face the ray, so that a ray
    never leaves them: only a ray that starts inside, on the object `inside_of` (the shaded one,
    when its light is behind the normal; -1 for none), is attenuated, over the length to its next
    crossing (or to the light). Without `inside_of` every crossing blocks or attenuates.

    With `absorb`, meshes are walked too, crossing by crossing (`_mesh_crossings`), where
    `clear_meshes` says that some mesh may let light through; else a mesh blocks where met.
    """
    o, d, tmax = rays
    if not model.absorb:
        o, d, groups = jax.lax.stop_gradient((o, d, groups))
    opaque = model.shadows == "opaque"
    start = jnp.full(o.shape[0], -1, jnp.int32) if inside_of is None else inside_of
    rays = (o, d, tmax)
    meshes = tuple(g for g in groups if g.piecewise)
    solids = tuple(g for g in groups if not g.piecewise)
    if model.absorb:
        if not (meshes and model.clear_meshes and not opaque):
            blocked = _through_meshes(meshes, transmissive, rays, tmin, True, None)
            return blocked * _walk(solids, transmissive, rays, tmin, start)
        crossed = _mesh_crossings(meshes, transmissive, rays, tmin, corner_transmissive)
        return _walk(solids, transmissive, rays, tmin, start, crossed)
    result = _through_meshes(meshes, transmissive, rays, tmin, opaque, corner_transmissive)
    inside_only = inside_of is not None  # open surfaces attenuate only rays starting inside
    return result * _through_solids(solids, transmissive, rays, tmin, start, opaque, inside_only)


def _through_meshes(meshes, transmissive, rays, tmin, opaque: bool, corner_transmissive):
    """`transmittance`'s factor (n, 3) from the groups of triangles: each mesh met multiplies by
    its k_t once (or by 0 when `opaque`), at its nearest crossing."""
    o, d, tmax = rays
    result = jnp.ones_like(o)
    for g in meshes:
        # the nearest triangle of all meshes is enough when it blocks or there is one mesh
        for m in (None,) if opaque or len(g.members) == 1 else g.members:
            t, item = _closest_item(g, o, d, tmin, tmax, only=m)
            kt = transmissive[g.object_id[item]]
            if corner_transmissive is not None:
                kt = blend_corners(g.corner_weights(item, o, d), corner_transmissive[item])
            factor = jnp.zeros_like(kt) if opaque else kt
            result = result * jnp.where(jnp.isfinite(t)[:, None], factor, 1.0)
    return result


def _through_solids(solids, transmissive, rays, tmin, start, opaque: bool, inside_only: bool):
    """`transmittance`'s factor (n, 3) from the analytic objects, without absorption: each object
    crossed multiplies by its k_t (or 0 when `opaque`); with `inside_only`, an open surface only
    where the ray starts on it (`start`, (n,))."""
    o = rays[0]

    def per_item(group, params, w2o, extra, o, d, tmax, start_id):
        kt, object_id = extra
        t = group.local(params, w2o, o, d)[0]
        crossed = functools.reduce(
            jnp.logical_or, [(t[j] > tmin) & (t[j] < tmax) for j in range(t.shape[0])]
        )
        if inside_only and group.open_surface is not None:
            crossed = jnp.where(group.open_surface(params), start_id == object_id, crossed)
        return jnp.where(crossed, jnp.zeros_like(kt) if opaque else kt, 1.0)

    result = jnp.ones_like(o)
    for g in solids:

        def combine(carry, f, ids, k=g.size):
            f = jnp.where((ids < k)[:, None], f, 1.0)
            if k > CHUNK:  # a scan over chunks: unrolled products, as in `_closest_item`
                return functools.reduce(jnp.multiply, [f[:, j] for j in range(f.shape[1])], carry)
            return carry * jnp.prod(f, axis=1)

        result = _fold(
            g,
            functools.partial(per_item, g),
            combine,
            result,
            (*rays, start),
            extra=(transmissive[g.object_id], g.object_id),
        )
    return result


# The crossings of a mesh group that a UT 2026 shadow ray is walked through, at most: a closed
# convex mesh takes 2, a light behind two glass meshes 4; a ray with more is taken as blocked.
MESH_CROSSINGS = 6
# The triangles a shadow ray's search keeps for them: two more, for rays through an edge, which
# meet both triangles there at one crossing. A ray through vertices, where more triangles meet,
# can overflow them: it is then taken as blocked (12 slots, room for two such crossings, took
# 1.1x the time of 8 in a glass dragon's UT 2026 render).
CROSSING_SLOTS = MESH_CROSSINGS + 2
# Crossings nearer than tmin or this many ulps of their distance are one (see `_repeated`).
CROSSING_ULPS = 16


def _mesh_crossings(meshes, transmissive, rays, tmin, corner_transmissive) -> tuple:
    """The crossings of the mesh groups by each shadow ray, for `_walk`: their distances `hits`
    (n, c) (-inf: none), the distances of those that leave a mesh `exits` (n, c) (inf: none),
    each crossing's k_t (n, c, 3) (1 where none) and the factor (n, 3) that is 0 where a
    triangle of k_t 0 is crossed, more than `MESH_CROSSINGS` crossings are, or more than
    `CROSSING_SLOTS` triangles are met. A crossing leaves where the ray runs
    along the triangle's normal (dot(d, N) > 0, N blended from its corners as for the rays, so
    the winding decides), as the UT 2026 reference decides entering and leaving per hit.
    Triangles met at one distance are one crossing (`_repeated`), as the reference's walk from
    hit to hit steps over them. Which triangles are crossed carries no gradient; their
    distances do."""
    o, d, tmax = rays
    hits, exits, kts, factor = [], [], [], jnp.ones_like(o)
    for g in meshes:
        count, item = _crossing_items(g, o, d, tmin, tmax, CROSSING_SLOTS)
        # slot by slot in a loop, whose results XLA keeps (fused instead, each use of t
        # recomputed the triangles' hits and the rays' origins), skipping the slots no ray fills
        fills = jnp.arange(CROSSING_SLOTS) < jnp.max(count)
        hit = jax.lax.map(lambda x, g=g: _slot_hits(g, *x, o, d, tmin), (fills, item.T))
        t, normal, bary = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), hit)
        met = (jnp.arange(CROSSING_SLOTS) < count[:, None]) & jnp.isfinite(t)
        crossing = met & ~_repeated(jax.lax.stop_gradient(t), met, tmin)
        if corner_transmissive is None:
            kt = transmissive[g.object_id[item]]
        else:  # off a crossing, the weights of a miss: unbounded, so none
            bary = jnp.where(crossing[..., None], bary, 0.0)
            kt = blend_corners(bary, corner_transmissive[item])
        kt = jnp.where(crossing[..., None], kt, 1.0)
        leaves = crossing & (dot(d[:, None], normal) > 0)
        dark = (count > CROSSING_SLOTS) | (jnp.sum(crossing, axis=1) > MESH_CROSSINGS)
        dark = dark | jnp.any(crossing & jnp.all(kt == 0, axis=-1), axis=1)
        factor = jnp.where(dark[:, None], 0.0, factor)
        hits.append(jnp.where(crossing, t, -INF))
        exits.append(jnp.where(leaves, t, INF))
        kts.append(kt)
    cat = functools.partial(jnp.concatenate, axis=1)
    return cat(hits), cat(exits), cat(kts), factor


def _slot_hits(g: AbstractGroup, filled, item, o, d, tmin) -> tuple[Array, Array, Array]:
    """`g.hit` of the triangles `item` (n,) of one slot of `_mesh_crossings` (t, normal and
    barycentrics), where some ray `filled` it; else none (t inf)."""
    n = o.shape[0]
    empty = (jnp.full(n, INF, o.dtype), jnp.zeros_like(o), jnp.zeros_like(o))
    return jax.lax.cond(filled, lambda: g.hit(item, o, d, tmin), lambda: empty)


def _crossing_items(group: AbstractGroup, o, d, tmin, tmax, slots: int) -> tuple[Array, Array]:
    """How many triangles of the group (items met once) each ray (o, d: (n, 3)) hits in
    (tmin, tmax) (n,) (a count above `slots` stands for any larger one) and the first `slots`
    found (n, slots; unspecified past the count); no gradient."""
    group, o, d = jax.lax.stop_gradient((group, o, d))
    n, k = o.shape[0], group.size
    tmax = jnp.broadcast_to(tmax, (n,))

    per_item = _item_t(group, tmin)
    if group.bvh is not None:
        items, item_t = group.bvh_items(per_item)
        with jax.named_scope("bvh"):
            return bvh_crossings(group.bvh, item_t, items, o, d, tmin, tmax, slots)

    def combine(carry, t, ids):  # t (n, c) of the items ids (c,): each hit to the next slot
        count, found = carry
        hit = (t < tmax[:, None]) & (ids < k)
        slot = count[:, None] + jnp.cumsum(hit, axis=1, dtype=jnp.int32) - 1
        rows = jnp.broadcast_to(jnp.arange(n)[:, None], slot.shape)
        ids = jnp.broadcast_to(ids, slot.shape)
        found = found.at[rows, jnp.where(hit, slot, slots)].set(ids, mode="drop")
        return count + jnp.sum(hit, axis=1, dtype=jnp.int32), found

    init = (jnp.zeros(n, jnp.int32), jnp.zeros((n, slots), jnp.int32))
    return _fold(group, per_item, combine, init, (o, d), extra=group.object_id)


def _repeated(t: Array, met: Array, tmin) -> Array:
    """Whether each crossing (n, s) at distance t (n, s) where `met` (n, s) repeats a nearer one
    met (or an equal one in an earlier slot): nearer to it than tmin or `CROSSING_ULPS` ulps of
    t, the rounding of two triangles' t at their shared edge. The nearest of each is kept."""
    t = jnp.where(met, t, 0.0)
    near = jnp.maximum(tmin, CROSSING_ULPS * jnp.finfo(t.dtype).eps * t)
    other, this = t[:, None, :], t[:, :, None]  # (n, s, s): [ray, this slot, the other slot]
    close = jnp.abs(this - other) <= near[:, :, None]
    s = jnp.arange(t.shape[1])
    before = (other < this) | ((other == this) & (s[None, :] < s[:, None]))
    return jnp.any(close & before & met[:, None, :], axis=2)


def _walk(groups, transmissive, rays, tmin, start, crossed=None) -> Array:
    """k_t^s attenuation (n, 3) of shadow rays as the UT 2026 reference walks them from hit to
    hit: a hit that leaves a closed object multiplies by its k_t^s, s the distance from the hit
    before it on the ray (of any object), or from the start. Where
    objects do not overlap this is the length inside each; where they do, each stretch counts
    once, for the object that the ray leaves at its end (which matches sphere_box exactly).
    Open surfaces are never left (see `transmittance`). Tests every object against every ray;
    the meshes' crossings come `crossed` (`_mesh_crossings`)."""
    o, d, tmax = rays
    if not groups and crossed is None:  # nothing closed to walk through
        return jnp.ones_like(o)
    hits, exits, kts, factor = [], [], [], 1.0
    for g in groups:
        kt_g = transmissive[g.object_id]

        def per_item(params, w2o, kt, object_id, o, d, tmax, start_id, g=g):
            t = g.local(params, w2o, o, d)[0]
            on_ray = (t > tmin) & (t < tmax)
            t_out = functools.reduce(
                jnp.maximum, [jnp.where(jnp.isfinite(x), x, -INF) for x in t]
            )  # unrolled: XLA:CPU does not fuse reductions over a tiny axis
            leaves = (t_out > tmin) & (t_out < tmax)
            own = None
            if g.open_surface is not None:
                is_open = g.open_surface(params)
                leaves = leaves & ~is_open
                starts_inside = is_open & (start_id == object_id)
                own = jnp.where(starts_inside, safe_pow(kt, _open_inside(t, tmin, tmax)), 1.0)
            return jnp.where(on_ray, t, -INF), jnp.where(leaves, t_out, INF), own

        pair = jax.vmap(
            jax.vmap(per_item, in_axes=(0, 0, 0, 0) + (None,) * 4),
            in_axes=(None,) * 4 + (0,) * 4,
        )
        h, e, own = pair(g.params, g.world_to_object, kt_g, g.object_id, o, d, tmax, start)
        hits.append(h.reshape(o.shape[0], -1))
        exits.append(e)
        kts.append(kt_g)
        if own is not None:
            factor = factor * jnp.prod(own, axis=1)
    columns = []  # the k_t (n or 1, c, 3) of each column of exits
    if kts:
        solid = jnp.concatenate(kts)[None]  # the same for every ray
        if crossed is not None:  # beside the meshes' per-ray columns
            solid = jnp.broadcast_to(solid, (o.shape[0], *solid.shape[1:]))
        columns.append(solid)
    if crossed is not None:
        hits, exits, columns = [*hits, crossed[0]], [*exits, crossed[1]], [*columns, crossed[2]]
        factor = factor * crossed[3]
    exits = jnp.concatenate(exits, axis=1)
    length = jnp.where(jnp.isfinite(exits), exits - _last_before(hits, exits), 0.0)
    return factor * jnp.prod(safe_pow(jnp.concatenate(columns, axis=1), length[..., None]), axis=1)


# Hits (n, h) and exits (n, e) per ray up to this h x e are compared all with all in
# `_last_before` (n x h x e values: a bound on that memory); more are sorted (XLA:CPU sorts
# rows one by one: a third of a UT 2026 render of a few objects was this sort).
ALL_PAIRS = 512


def _last_before(hits: list, exits: Array) -> Array:
    """The largest of the `hits` (columns (n, h_i), -inf: none) below each of the `exits`
    (n, e), or 0 (the ray's start) where none is."""
    hits = jnp.concatenate(hits, axis=1)
    if hits.shape[1] * exits.shape[1] <= ALL_PAIRS:
        # exit by exit in a loop, whose input XLA keeps: fused, every pair recomputed its hit
        # (and the shadow ray's origin before it)
        def last_before(exit):  # (n,)
            below = hits < exit[:, None]
            return jnp.max(jnp.where(below, hits, 0.0), axis=1, initial=0.0)

        return jax.lax.map(last_before, exits.T).T
    hits = jnp.sort(hits, axis=1)
    before = jax.vmap(functools.partial(jnp.searchsorted, side="left"))(hits, exits)
    previous = jnp.take_along_axis(hits, jnp.maximum(before - 1, 0), axis=1)
    return jnp.where(before > 0, jnp.maximum(previous, 0.0), 0.0)


def _open_inside(t: Array, tmin, tmax) -> Array:
    """Length from the start of a ray inside an open surface to its next crossing of it (`t`,
    (m,), inf where none) or to the light."""
    first = jnp.minimum(nearest(t, tmin)[0], tmax)
    return jnp.where(jnp.isfinite(first), first, FAR)  # k_t^FAR = 0 with finite gradients
