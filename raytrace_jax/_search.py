"""The search: which rays exist and what each meets, as integers, without gradients.

It runs the recursion level by level on `stop_gradient(scene)`: the closest item of every ray,
the objects every shadow ray crosses, the children each hit spawns, and the compaction of those
children into a fixed-capacity buffer for the next level (`_buffer.py`). What it returns, a `Record`,
holds no float: the replay (`_replay.py`) recomputes every value from the live scene along it.
Overflow, retries, compaction, BVH traversal and masks all live here.
"""

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import export

from . import _buffer as buffer
from ._custom_types import Array, Bool, Float, Int
from ._intersect import closest, hit_on, occluders
from ._level import Rays, World, buffer_size, spawn, surface
from ._shading import shadow_ray
from .geometry._light_buffer import Pencil, light_buffer


class Level(eqx.Module):
    """What the search found for one level's rays (m,): which are `active` (counted or spare);
    whether each `hit` something, in which `group` and on which `item`; per light, whether its
    shadow ray is `blocked` (lights, m) and which see-through objects it `crossed` (lights, m,
    T: the item, or -1, see `occluders`, where the replay blends a mesh's corners at it,
    `World.crossed_items`; else whether it crosses each, a quarter of the bytes); and `next`,
    where its children (m', in `spawn` order) go in the next level's buffer
    (`_buffer.Placement`; None: in the dense tree, where every child is traced in order, or
    with no next level)."""

    active: Bool[Array, " m"]
    hit: Bool[Array, " m"]
    group: Int[Array, " m"]
    item: Int[Array, " m"]
    blocked: Bool[Array, "lights m"] | None
    crossed: Int[Array, "lights m T"] | Bool[Array, "lights m T"] | None
    next: buffer.Placement | None

    def crosses(self) -> Bool[Array, "lights m T"] | None:
        """Whether each shadow ray crosses each see-through object, in either form of
        `crossed` (None where no shadow ray is searched or nothing lets light through)."""
        if self.crossed is None or self.crossed.dtype == jnp.bool_:
            return self.crossed
        return self.crossed >= 0


class Counts(NamedTuple):
    """What the ray buffer's sizing reads of a `Record` (`_sizing.run_with_retry`): the most
    counted rays that did not fit a buffer, and the capacity that would have sufficed (the most
    rays a level's buffer was asked to hold, over the primary rays)."""

    dropped: Int[Array, ""]
    needed: Float[Array, ""]


# a kept render program's result holds it (`_stored.py`)
export.register_namedtuple_serialization(Counts, serialized_name="raytrace_jax.Counts")


class Record(eqx.Module):
    """The search's result for a batch of `size` primary rays: the `head` levels of the dense
    tree, replayed one by one; or the `body`, the steps of the buffer (`_buffer.py`) stacked
    along a leading axis (one `lax.scan` in the replay; None if none); `dropped`, the counted
    rays that did not fit a buffer, and `needed`, the most counted rays any level's buffer was
    asked to hold (needed / size: the capacity that suffices); the body's steps trace chunks
    of its second axis' rays, `per_level` of them a level after the primary one."""

    head: tuple[Level, ...]
    body: Level | None
    dropped: Int[Array, ""]
    needed: Int[Array, ""]
    size: int = eqx.field(static=True)
    per_level: int = eqx.field(static=True, default=0)

    def counts(self) -> Counts:
        """Its `Counts` (over every block of a record with a leading block axis)."""
        return Counts(jnp.max(self.dropped), jnp.max(self.needed) / self.size)

    def schedule(self) -> buffer.Schedule:
        """The steps of the `body` (`_buffer.Schedule`)."""
        steps, size = self.body.active.shape[-2:]
        primary = -(-self.size // size)
        depth = (steps - primary) // (self.per_level + 1)
        return buffer.Schedule.of_chunks(self.size, size, self.per_level, depth)


def _buffers_about(world: World, point: Array, slack) -> dict:
    """The light buffer about `point` (3,) of each group with bounds, by kind."""
    bounded = [g for g in world.groups if g.bounds is not None]
    return {g.kind: light_buffer(point, *g.bounds, slack) for g in bounded}


def _light_buffers(world: World) -> dict | None:
    """Per light (stacked along a leading axis), its `_buffers_about` its position: built once
    for the shadow rays of every level (None: no light buffers to search). A directional light's
    are empty: its shadow rays form no pencil."""
    if world.lights is None or world.shadows_searched_in_replay or not world.buffered:
        return None

    def one_light(light):
        # jit: the shapes of `empty` and the call share one trace of `build`
        build = jax.jit(lambda: _buffers_about(world, light.position, world.eps))
        empty = lambda: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(build))
        return jax.lax.cond(light.is_point, build, empty)

    with jax.named_scope("light_buffer"):
        return jax.lax.map(one_light, world.lights)


def _eye_pencil(world: World, eye: Array | None) -> Pencil | None:
    """The primary rays as a pencil through the `eye` (3,), its light buffers built once (None:
    no eye, or no light buffers to search); `holds` is set per level."""
    if eye is None or not world.buffered:
        return None
    with jax.named_scope("light_buffer"):
        return Pencil(eye, True, 0.0, None, False, _buffers_about(world, eye, 0.0))


def search_level(
    world: World, rays: Rays, tmin, eye: Pencil | None = None, towards=None
) -> tuple[Level, Rays | None, Array | None]:
    """Search one level: its record (with `next` unset), its children and which are spare. The
    rays form the `eye` pencil where it `holds` (primary rays), if given; the shadow rays use the
    lights' buffers `towards` (`_light_buffers`) if given."""
    pencil = None if eye is None else eye._replace(members=rays.active)
    with jax.named_scope("closest"):  # the steps' names in profiles (benchmarks/roofline.py)
        found = closest(world.groups, rays.origin, rays.direction, tmin, pencil, rays.active)
        hit = hit_on(world.groups, found, rays.origin, rays.direction, tmin, world.barycentrics)
        s = surface(world, rays, hit)
    blocked = crossed = None
    if world.lights is not None and not world.shadows_searched_in_replay:
        with jax.named_scope("shadow_rays"):

            def one_light(light_and_buffers):
                light, buffers = light_and_buffers
                o, d, tmax = shadow_ray(light, s.p, s.normal, world.eps)
                tmax = jnp.where(s.live, tmax, -jnp.inf)  # no hit, no shadow ray to search
                # towards a point light, the shadow rays end at it (within their offset eps)
                pencil = Pencil(light.position, light.is_point, world.eps, s.live, True, buffers)
                pencil = pencil if world.buffered else None
                blocked, crossed = occluders(
                    world.groups, world.slots, o, d, tmax, world.eps, pencil
                )
                if crossed is not None:
                    crossed = crossed if world.crossed_items else crossed >= 0
                    # rays that hit nothing have no shadow ray: recorded as crossing nothing
                    nothing = -1 if world.crossed_items else False
                    crossed = jnp.where(s.live[:, None], crossed, nothing)
                return blocked & s.live, crossed

            blocked, crossed = jax.lax.map(one_light, (world.lights, towards))
    with jax.named_scope("spawn"):
        children, spare = spawn(world, rays, hit, s)
    record = Level(rays.active, found[0] & rays.active, found[1], found[2], blocked, crossed, None)
    return record, children, spare


def search(world: World, rays: Rays, depth: int, capacity: float, eye=None) -> Record:
    """Search the recursion from the primary `rays` (n,) down `depth` levels, each level's
    children gathered into a buffer of `capacity` x n slots (`inf`: the dense tree, 2^l n rays
    at level l, uncompacted, which no scene overflows). The primary rays leave the `eye` (3,) if
    given (a pinhole camera's: they form a pencil)."""
    world, rays, eye = jax.lax.stop_gradient((world, rays, eye))
    n = rays.active.shape[0]
    zero = jnp.zeros((), jnp.int32)
    if not world.groups:  # an empty scene: every ray sees the background
        return Record((), None, zero, zero, n)
    if not (world.features.reflection or world.features.refraction):
        depth = 0
    towards, pencil = _light_buffers(world), _eye_pencil(world, eye)
    if math.isinf(capacity) or depth == 0:  # every child is traced, spare ones included
        return _dense(world, rays, depth, pencil, towards)
    plan = buffer.Schedule.of(n, buffer_size(capacity, n), depth)
    return _buffered(world, rays, plan, depth, pencil, towards)


def _dense(world: World, rays: Rays, depth: int, pencil, towards) -> Record:
    """`search` level by level, every child traced in order: the record's `head`."""
    n, head = rays.active.shape[0], []
    for l in range(depth + 1):
        tmin = world.eps if l else 0.0
        eye = None if pencil is None else pencil._replace(holds=l == 0)
        record, children, spare = search_level(world, rays, tmin, eye, towards)
        head.append(record)
        if l < depth:
            rays = children._replace(active=children.active | spare)
    zero = jnp.zeros((), jnp.int32)
    return Record(tuple(head), None, zero, zero, n)


class _Tally(NamedTuple):
    """The ray buffer's counts through the search's loop: the children of this level placed so
    far (`filled` counted, `spared`), those of the level before (`held`: what its chunks hold),
    the children dropped past the buffer's slots and the most slots a level needed."""

    filled: Array
    spared: Array
    held: tuple[Array, Array]
    dropped: Array
    needed: Array

    @classmethod
    def zero(cls) -> "_Tally":
        zero = jnp.zeros((), jnp.int32)
        return cls(zero, zero, (zero, zero), zero, zero)


def _next_visit(plan: buffer.Schedule, step: Array, counts: _Tally) -> tuple[Array, _Tally]:
    """The step after `step` whose chunk holds rays, and the counts there: where `step` was its
    level's last such step, the level's children become the held rays of the next."""
    after = plan.next_step(step, counts.held)
    ends = after >= len(plan.level)  # no later step of this level holds a ray
    placed = (counts.filled, counts.spared)
    held = tuple(jnp.where(ends, x, y) for x, y in zip(placed, counts.held))
    counts = _Tally(
        *(jnp.where(ends, 0, x) for x in placed),
        held,
        counts.dropped + jnp.where(ends, jnp.maximum(counts.filled - plan.slots, 0), 0),
        jnp.where(ends, jnp.maximum(counts.needed, counts.filled), counts.needed),
    )
    after = jnp.where(ends, plan.level_start(jnp.asarray(plan.level)[step] + 1, held), after)
    return after, counts


def _unvisited(crossed_items: bool, shape: Level, plan: buffer.Schedule) -> Level:
    """The record of every step, as of a step the loop never visits (no ray, nothing crossed,
    no child), from one step's record's `shape`: the loop writes the steps it visits."""
    steps = len(plan.level)
    body = jax.tree.map(lambda x: jnp.zeros((steps, *x.shape), x.dtype), shape)
    if crossed_items and body.crossed is not None:
        body = eqx.tree_at(lambda r: r.crossed, body, body.crossed - 1)
    nowhere = buffer.Placement.nowhere(plan, body.next.order.shape[1], steps)
    return eqx.tree_at(lambda r: r.next, body, nowhere)


def _buffered(
    world: World, rays: Rays, plan: buffer.Schedule, depth: int, pencil, towards
) -> Record:
    """`search` through the ray buffer of `plan`, visiting only the steps whose chunk holds
    rays: the record's `body`."""
    n = rays.active.shape[0]
    first = buffer.primary_chunks(rays, plan.size)
    steps = len(plan.level)

    def rays_of(step, buffers):  # read after the step before wrote (`buffer.step_rays`)
        step = jnp.minimum(step, steps - 1)
        level, chunk = jnp.asarray(plan.level)[step], jnp.asarray(plan.chunk)[step]
        return buffer.step_rays(first, plan, level, chunk, buffers)

    @jax.jit  # the record's shape (below) and the loop's call share one trace of the step
    def traced_step(buffers, rays, counts, step):
        level, chunk = jnp.asarray(plan.level)[step], jnp.asarray(plan.chunk)[step]
        active = jnp.where(level == 0, rays.active, buffer.held(plan, chunk, *counts.held))
        rays = rays._replace(active=active)
        tmin = jnp.where(level == 0, 0.0, world.eps)  # primary rays start at the eye
        eye = None if pencil is None else pencil._replace(holds=level == 0)
        record, children, spare = search_level(world, rays, tmin, eye, towards)
        traced = level < depth  # the deepest level's children are not traced
        with jax.named_scope("compaction"):
            placed, filled, spared = buffer.slots(
                children.active & traced, spare & traced, counts.filled, counts.spared, plan
            )
            record = eqx.tree_at(lambda r: r.next, record, placed, is_leaf=lambda x: x is None)
            buffers = buffer.put(buffers, plan, level, placed, children)
            return record, buffers, counts._replace(filled=filled, spared=spared)

    def one_step(carry):  # `buffers`: this level's and the next one's
        step, (buffers, rays), counts, body = carry
        record, buffers, counts = traced_step(buffers, rays, counts, step)
        body = jax.tree.map(lambda b, r: b.at[step].set(r), body, record)
        after, counts = _next_visit(plan, step, counts)
        return after, (buffers, rays_of(after, buffers)), counts, body

    zero = jnp.zeros((), jnp.int32)
    buffers = buffer.empty_buffers(rays, plan)
    step_args = (buffers, rays_of(zero, buffers), _Tally.zero(), zero)
    body = _unvisited(world.crossed_items, jax.eval_shape(traced_step, *step_args)[0], plan)
    init = (zero, step_args[:2], step_args[2], body)
    _, _, counts, body = jax.lax.while_loop(lambda c: c[0] < steps, one_step, init)
    return Record((), body, counts.dropped, counts.needed, n, plan.per_level)
