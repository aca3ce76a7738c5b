"""The replay: the image along a search's `Record`, as straight-line differentiable code.

Step by step (`_buffer.py`) it takes its rays from the buffer the level before filled, recomputes t
and the normal on the item the search recorded (`hit_on`), shades with the recorded visibility,
weights, reflects or refracts, writes the children to the slots the search gave them, and scatters
the colour into the image. No search, no compaction, no checkpoint policy: what differentiation
stores is this step's values, and the record's integers are constants.
"""

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

from . import _buffer as buffer
from ._custom_types import Array, Float
from ._intersect import ShadowModel, hit_on, transmittance
from ._level import Rays, Surface, World, spawn, surface
from ._math import dot
from ._search import Level, Record
from ._shading import Lights, shade, shadow_ray
from .geometry._mesh import blend_corners


def _see_through(world: World, light: Lights, s: Surface, blocked, crossed) -> Array:
    """Light (m, 3) let through along one light's shadow rays, from what the search recorded:
    0 where blocked, else the product of the k_t of every see-through object crossed (a mesh's
    blended at the triangle crossed, for per-vertex materials: `World.crossed_items`)."""
    through = jnp.where(blocked, 0.0, 1.0)[:, None] * jnp.ones_like(s.p)
    if crossed is None:
        return through
    for i, column in enumerate(world.slots):
        if column < 0:
            continue
        item = crossed[:, column]
        kt = world.materials.transmissive[i]
        group = next(g for g in world.groups if i in g.members)
        crosses = item >= 0 if world.crossed_items else item  # else recorded as a bool
        if world.crossed_items and group.shape.blends_corners:
            o, d, _ = jax.lax.stop_gradient(shadow_ray(light, s.p, s.normal, world.eps))
            bary = jax.lax.stop_gradient(group).corner_weights(jnp.maximum(item, 0), o, d)
            kt = blend_corners(bary, world.corners.transmissive[jnp.maximum(item, 0)])
        through = through * jnp.where(crosses[:, None], kt, 1.0)
    return through


def _walked(world: World, light: Lights, s: Surface, object_id: Array) -> Array:
    """The UT 2026 shadows (`transmittance` with `inside_of`), searched here: their k_t^length
    has gradients in the lengths, so the replay computes them whole."""
    o, d, tmax = shadow_ray(light, s.p, s.normal, world.eps)
    tmax = jnp.where(s.live, tmax, -jnp.inf)  # no hit, no shadow ray: nothing to walk through
    refraction = world.features.refraction
    pieces = [i for g in world.groups if g.piecewise for i in g.members]
    clear = any(world.features.may_transmit[i] for i in pieces)
    model = ShadowModel(world.conventions.shadows if refraction else "opaque", refraction, clear)
    return transmittance(
        world.groups,
        world.materials.transmissive,
        (o, d, tmax),
        world.eps,
        model,
        inside_of=jnp.where(dot(s.normal, d) < 0, object_id, -1),
        corner_transmissive=None if world.corners is None else world.corners.transmissive,
    )


def _visibility(world: World, level: Level, s: Surface, object_id: Array) -> Array | None:
    """Light let through along every shadow ray (lights, m, 3); None without lights."""
    if world.lights is None:
        return None
    with jax.named_scope("shadow_rays"):
        if world.shadows_searched_in_replay:
            return jax.lax.map(lambda light: _walked(world, light, s, object_id), world.lights)
        through = lambda light, b, c: _see_through(world, light, s, b, c)
        return jax.vmap(through)(world.lights, level.blocked, level.crossed)


def _level(world: World, rays: Rays, level: Level, tmin) -> tuple[Array, Rays | None]:
    """Replay one level: the colour (m, 3) each ray brings to its pixel, and its children."""
    rays = rays._replace(active=level.active)
    found = (level.hit, level.group, level.item)
    barycentrics = world.barycentrics
    with jax.named_scope("hit"):  # the steps' names in profiles (benchmarks/roofline.py)
        hit = hit_on(world.groups, found, rays.origin, rays.direction, tmin, barycentrics)
        s = surface(world, rays, hit)
    visibility = _visibility(world, level, s, hit.object_id)
    with jax.named_scope("shading"):
        light = (world.ambient, world.lights, visibility, world.conventions)
        local = shade(s.material, s.p, s.normal, rays.direction, *light)
        missed = jnp.where(rays.active[:, None], rays.weight * world.background, 0.0)
        colour = jnp.where(s.live[:, None], s.weight * local, missed)
    with jax.named_scope("spawn"):
        return colour, spawn(world, rays, hit, s)[0]


@custom_vmap
def _holds_rays(active: Array) -> Array:
    """Whether any of `active` (m,) is set: the predicate of a step's branches (its chunk holds a
    ray; it keeps a child)."""
    return jnp.any(active)


@_holds_rays.def_vmap
def _any_member_holds_rays(axis_size, in_batched, active):
    # under vmap, whether any member's is: an unbatched predicate keeps lax.cond a branch (a
    # batched one makes it a select of both branches, run every step); for a member whose
    # chunk holds no ray the branches agree (no colour; children in slots no step reads as
    # held), as for one that keeps no child (no tangent to add)
    return jnp.any(active), False


def replay(world: World, rays: Rays, record: Record, n_pixels: int) -> Float[Array, "n_pixels 3"]:
    """Sum of the colours of all ray paths into their pixels (n_pixels, 3), from the primary
    `rays` along the `record` that `search` returned for them."""
    image = jnp.zeros((n_pixels, 3), rays.origin.dtype)
    if not world.groups:  # an empty scene: every ray sees the background
        return image.at[rays.pixel].add(jnp.where(rays.active[:, None], world.background, 0.0))
    for l, level in enumerate(record.head):  # the dense tree
        colour, children = _level(world, rays, level, world.eps if l else 0.0)
        image = image.at[rays.pixel].add(colour)
        if children is not None:
            rays = children
    if record.body is None:
        return image
    plan = record.schedule()
    first = buffer.primary_chunks(rays, plan.size)
    # the backward recomputes a level's values from its rays (cheap: no search in it); the
    # buffers, which only move rays, are no input of it, so it stores a chunk a step
    traced_level = jax.checkpoint(lambda *args: _level(world, *args))
    traced_level = jax.jit(traced_level)  # its shapes and its call: one trace (`skipped_level`)

    def skipped_level(*args):  # a chunk with no ray: no colour, no child
        shapes = jax.eval_shape(traced_level, *args)
        return jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)

    def one_step(carry, xs):
        image, buffers, rays = carry  # `buffers`: this level's and the next one's
        level_record, (level, chunk), after = xs
        tmin = jnp.where(level == 0, 0.0, world.eps)
        # a step without rays skips its level, and one that keeps no child its writes' tangents
        live = _holds_rays(level_record.active)
        colour, children = jax.lax.cond(live, traced_level, skipped_level, rays, level_record, tmin)
        image = image.at[rays.pixel].add(colour)
        placed = level_record.next
        keeps = _holds_rays(jnp.stack([placed.fronts, placed.backs]) > 0)
        buffers = buffer.put_kept(buffers, plan, level, placed, children, keeps)
        buffers = buffer.spent(buffers, plan, level, chunk)  # this step's slots' tangents: 0
        # the next step's rays, read after this step's write (`buffer.step_rays`)
        return (image, buffers, buffer.step_rays(first, plan, *after, buffers)), None

    buffers = buffer.empty_buffers(rays, plan)
    level, chunk = plan.xs()
    rays = buffer.step_rays(first, plan, level[0], chunk[0], buffers)
    after = (jnp.roll(level, -1), jnp.roll(chunk, -1))
    init = (image, buffers, rays)
    return jax.lax.scan(one_step, init, (record.body, (level, chunk), after))[0][0]
