"""The search: which rays exist and what each meets, as integers, without gradients.

It runs the recursion level by level on `stop_gradient(scene)`: the closest item of every ray,
the objects every shadow ray crosses, the children each hit spawns, and the compaction of those
children into a fixed-capacity buffer for the next level (`_compact`). What it returns, a `Record`,
holds no float: the replay (`_replay.py`) recomputes every value from the live scene along it.
Overflow, retries, compaction, BVH traversal and masks all live here.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import Array, Bool, Int
from ._intersect import closest, hit_on, occluders
from ._level import Rays, World, buffer_size, pad, spawn, surface
from ._shading import shadow_ray
from .geometry._light_buffer import Pencil, light_buffer


class Level(eqx.Module):
    """What the search found for one level's rays (m,): which are `active` (counted or spare);
    whether each `hit` something, in which `group` and on which `item`; per light, whether its
    shadow ray is `blocked` (lights, m) and which see-through objects it `crossed` (lights, m, T:
    the item, or -1; see `occluders`); and `next` (m',), the children (in `spawn` order) that form
    the next level's buffer (None: all of them, in the dense tree, or no next level)."""

    active: Bool[Array, " m"]
    hit: Bool[Array, " m"]
    group: Int[Array, " m"]
    item: Int[Array, " m"]
    blocked: Bool[Array, "lights m"] | None
    crossed: Int[Array, "lights m T"] | None
    next: Int[Array, " m2"] | None


class Record(eqx.Module):
    """The search's result for a batch: `head`, levels replayed one by one (the primary level when
    the buffer is smaller than it; every level of the dense tree), then `body`, the remaining
    levels stacked along a leading axis (one `lax.scan` in the replay; None if none); `dropped`,
    the counted rays that did not fit a buffer, and `needed`, the most counted rays any level's
    buffer was asked to hold, of `size` primary rays (needed / size: the capacity that
    suffices)."""

    head: tuple[Level, ...]
    body: Level | None
    dropped: Int[Array, ""]
    needed: Int[Array, ""]
    size: int = eqx.field(static=True)


def _compact(rays: Rays, spare: Array, capacity: int) -> tuple[Array, Array, Array]:
    """The gather index (capacity,) that moves the active rays into the first slots of a buffer,
    then the `spare` rays (n,) into the slots left; the new active mask; and how many active rays
    asked for a slot. Spare rays carry zero weight: they add nothing to the image, only the
    derivative with respect to a coefficient at exactly 0, so they never overflow."""
    n_active = jnp.sum(rays.active, dtype=jnp.int32)
    (first,) = jnp.nonzero(rays.active, size=capacity, fill_value=0)
    (rest,) = jnp.nonzero(spare, size=capacity, fill_value=0)
    slot = jnp.arange(capacity)
    index = jnp.where(slot < n_active, first, rest[jnp.clip(slot - n_active, 0, capacity - 1)])
    return index.astype(jnp.int32), slot < n_active + jnp.sum(spare), n_active


def _next_level(record: Level, children: Rays, spare: Array, cap: int):
    """Compact a level's children into the next level's buffer: the level's record with its
    `next` index, the next level's rays, and how many counted children asked for a slot."""
    index, active, asked = _compact(children, spare, cap)
    record = eqx.tree_at(lambda r: r.next, record, index, is_leaf=lambda x: x is None)
    return record, jax.tree.map(lambda x: x[index], children)._replace(active=active), asked


def _light_buffers(world: World) -> dict | None:
    """Per light (stacked along a leading axis), the light buffer about its position of each
    group with bounds, by kind: built once for the shadow rays of every level (None: no light
    buffers to search). A directional light's are empty: its shadow rays form no pencil."""
    bounded = [g for g in world.groups if g.bounds is not None]
    if world.lights is None or world.shadows_searched_in_replay or not bounded:
        return None

    def one_light(light):
        build = lambda: {
            g.kind: light_buffer(light.position, *g.bounds, world.eps) for g in bounded
        }
        empty = lambda: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(build))
        return jax.lax.cond(light.is_point, build, empty)

    with jax.named_scope("light_buffer"):
        return jax.lax.map(one_light, world.lights)


def _level(
    world: World, rays: Rays, tmin, eye=None, primary=True, towards=None
) -> tuple[Level, Rays | None, Array | None]:
    """Search one level: its record (with `next` unset), its children and which are spare. The
    rays leave the `eye` (3,) where `primary` (a bool, or traced ()), if an eye is given; the
    shadow rays use the lights' buffers `towards` (`_light_buffers`) if given."""
    buffered = any(g.bounds is not None for g in world.groups)  # light buffers to search
    pencil = None
    if buffered and eye is not None:
        pencil = Pencil(eye, primary, 0.0, rays.active, ends=False)
    found = closest(world.groups, rays.origin, rays.direction, tmin, pencil)
    hit = hit_on(world.groups, found, rays.origin, rays.direction, tmin, world.barycentrics)
    s = surface(world, rays, hit)
    blocked = crossed = None
    if world.lights is not None and not world.shadows_searched_in_replay:
        with jax.named_scope("shadow_rays"):

            def one_light(light_and_buffers):
                light, buffers = light_and_buffers
                o, d, tmax = shadow_ray(light, s.p, s.normal, world.eps)
                # towards a point light, the shadow rays end at it (within their offset eps)
                pencil = Pencil(light.position, light.is_point, world.eps, s.live, True, buffers)
                pencil = pencil if buffered else None
                blocked, crossed = occluders(
                    world.groups, world.slots, o, d, tmax, world.eps, pencil
                )
                # rays that hit nothing have no shadow ray: recorded as crossing nothing
                crossed = None if crossed is None else jnp.where(s.live[:, None], crossed, -1)
                return blocked & s.live, crossed

            blocked, crossed = jax.lax.map(one_light, (world.lights, towards))
    children, spare = spawn(world, rays, hit, s)
    record = Level(rays.active, found[0] & rays.active, found[1], found[2], blocked, crossed, None)
    return record, children, spare


def search(world: World, rays: Rays, depth: int, capacity: float, eye=None) -> Record:
    """Search the recursion from the primary `rays` (n,) down `depth` levels, each level's
    children compacted into a buffer of `capacity` x n slots (`inf`: the dense tree, 2^l n rays
    at level l, uncompacted, which no scene overflows). The primary rays leave the `eye` (3,) if
    given (a pinhole camera's: they form a pencil)."""
    world, rays, eye = jax.lax.stop_gradient((world, rays, eye))
    n = rays.active.shape[0]
    zero = jnp.zeros((), jnp.int32)
    if not world.groups:  # an empty scene: every ray sees the background
        return Record((), None, zero, zero, n)
    if not (world.features.reflection or world.features.refraction):
        depth = 0
    towards = _light_buffers(world)
    if math.isinf(capacity) or depth == 0:  # every child is traced, spare ones included
        head = []
        for l in range(depth + 1):
            tmin = world.eps if l else 0.0
            record, children, spare = _level(world, rays, tmin, eye, l == 0, towards)
            head.append(record)
            if l < depth:
                rays = children._replace(active=children.active | spare)
        return Record(tuple(head), None, zero, zero, n)

    cap = buffer_size(capacity, n)
    tmins = jnp.full(depth + 1, world.eps).at[0].set(0.0)  # primary rays start at the eye
    head, dropped, needed = (), zero, zero
    if cap >= n:  # the primary rays fit the buffer: every level is the same program
        rays = pad(rays, cap)
    else:
        record, rays, needed = _next_level(*_level(world, rays, 0.0, eye, True, towards), cap)
        head, dropped, tmins = (record,), jnp.maximum(needed - cap, 0), tmins[1:]
        eye = None
    levels = jnp.arange(tmins.shape[0])

    def body(carry, xs):
        rays, dropped, needed = carry
        tmin, level = xs
        last = level == tmins.shape[0] - 1
        record, children, spare = _level(world, rays, tmin, eye, level == 0, towards)
        children = children._replace(active=children.active & ~last)  # the deepest: not traced
        record, rays, asked = _next_level(record, children, spare & ~last, cap)
        carry = (rays, dropped + jnp.maximum(asked - cap, 0), jnp.maximum(needed, asked))
        return carry, record

    (_, dropped, needed), body = jax.lax.scan(body, (rays, dropped, needed), (tmins, levels))
    return Record(head, body, dropped, needed, n)
