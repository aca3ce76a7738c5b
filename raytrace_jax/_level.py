"""One level of the recursion, as both the search and the replay see it: the scene as tables the
tracer reads (`World`), what a ray batch's hits are (`surface`) and which rays they spawn (`spawn`).

The search (`_search.py`) runs these on `stop_gradient(scene)` to decide which rays exist; the
replay (`_replay.py`) runs the same functions on the live scene to compute their values, so the
two agree on every ray by construction.
"""

import dataclasses
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from ._conventions import Conventions
from ._custom_types import Array
from ._intersect import Hit, build_groups
from ._materials import RGB_FIELDS
from ._math import dot, face_forward, fresnel_dielectric, reflect, refract, safe_pow
from ._scene import Features, Scene
from ._shading import Lights, Materials
from ._texture_mapping import MappedField, apply_textures, mapped_fields, mesh_corner_uv
from .geometry._group import AbstractGroup
from .geometry._shape import kinds_of


class Rays(NamedTuple):
    """A level's ray batch: origins and unit directions (n, 3), path weights (n, 3), the
    transmittance per unit length of the medium each ray travels in (n, 3; 1 in air, see
    `medium_inside`), target pixels (n,) and the active mask (n,)."""

    origin: Array
    direction: Array
    weight: Array
    medium: Array
    pixel: Array
    active: Array


def primary(origins: Array, directions: Array, pixel: Array, active: Array | None) -> Rays:
    """The level-0 batch: weight 1, in air; `active` None traces every ray."""
    n = origins.shape[0]
    ones = jnp.ones((n, 3), origins.dtype)
    active = jnp.ones(n, bool) if active is None else active
    return Rays(origins, directions, ones, ones, pixel, active)


def pad(rays: Rays, size: int) -> Rays:
    """Extend a batch with inactive rays to `size`."""
    extra = size - rays.active.shape[0]
    return Rays(*(jnp.concatenate([x, jnp.zeros((extra, *x.shape[1:]), x.dtype)]) for x in rays))


def scene_extent(scene: Scene) -> Array:
    """A length bounding the scene's coordinates (objects and camera), for scaling RAY_EPSILON."""
    sizes = [jnp.max(jnp.abs(scene.camera.position))[None]] + [
        kind.extents([o for o in scene.objects if type(o) is kind])
        for kind in kinds_of(scene.objects)
    ]
    return jax.lax.stop_gradient(jnp.max(jnp.concatenate(sizes)))


# The default offset as a fraction of the scene's extent: ~90 float32 ulps of the largest coordinate,
# the same in float64 so that both precisions trace the same geometry.
RELATIVE_EPSILON = 1e-5
# No offset below this many machine epsilons of the extent: a hit point is rounded by a few ulps of
# its coordinates, so a smaller offset (the UT 2026 preset's 1e-8 in float32) starts secondary rays
# behind their surface (shadow acne). In float64 the floor is 1.4e-14 x the extent, far below 1e-8.
FLOOR_EPSILONS = 64


def ray_epsilon(scene: Scene, dtype) -> Array:
    """The self-intersection offset: the conventions' absolute value, or scaled with the scene;
    never below FLOOR_EPSILONS machine epsilons of the scene's extent in `dtype`."""
    extent = jnp.maximum(scene_extent(scene), jnp.finfo(dtype).tiny)
    floor = FLOOR_EPSILONS * jnp.finfo(dtype).eps * extent
    if scene.conventions.ray_epsilon is not None:
        return jnp.maximum(jnp.asarray(scene.conventions.ray_epsilon, dtype), floor)
    return jnp.maximum(RELATIVE_EPSILON * extent, floor)


class World(eqx.Module):
    """The scene as the tracer reads it: one group of primitives per kind, the material table (and
    the mesh corners' one, for per-vertex materials), the light table, the ray offset `eps`, and
    the static switches that shape the program."""

    groups: tuple[AbstractGroup, ...]
    materials: Materials
    corners: Materials | None
    lights: Lights | None
    eps: Array
    background: Array
    ambient: Array
    conventions: Conventions = eqx.field(static=True)
    features: Features = eqx.field(static=True)
    threshold: float = eqx.field(static=True)
    # per object: its column among the objects whose k_t lets shadow rays through, or -1
    slots: tuple[int, ...] = eqx.field(static=True)
    mapped: tuple[MappedField, ...] = ()  # the material fields given as textures
    corner_uv: Array | None = None  # uv of the mesh triangles' corners, where a mesh is mapped

    @property
    def barycentrics(self) -> bool:
        """Whether hits on meshes need where on their triangle they are (per-vertex materials or
        uv)."""
        return self.corners is not None or self.corner_uv is not None

    @property
    def crossed_items(self) -> bool:
        """Whether the replay needs which item a shadow ray crosses (a see-through mesh that
        blends its corners' k_t), not only whether it crosses each see-through object."""
        if self.corners is None:
            return False
        see_through = [i for i, column in enumerate(self.slots) if column >= 0]
        return any(g.shape.blends_corners for g in self.groups if set(g.members) & set(see_through))

    @property
    def buffered(self) -> bool:
        """Whether some group has bounds: rays that form a pencil search its light buffer."""
        return any(g.bounds is not None for g in self.groups)

    def for_replay(self) -> "World":
        """This world without what only the search reads (the BVHs and light buffers' bounds),
        but where the UT 2026 shadows search in the replay (`shadows_searched_in_replay`)."""
        if self.shadows_searched_in_replay:
            return self
        bare = lambda g: dataclasses.replace(g, bvh=None, bounds=None)
        return dataclasses.replace(self, groups=tuple(map(bare, self.groups)))

    @property
    def absorb(self) -> bool:
        """k_t^length along rays and shadow rays inside objects (the UT 2026 convention)."""
        return self.conventions.transmission == "absorb"

    @property
    def shadows_searched_in_replay(self) -> bool:
        """The UT 2026 shadows walk the ray from hit to hit, with gradients in the lengths: they
        are not recorded but computed whole (search included) where the replay needs them."""
        return self.absorb


def world_of(scene: Scene, features: Features, threshold: float, accelerate: bool) -> World:
    """The `World` of a scene whose static structure is `features`."""
    dtype = jnp.result_type(float)
    groups = build_groups(scene.objects, features.kinds, accelerate)
    see_through = features.refraction and scene.conventions.shadows == "transmissive"
    columns = iter(range(len(features.may_transmit)))
    slots = tuple(next(columns) if see_through and may else -1 for may in features.may_transmit)
    return World(
        groups,
        Materials.of(scene.objects) if groups else None,
        Materials.of_corners(scene.objects) if features.vertex_materials else None,
        Lights.of(scene.lights, dtype) if features.n_lights else None,
        ray_epsilon(scene, dtype),
        scene.background,
        scene.ambient,
        scene.conventions,
        features,
        threshold,
        slots,
        mapped_fields(scene.objects) if features.textured else (),
        mesh_corner_uv(scene.objects) if features.textured else None,
    )


class Surface(NamedTuple):
    """A batch's hits as shading sees them: `live` (n,) rays that hit, their `weight` (n, 3) on
    arrival (after absorption in the medium travelled), points `p` (n, 3), unit normals facing
    the ray (n, 3), and per-ray materials."""

    live: Array
    weight: Array
    p: Array
    normal: Array
    material: Materials


def surface(world: World, rays: Rays, hit: Hit) -> Surface:
    """Where and on what material each ray of the batch lands."""
    weight = rays.weight
    if world.absorb or world.features.absorption:  # the medium's transmittance^length travelled
        weight = weight * safe_pow(rays.medium, hit.t[:, None])
    mat = world.materials.at(hit.object_id)
    if world.corners is not None:  # per-vertex materials, blended at mesh hits (bary 0 elsewhere)
        on_mesh = jnp.sum(hit.bary, axis=-1) > 0
        mat = mat.where(on_mesh, world.corners.blend(hit.triangle, hit.bary))
    p = rays.origin + hit.t[:, None] * rays.direction
    if world.mapped:
        mat = apply_textures(world.mapped, mat, hit, p, world.corner_uv, RGB_FIELDS)
    normal = face_forward(hit.normal, rays.direction)
    return Surface(rays.active & hit.mask, weight, p, normal, mat)


def spawn(world: World, rays: Rays, hit: Hit, s: Surface) -> tuple[Rays | None, Array | None]:
    """The reflected and refracted children of a batch (concatenated in that order: 2n or n rays)
    and which of them are *spare*: of weight 0 (a traced coefficient that is 0, e.g. being
    fitted), traced only where a buffer has room, so they never overflow it. None, None where the
    scene compiles no branch."""
    f = world.features
    d, eps = rays.direction, world.eps
    children = []

    def child(origin, direction, weight, medium, mask):
        if world.absorb or f.absorption:  # the length that the offset origin skips, to first
            # order dot(origin - p, direction), is in the medium too: |p_next - p| is the segment
            weight = weight * safe_pow(
                medium, jnp.maximum(dot(origin - s.p, direction), 0.0)[:, None]
            )
        strength = jnp.max(jnp.abs(weight), axis=-1)
        active = mask & (strength > 0) & (strength >= world.threshold)
        spare = mask & (strength == 0) if world.threshold == 0 else jnp.zeros_like(mask)
        children.append((Rays(origin, direction, weight, medium, rays.pixel, active), spare))

    entering, eta = (None, None)
    if f.refraction or f.any_fresnel:  # one eta for Snell's law and the Fresnel weights
        entering, eta = relative_index(d, hit.normal, s.material.index)
    k_reflect, k_refract = branch_weights(world, d, eta if f.any_fresnel else None, hit, s)
    if f.reflection:
        with jax.named_scope("reflection"):
            child(
                s.p + eps * s.normal,
                reflect(d, s.normal),
                s.weight * k_reflect,
                rays.medium,
                s.live & jnp.asarray(f.may_reflect)[hit.object_id],
            )
    if f.refraction:
        with jax.named_scope("refraction"):
            direction, ok = refract(d, s.normal, eta)
            child(
                s.p - eps * s.normal,
                direction,
                s.weight * k_refract,
                jnp.where(entering[:, None], medium_inside(world, s.material), 1.0),
                s.live & ok & jnp.asarray(f.may_transmit)[hit.object_id],
            )
    if not children:
        return None, None
    rays_, spare = zip(*children)
    return Rays(*(jnp.concatenate(x) for x in zip(*rays_))), jnp.concatenate(spare)


def branch_weights(
    world: World, d: Array, eta: Array | None, hit: Hit, s: Surface
) -> tuple[Array, Array]:
    """The weights (n, 3) of the reflected and the refracted child of rays of direction d
    relative to their parent: k_r and k_t (1 under the UT 2026 rule, where k_t acts along the
    ray inside), times F and (1 - F) eta^2 on a Fresnel material (F = `fresnel_dielectric`,
    eta = n_i / n_t (n,), None where no material is Fresnel; the eta^2 radiance scaling unless
    `Conventions.radiance_scaling` is off)."""
    mat = s.material
    k_reflect = mat.reflective
    k_refract = jnp.ones_like(k_reflect) if world.absorb else mat.transmissive
    if eta is None:
        return k_reflect, k_refract
    with jax.named_scope("fresnel"):
        f = fresnel_dielectric(jnp.clip(-dot(d, s.normal), 0.0, 1.0), eta)
        passed = (1.0 - f) * eta**2 if world.conventions.radiance_scaling else 1.0 - f
        on = jnp.asarray(world.features.fresnel)[hit.object_id]
        return (
            k_reflect * jnp.where(on, f, 1.0)[:, None],
            k_refract * jnp.where(on, passed, 1.0)[:, None],
        )


def medium_inside(world: World, mat: Materials) -> Array:
    """The transmittance per unit length (n, 3) inside the materials `mat`: k_t under the UT 2026
    rule, times exp(-sigma) for a Beer-Lambert absorption sigma; 1 where neither applies."""
    medium = mat.transmissive if world.absorb else jnp.ones_like(mat.transmissive)
    if world.features.absorption:
        with jax.named_scope("absorption"):
            medium = medium * jnp.exp(-mat.absorption)
    return medium


def relative_index(d: Array, outward: Array, index: Array) -> tuple[Array, Array]:
    """Whether rays of direction d enter the surface of outward normal `outward`, and eta =
    n_incident / n_transmitted for a medium of `index` in air."""
    entering = dot(d, outward) < 0
    return entering, jnp.where(entering, 1.0 / index, index)


def buffer_size(capacity: float, n: int) -> int:
    """Slots per level for a capacity given as a fraction of the n primary rays."""
    return max(1, math.ceil(capacity * n))
