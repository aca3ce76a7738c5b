"""The fixed-depth Whitted recursion as level-wise masked ray batches, and `render`.

The lecture's recursive `traceRay` becomes a loop over ray *levels*: level l holds every ray spawned
at depth l, with its weight (the product of k_r, k_t along its path), the pixel it belongs to and
the medium it travels in. Each level is one intersection over its whole batch; the reflected and
refracted children of its hits are gathered into a fixed-capacity buffer for the next level
(compaction), so every level is the same program (one `lax.scan` body whatever the depth) and the
work grows with the rays that matter, not with 2^depth.
"""

import functools
import math
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float, Image
from ._devices import device_mesh, map_batch
from ._intersect import build_groups, intersect
from ._math import dot, face_forward, reflect, refract, safe_normalize, safe_pow
from ._scene import Features, Scene
from ._shading import Lights, Materials, shade
from ._validate import checked_scene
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


def _pad(rays: Rays, size: int) -> Rays:
    """Extend a batch with inactive rays to `size`."""
    extra = size - rays.active.shape[0]
    return Rays(*(jnp.concatenate([x, jnp.zeros((extra, *x.shape[1:]), x.dtype)]) for x in rays))


def _compact(rays: Rays, spare: Array, capacity: int) -> tuple[Rays, Array]:
    """Gather the active rays into the first slots of a buffer of `capacity`, then the `spare`
    rays (n,) into the slots left; also return how many *active* rays did not fit (they are
    dropped and must be reported). Spare rays carry zero weight: they add nothing to the image,
    only the derivative with respect to a coefficient at exactly 0, so they never overflow."""
    n_active = jnp.sum(rays.active)
    (first,) = jnp.nonzero(rays.active, size=capacity, fill_value=0)
    (rest,) = jnp.nonzero(spare, size=capacity, fill_value=0)
    slot = jnp.arange(capacity)
    index = jnp.where(slot < n_active, first, rest[jnp.clip(slot - n_active, 0, capacity - 1)])
    gathered = Rays(*(x[index] for x in rays))
    kept = gathered._replace(active=slot < n_active + jnp.sum(spare))
    return kept, jnp.maximum(n_active - capacity, 0).astype(jnp.int32)


_KEEP_SEARCHES = jax.checkpoint_policies.save_only_these_names("closest", "shadow")


def trace(
    scene: Scene,
    origins: Array,
    directions: Array,
    pixel: Array,
    active: Array | None,
    n_pixels: int,
    *,
    features: Features,
    depth: int,
    capacity: float,
    threshold: float,
    accelerate: bool = True,
) -> tuple[Float[Array, "n_pixels 3"], Array]:
    """Sum of the colours of all ray paths into their pixels, (n_pixels, 3), and the number of
    rays dropped because a level's buffer was full. Rays (n,) start at `origins` along unit
    `directions` towards `pixel`; `active` marks those to trace (None: all). `accelerate` traverses
    the meshes' BVH (refitted here to their triangles) instead of testing every triangle.

    With a finite `capacity` every level runs on a buffer of the same shape (the primary rays are
    padded to it, or compacted into it after level 0 when `capacity < 1`), so the levels are one
    `lax.scan`: one compiled body whatever the depth, rematerialised (`jax.checkpoint`) in the
    backward pass so a gradient keeps only each level's rays. `capacity=inf` unrolls the dense,
    uncompacted tree instead (buffers of 2^l N rays): the baseline the benchmarks compare with.
    """
    dtype = origins.dtype
    conv = scene.conventions
    absorb = conv.transmission == "absorb"
    groups = build_groups(scene.objects, features.kinds, accelerate)
    n = origins.shape[0]
    active = jnp.ones(n, bool) if active is None else active
    image = jnp.zeros((n_pixels, 3), dtype)
    no_drops = jnp.zeros((), jnp.int32)
    if not groups:  # an empty scene: every ray sees the background
        return image.at[pixel].add(jnp.where(active[:, None], scene.background, 0.0)), no_drops
    mats = Materials.of(scene.objects)
    corners = Materials.of_corners(scene.objects) if features.vertex_materials else None
    lights = Lights.of(scene.lights, dtype) if features.n_lights else None
    eps = ray_epsilon(scene, dtype)
    may_reflect = jnp.asarray(features.may_reflect)
    may_transmit = jnp.asarray(features.may_transmit)
    dense = math.isinf(capacity)
    ones = jnp.ones((n, 3), dtype)
    rays = Rays(origins, directions, ones, ones, pixel, active)

    def level(rays: Rays, tmin) -> tuple[Array, Rays | None, Array | None]:
        """One level: the colour (m, 3) each ray brings to its pixel, its children (2m or m) and
        which of them are spare (weight 0: see `_compact`)."""
        hit = intersect(groups, rays.origin, rays.direction, tmin, corners is not None)
        live = rays.active & hit.mask
        weight = rays.weight
        if absorb:  # Beer-style k_t^length for the segment just travelled inside a medium
            weight = weight * safe_pow(rays.medium, hit.t[:, None])
        d = rays.direction
        p = rays.origin + hit.t[:, None] * d
        n_facing = face_forward(hit.normal, d)
        mat = mats.at(hit.object_id)
        if corners is not None:  # per-vertex materials, blended at mesh hits (bary 0 elsewhere)
            on_mesh = jnp.sum(hit.bary, axis=-1) > 0
            mat = mat.where(on_mesh, corners.blend(hit.triangle, hit.bary))
        local = shade(
            p,
            n_facing,
            d,
            hit.object_id,
            mat,
            scene.ambient,
            lights,
            groups,
            mats.transmissive,
            eps,
            conv,
            transmissive_shadows=features.refraction,
            corner_transmissive=None if corners is None else corners.transmissive,
        )
        colour = jnp.where(
            live[:, None],
            weight * local,
            jnp.where(rays.active[:, None], rays.weight * scene.background, 0.0),
        )

        def spawn(origin, direction, child_weight, medium, mask):
            # a child of weight 0 (a traced coefficient that is 0, e.g. being fitted) is spare:
            # traced only where the buffer has room, so it never overflows it
            strength = jnp.max(jnp.abs(child_weight), axis=-1)
            active = mask & (strength > 0) & (strength >= threshold)
            spare = mask & (strength == 0) if threshold == 0 else jnp.zeros_like(mask)
            return Rays(origin, direction, child_weight, medium, rays.pixel, active), spare

        children = []
        if features.reflection:
            with jax.named_scope("reflection"):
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
            with jax.named_scope("refraction"):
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
            return colour, None, None
        rays_, spare = zip(*children)
        return colour, Rays(*(jnp.concatenate(x) for x in zip(*rays_))), jnp.concatenate(spare)

    if not (features.reflection or features.refraction):
        depth = 0
    if dense or depth == 0:  # every child is traced, spare ones included (no buffer to fill)
        colour, children, spare = level(rays, 0.0)
        image = image.at[rays.pixel].add(colour)
        for _ in range(depth):
            rays = children._replace(active=children.active | spare)
            colour, children, spare = level(rays, eps)
            image = image.at[rays.pixel].add(colour)
        return image, no_drops

    cap = max(1, math.ceil(capacity * n))
    tmins = jnp.full(depth + 1, eps).at[0].set(0.0)  # primary rays start at the eye
    if cap >= n:  # the primary rays fit the buffer: every level is the same program
        rays, dropped = _pad(rays, cap), no_drops
    else:
        colour, children, spare = level(rays, 0.0)
        image = image.at[rays.pixel].add(colour)
        rays, dropped = _compact(children, spare, cap)
        tmins = tmins[1:]

    # in the backward pass each level is recomputed, except the searches (which object a ray or a
    # shadow ray meets), whose results are kept: they have no gradient and cost most of the forward
    @functools.partial(jax.checkpoint, policy=_KEEP_SEARCHES)
    def body(carry, xs):
        image, rays, dropped = carry
        tmin, last = xs
        colour, children, spare = level(rays, tmin)
        image = image.at[rays.pixel].add(colour)
        children, lost = _compact(
            children._replace(active=children.active & ~last), spare & ~last, cap
        )
        return (image, children, dropped + lost), None

    last = jnp.arange(tmins.shape[0]) == tmins.shape[0] - 1  # the deepest children are not traced
    (image, _, dropped), _ = jax.lax.scan(body, (image, rays, dropped), (tmins, last))
    return image, dropped


class TraceOptions(NamedTuple):
    """The static settings of a compiled render (hashable: a jit static argument)."""

    features: Features
    depth: int
    capacity: float | None
    threshold: float
    accelerate: bool = True


def _row_blocks(cam, spp: int, blocks: int):
    """Primary rays dealt to `blocks` devices by image row, round-robin (each gets a share of the
    busy and the empty parts of the image): origins, directions, pixels and the active mask, each
    with a leading axis of `blocks`; rows padding the last round are inactive."""
    origins, directions, pixel = cam.primary_rays(spp)
    rows = -(-cam.height // blocks) * blocks
    per_row = cam.width * spp
    active = jnp.arange(rows * per_row) < origins.shape[0]

    def deal(x):
        x = jnp.concatenate([x, jnp.repeat(x[:1], rows * per_row - x.shape[0], axis=0)])
        x = x.reshape(rows // blocks, blocks, per_row, *x.shape[1:])
        return jnp.swapaxes(x, 0, 1).reshape(blocks, (rows // blocks) * per_row, *x.shape[3:])

    return tuple(deal(x) for x in (origins, directions, pixel, active))


def render_image(scene: Scene, options: TraceOptions, spp: int, mesh=None):
    """The traced body of `render`: the image (height, width, 3) and the rays dropped; with a
    device `mesh`, the image rows are spread over its devices."""
    cam = scene.camera
    n_pixels = cam.width * cam.height

    def run(rays, scene):
        return trace(scene, *rays, n_pixels, **options._asdict())

    if mesh is None:
        total, dropped = run((*cam.primary_rays(spp), None), scene)
    else:
        blocks = mesh.devices.size
        totals, dropped = map_batch(run, _row_blocks(cam, spp, blocks), scene, blocks, mesh)
        total, dropped = jnp.sum(totals, axis=0), jnp.max(dropped)
    return (total / spp).reshape(cam.height, cam.width, 3), dropped


_render = jax.jit(render_image, static_argnames=("options", "spp", "mesh"))


@functools.partial(jax.jit, static_argnames=("options",))
def _trace_rays(scene: Scene, origins, directions, options: TraceOptions):
    n = origins.shape[0]
    return trace(scene, origins, directions, jnp.arange(n), None, n, **options._asdict())


class DenseTreeWarning(UserWarning):
    """A render under jit or vmap fell back to the dense tree (see `run_with_retry`)."""


DENSE_WARNING = (
    "render under jit/vmap before any render of this scene structure outside them: the ray "
    "buffer cannot be sized, so the dense tree is traced (it never overflows, but ran 15x "
    "slower in 23x the memory on the showcase at 512x512). Render the scene once outside jit first (the "
    "buffer it needs is remembered; re-jit afterwards, as a jitted function keeps what it "
    "traced), or pass `capacity=`."
)

# The capacity that the last concrete run of each scene structure needed, by `structure_key`.
_needed: dict[tuple, float] = {}


def structure_key(tree, options: TraceOptions, *static) -> tuple:
    """What decides the rays a render spawns, apart from values: the pytree structure (kinds,
    camera size, conventions), leaf shapes, depth, threshold, BVH use and further `static`.
    Features are left out: a traced scene's differ from a concrete one's only in branches whose
    children have weight 0, which never take a slot from a child that counts (`_compact`)."""
    leaves, treedef = jax.tree.flatten(tree)
    shapes = tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves)
    return (treedef, shapes, options.depth, options.threshold, options.accelerate, *static)


def run_with_retry(call, options: TraceOptions, key: tuple | None = None):
    """`call(options) -> (result, dropped)` with the buffer rule of `render`'s `capacity`.

    `options.capacity` None is automatic: the capacity the last concrete run of the same
    structure (`key`) needed, else 1.0. Where the count of dropped rays can be read (concrete
    values, also under eager `grad`) an overflow is retried with twice the capacity and the
    capacity that sufficed is remembered. Under jit or vmap it cannot be read: the remembered
    capacity is used when there is one, else the dense tree (`capacity=inf`), which holds every
    ray of any scene; an explicit capacity that overflows there raises (`eqx.error_if`).
    """
    auto = options.capacity is None
    if auto:
        options = options._replace(capacity=_needed.get(key, 1.0))
    while True:
        result, dropped = call(options)
        if isinstance(dropped, jax.core.Tracer):
            if auto and key not in _needed:
                warnings.warn(DENSE_WARNING, DenseTreeWarning, stacklevel=4)
                return call(options._replace(capacity=math.inf))[0]
            return eqx.error_if(
                result,
                dropped > 0,
                "ray buffer overflow under a transformation: pass a larger `capacity`, or "
                "capacity=math.inf (the dense tree, which never overflows)",
            )
        if int(dropped) == 0:
            if auto:
                if len(_needed) > 256:  # many structures (a sweep over sizes): start afresh
                    _needed.clear()
                _needed[key] = options.capacity
            return result
        options = options._replace(capacity=2.0 * options.capacity)


def render(
    scene: Scene,
    *,
    depth: int = 5,
    spp: int = 1,
    capacity: float | None = None,
    threshold: float = 0.0,
    accelerate: bool = True,
    devices: Sequence[jax.Device] | None = None,
) -> Image:
    """Render `scene` as one compiled XLA program.

    **Arguments:**
    - `depth`: reflection/refraction levels after the primary hit (0: local shading only).
    - `spp`: samples per pixel on a deterministic stratified grid (a perfect square), box filter.
    - `capacity`: ray buffer size per level as a fraction of the primary rays; `inf` traces the
      dense tree. An overflow is retried with twice the capacity, never silently dropped. None
      (default): automatic, the capacity that the last concrete render of the same structure
      needed (1.0 at first); under jit or vmap with no such render yet, the dense tree
      (see `run_with_retry` and docs/speed.md).
    - `threshold`: rays whose path weight falls below it (all channels) are not traced.
    - `accelerate`: use a BVH for meshes with many triangles (else every triangle is tested).
    - `devices`: spread the image rows over these devices (e.g. `jax.devices()`); None: one device.

    **Returns:** linear RGB, shape (height, width, 3), row 0 at the top.
    """
    check_options(depth, capacity, threshold)
    scene.camera.sample_offsets(spp)  # validates spp before tracing
    scene = checked_scene(scene)
    features = Features.of(scene)
    mesh = device_mesh(devices)

    options = TraceOptions(features, depth, capacity, threshold, accelerate)
    key = structure_key(scene, options, "render", spp, mesh)
    return run_with_retry(lambda options: _render(scene, options, spp, mesh), options, key)


def trace_rays(
    scene: Scene,
    origins: Float[Array, "n 3"],
    directions: Float[Array, "n 3"],
    *,
    depth: int = 5,
    capacity: float | None = None,
    threshold: float = 0.0,
    accelerate: bool = True,
) -> Float[Array, "n 3"]:
    """Colours (n, 3) seen along the given rays (directions are normalised here)."""
    check_options(depth, capacity, threshold)
    dtype = jnp.result_type(float)
    origins = jnp.asarray(origins, dtype).reshape(-1, 3)
    directions = jnp.asarray(directions, dtype).reshape(-1, 3)
    if origins.shape != directions.shape:
        raise ValueError(
            f"trace_rays: origins {origins.shape} and directions {directions.shape} differ in shape"
        )
    scene = checked_scene(scene)
    features = Features.of(scene)
    directions = safe_normalize(directions)

    options = TraceOptions(features, depth, capacity, threshold, accelerate)
    key = structure_key((scene, origins), options, "trace_rays")
    call = lambda o: _trace_rays(scene, origins, directions, o)
    return run_with_retry(call, options, key)


def check_options(depth, capacity, threshold):
    """Validate the render options on the host, before anything is traced."""
    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 0:
        raise ValueError(f"depth must be an integer >= 0, got {depth!r}")
    if capacity is not None and not capacity > 0:
        raise ValueError(f"capacity must be None or > 0, got {capacity!r}")
    if not threshold >= 0:
        raise ValueError(f"threshold must be >= 0, got {threshold!r}")
