"""The fixed-depth Whitted recursion as level-wise masked ray batches, and `render`.

The lecture's recursive `traceRay` becomes a loop over ray *levels*: level l holds every ray spawned
at depth l, with its weight (the product of k_r, k_t along its path), the pixel it belongs to and
the medium it travels in. Each level is one intersection over its whole batch; the reflected and
refracted children of its hits are gathered into a fixed-capacity buffer for the next level
(compaction), so the program grows linearly with depth and the work with the rays that matter.
"""

import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float, Image
from ._intersect import build_groups, intersect, scene_bvh
from ._math import dot, face_forward, reflect, refract, safe_normalize, safe_pow
from ._scene import Features, Scene
from ._shading import Lights, Materials, shade
from .geometry import Cone, TriangleMesh


class Rays(NamedTuple):
    """A level's ray batch: origins and unit directions (n, 3), path weights (n, 3), the k_t of the
    medium each ray travels in (n, 3; 1 in air), target pixels (n,) and the active mask (n,)."""

    origin: Array
    direction: Array
    weight: Array
    medium: Array
    pixel: Array
    active: Array


def scene_extent(scene: Scene) -> Array:
    """A length bounding the scene's coordinates (objects and camera), for scaling RAY_EPSILON."""
    sizes = [jnp.max(jnp.abs(scene.camera.position))]
    for obj in scene.objects:
        if isinstance(obj, TriangleMesh):
            sizes.append(jnp.max(jnp.abs(obj.triangles()[0])))
        else:
            reach = 1.0
            if isinstance(obj, Cone):
                reach = jnp.maximum(obj.height, jnp.maximum(obj.bottom_radius, obj.top_radius))
            linear = jnp.sqrt(jnp.sum(obj.transform[:3, :3] ** 2))
            sizes.append(jnp.max(jnp.abs(obj.transform[:3, 3])) + linear * reach)
    return jax.lax.stop_gradient(jnp.max(jnp.stack(sizes)))


# The default offset as a fraction of the scene's extent: ~90 float32 ulps of the largest coordinate,
# the same in float64 so that both precisions trace the same geometry.
RELATIVE_EPSILON = 1e-5


def ray_epsilon(scene: Scene, dtype) -> Array:
    """The self-intersection offset: the conventions' absolute value, or scaled with the scene."""
    if scene.conventions.ray_epsilon is not None:
        return jnp.asarray(scene.conventions.ray_epsilon, dtype)
    return RELATIVE_EPSILON * jnp.maximum(scene_extent(scene), jnp.finfo(dtype).tiny)


def _compact(rays: Rays, capacity: int) -> tuple[Rays, Array]:
    """Gather the active rays into the first slots of a buffer of `capacity`; also return how many
    active rays did not fit (they are dropped and must be reported)."""
    count = jnp.sum(rays.active)
    if rays.active.shape[0] <= capacity:
        return rays, jnp.zeros((), count.dtype)
    (index,) = jnp.nonzero(rays.active, size=capacity, fill_value=0)
    gathered = Rays(*(x[index] for x in rays))
    kept = gathered._replace(active=jnp.arange(capacity) < count)
    return kept, jnp.maximum(count - capacity, 0)


def trace(
    scene: Scene,
    features: Features,
    origins: Array,
    directions: Array,
    pixel: Array,
    n_pixels: int,
    *,
    depth: int,
    capacity: float,
    threshold: float,
    bvh=None,
) -> tuple[Float[Array, "n_pixels 3"], Array]:
    """Sum of the colours of all ray paths into their pixels, (n_pixels, 3), and the number of
    rays dropped because a level's buffer was full. `bvh` accelerates the mesh group."""
    dtype = origins.dtype
    conv = scene.conventions
    absorb = conv.transmission == "absorb"
    groups = build_groups(scene.objects, features.kinds, bvh)
    mats = Materials.of(scene.objects)
    lights = Lights.of(scene.lights, dtype) if features.n_lights else None
    eps = ray_epsilon(scene, dtype)
    may_reflect = jnp.asarray(features.may_reflect)
    may_transmit = jnp.asarray(features.may_transmit)
    n = origins.shape[0]
    cap = max(1, math.ceil(capacity * n))

    ones = jnp.ones((n, 3), dtype)
    rays = Rays(origins, directions, ones, ones, pixel, jnp.ones(n, bool))
    image = jnp.zeros((n_pixels, 3), dtype)
    dropped = jnp.zeros((), jnp.int32)
    tmin = 0.0
    for level in range(depth + 1):
        if not groups:
            image = image.at[rays.pixel].add(
                jnp.where(rays.active[:, None], rays.weight * scene.background, 0.0)
            )
            break
        hit = intersect(groups, rays.origin, rays.direction, tmin)
        live = rays.active & hit.mask
        weight = rays.weight
        if absorb:  # Beer-style k_t^length for the segment just travelled inside a medium
            weight = weight * safe_pow(rays.medium, hit.t[:, None])
        d = rays.direction
        p = rays.origin + hit.t[:, None] * d
        n_facing = face_forward(hit.normal, d)
        mat = mats.at(hit.object_id)
        local = shade(
            p,
            n_facing,
            d,
            mat,
            scene.ambient,
            lights,
            groups,
            mats.transmissive,
            eps,
            conv,
            transmissive_shadows=features.refraction,
        )
        colour = jnp.where(
            live[:, None],
            weight * local,
            jnp.where(rays.active[:, None], rays.weight * scene.background, 0.0),
        )
        image = image.at[rays.pixel].add(colour)
        if level == depth:
            break

        def spawn(origin, direction, child_weight, medium, mask):
            if threshold > 0:
                mask = mask & (jnp.max(jnp.abs(child_weight), axis=-1) >= threshold)
            return Rays(origin, direction, child_weight, medium, rays.pixel, mask)

        children = []
        if features.reflection:
            children.append(
                spawn(
                    p + eps * n_facing,
                    reflect(d, n_facing),
                    weight * mat.reflective,
                    rays.medium,
                    live & may_reflect[hit.object_id],
                )
            )
        if features.refraction:
            entering = dot(d, hit.normal) < 0
            eta = jnp.where(entering, 1.0 / mat.index, mat.index)
            direction, ok = refract(d, n_facing, eta)
            child_weight = weight if absorb else weight * mat.transmissive
            medium = jnp.where(entering[:, None], mat.transmissive, 1.0)
            children.append(
                spawn(
                    p - eps * n_facing,
                    direction,
                    child_weight,
                    medium,
                    live & ok & may_transmit[hit.object_id],
                )
            )
        if not children:
            break
        rays = Rays(*(jnp.concatenate(x) for x in zip(*children)))
        rays, lost = _compact(rays, cap)
        dropped = dropped + lost.astype(dropped.dtype)
        tmin = eps
    return image, dropped


_STATIC = ("features", "depth", "spp", "capacity", "threshold")


@functools.partial(jax.jit, static_argnames=_STATIC)
def _render(
    scene: Scene, features: Features, bvh, depth: int, spp: int, capacity: float, threshold: float
) -> tuple[Image, Array]:
    cam = scene.camera
    origins, directions, pixel = cam.primary_rays(spp)
    total, dropped = trace(
        scene,
        features,
        origins,
        directions,
        pixel,
        cam.width * cam.height,
        depth=depth,
        capacity=capacity,
        threshold=threshold,
        bvh=bvh,
    )
    return (total / spp).reshape(cam.height, cam.width, 3), dropped


@functools.partial(jax.jit, static_argnames=_STATIC)
def _trace_rays(
    scene: Scene,
    features: Features,
    bvh,
    origins,
    directions,
    depth: int,
    spp: int,
    capacity: float,
    threshold: float,
) -> tuple[Array, Array]:
    n = origins.shape[0]
    return trace(
        scene,
        features,
        origins,
        directions,
        jnp.arange(n),
        n,
        depth=depth,
        capacity=capacity,
        threshold=threshold,
        bvh=bvh,
    )


def _run(fn, scene: Scene, accelerate: bool, capacity: float, **options):
    """Call a compiled tracer; on buffer overflow retry with twice the capacity (host values), or
    raise under an outer transformation (jit, grad) where the count cannot be read."""
    features = Features.of(scene)
    bvh = scene_bvh(scene.objects) if accelerate else None
    while True:
        result, dropped = fn(scene, features, bvh, capacity=capacity, **options)
        if isinstance(dropped, jax.core.Tracer):
            return eqx.error_if(
                result, dropped > 0, "ray buffer overflow: raise `capacity` (rays were dropped)"
            )
        if int(dropped) == 0:
            return result
        capacity *= 2.0


def render(
    scene: Scene,
    *,
    depth: int = 5,
    spp: int = 1,
    capacity: float = 1.0,
    threshold: float = 0.0,
    accelerate: bool = True,
) -> Image:
    """Render `scene` as one compiled XLA program.

    **Arguments:**
    - `depth`: reflection/refraction levels after the primary hit (0: local shading only).
    - `spp`: samples per pixel on a deterministic stratified grid (a perfect square), box filter.
    - `capacity`: ray buffer size per level as a fraction of the primary rays; an overflow is
      retried with twice the capacity, never silently dropped.
    - `threshold`: rays whose path weight falls below it (all channels) are not traced.
    - `accelerate`: use a BVH for meshes with many triangles (else every triangle is tested).

    **Returns:** linear RGB, shape (height, width, 3), row 0 at the top.
    """
    _check_options(depth, capacity, threshold)
    scene.camera.sample_offsets(spp)  # validates spp before tracing
    return _run(_render, scene, accelerate, capacity, depth=depth, spp=spp, threshold=threshold)


def trace_rays(
    scene: Scene,
    origins: Float[Array, "n 3"],
    directions: Float[Array, "n 3"],
    *,
    depth: int = 5,
    capacity: float = 1.0,
    threshold: float = 0.0,
    accelerate: bool = True,
) -> Float[Array, "n 3"]:
    """Colours (n, 3) seen along the given rays (directions are normalised here)."""
    _check_options(depth, capacity, threshold)
    dtype = jnp.result_type(float)
    origins = jnp.asarray(origins, dtype).reshape(-1, 3)
    directions = jnp.asarray(directions, dtype).reshape(-1, 3)
    if origins.shape != directions.shape:
        raise ValueError(
            f"trace_rays: origins {origins.shape} and directions {directions.shape} differ in shape"
        )
    run = functools.partial(_trace_rays, origins=origins, directions=safe_normalize(directions))
    return _run(run, scene, accelerate, capacity, depth=depth, spp=1, threshold=threshold)


def _check_options(depth, capacity, threshold):
    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 0:
        raise ValueError(f"depth must be an integer >= 0, got {depth!r}")
    if not capacity > 0:
        raise ValueError(f"capacity must be > 0, got {capacity!r}")
    if not threshold >= 0:
        raise ValueError(f"threshold must be >= 0, got {threshold!r}")
