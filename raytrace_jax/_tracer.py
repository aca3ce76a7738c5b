"""The fixed-depth Whitted recursion as level-wise masked ray batches, and `render`.

The lecture's recursive `traceRay` becomes a loop over ray *levels*: level l holds every ray spawned
at depth l, with its weight (the product of k_r, k_t along its path), the pixel it belongs to and
the medium it travels in. Rendering is two passes over the levels: a *search* (`_search.py`) on
`stop_gradient(scene)` that decides which rays exist and what each meets, returning integers only
(a `Record`), and a *replay* (`_replay.py`) that recomputes every value along the record as
straight-line differentiable code. Each level's children are gathered into a fixed-capacity buffer
for the next (compaction, `_buffer.py`), so every level is the same program (one `lax.scan` body
whatever the depth and the capacity) and the work grows with the rays that matter, not with
2^depth.
"""

import functools
import inspect
import math
import warnings
from collections.abc import Callable, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from ._buffer import check_ray_count
from ._custom_types import Array, Float, Image
from ._devices import device_mesh, map_batch
from ._dispersion import WAVELENGTHS, is_dispersive, spectral
from ._edges import EdgeGradients, crossing_slots, edge_term
from ._level import Rays, World, buffer_size, primary, world_of
from ._math import safe_normalize
from ._replay import replay as replay_levels
from ._scene import Features, Scene
from ._search import Record
from ._search import search as search_levels
from ._validate import IdentityMemo, checked_scene, frozen
from ._warp import frame_fixed, warp_term


class TraceOptions(NamedTuple):
    """The static settings of a compiled render (hashable: a jit static argument)."""

    features: Features
    depth: int
    capacity: float | None
    threshold: float
    accelerate: bool = True
    wavelengths: int = WAVELENGTHS  # spectral samples of a dispersive scene (`_dispersion.py`)


def scene_world(scene: Scene, options: TraceOptions) -> World:
    """The stacked `World` of a scene (built once per render: search and replay share it)."""
    return world_of(scene, options.features, options.threshold, options.accelerate)


def search_rays(world: World, rays: Rays, options: TraceOptions, eye=None) -> Record:
    """The search of `options.depth` levels from the primary `rays` (no gradient), which leave
    the `eye` (3,) if given."""
    world = jax.lax.stop_gradient(world)  # stacked: few leaves
    return search_levels(world, rays, options.depth, options.capacity, eye)


def replay_rays(world: World, rays: Rays, record: Record, n_pixels: int) -> Array:
    """The image (n_pixels, 3) along a `record` of `search_rays` for the same rays."""
    return replay_levels(world.for_replay(), rays, record, n_pixels)


def trace(
    scene: Scene,
    origins: Array,
    directions: Array,
    pixel: Array,
    active: Array | None,
    n_pixels: int,
    **options,
) -> tuple[Float[Array, "n_pixels 3"], Record]:
    """Sum of the colours of all ray paths into their pixels, (n_pixels, 3), and the search's
    record (with the rays dropped because a level's buffer was full). Rays (n,) start at
    `origins` along unit `directions` towards `pixel`; `active` marks those to trace (None:
    all); `options` are the fields of `TraceOptions`. The replay of the search."""
    options = TraceOptions(**options)
    rays = primary(origins, directions, pixel, active)
    world = scene_world(scene, options)
    record = search_rays(world, rays, options)
    return replay_rays(world, rays, record, n_pixels), record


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


def _primary(cam, spp: int, mesh) -> tuple:
    """The primary rays (origins, directions, pixels, active); with a device `mesh`, dealt to
    its devices (a leading block axis)."""
    if mesh is None:
        return (*cam.primary_rays(spp), None)
    return _row_blocks(cam, spp, mesh.devices.size)


def _per_block(fn, mesh, batched, scene):
    """`fn(batched, scene)`, mapped over the device blocks of `batched` with a `mesh`."""
    if mesh is None:
        return fn(batched, scene)
    return map_batch(fn, batched, scene, mesh.devices.size, mesh)


def search_image(scene: Scene, options: TraceOptions, spp: int, mesh=None) -> Record:
    """The search of `render` (integers only; a leading block axis with a device `mesh`)."""
    return _search_world(scene_world(scene, options), scene.camera, options, spp, mesh)


def _search_world(world: World, cam, options: TraceOptions, spp: int, mesh) -> Record:
    search = lambda r, w: search_rays(w[0], primary(*r), options, w[1])
    return _per_block(search, mesh, _primary(cam, spp, mesh), (world, cam.position))


def replay_image(scene: Scene, record: Record, options: TraceOptions, spp: int, mesh=None):
    """The image (height, width, 3) along a `search_image` record of the same scene structure."""
    return _replay_world(scene_world(scene, options), scene.camera, record, spp, mesh)


def _replay_world(world: World, cam, record: Record, spp: int, mesh):
    n_pixels = cam.width * cam.height
    run = lambda b, w: replay_rays(w, primary(*b[0]), b[1], n_pixels)
    total = _per_block(run, mesh, (_primary(cam, spp, mesh), record), world)
    if mesh is not None:
        total = jnp.sum(total, axis=0)
    return (total / spp).reshape(cam.height, cam.width, 3)


def render_image(scene: Scene, options: TraceOptions, spp: int, mesh=None):
    """The traced body of `render`: the image (height, width, 3) and the search's record; with a
    device `mesh`, the image rows are spread over its devices. A dispersive scene is the
    spectral mixture of one such image per wavelength sample."""
    if is_dispersive(scene):
        one = lambda s: render_image(s, options, spp, mesh)
        return spectral(one, scene, options.wavelengths)
    world = scene_world(scene, options)
    record = _search_world(world, scene.camera, options, spp, mesh)
    return _replay_world(world, scene.camera, record, spp, mesh), record


_render = jax.jit(render_image, static_argnames=("options", "spp", "mesh"))
_search_image = jax.jit(search_image, static_argnames=("options", "spp", "mesh"))
_replay_image = jax.jit(replay_image, static_argnames=("options", "spp", "mesh"))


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


# a frozen scene's treedef and leaf signatures (10,021 leaves at 1,000 spheres: 26 ms to read)
_signatures = IdentityMemo()


def structure_key(tree, options: TraceOptions, *static) -> tuple:
    """What decides the rays a render spawns, apart from values: the pytree structure (kinds,
    camera size, conventions), leaf shapes, depth, threshold, BVH use and further `static`.
    Features are left out: a traced scene's differ from a concrete one's only in branches whose
    children have weight 0, which never take a slot from a child that counts (`_buffer.py`)."""
    signature = _signatures.get(tree)
    if signature is None:
        leaves, treedef = jax.tree.flatten(tree)
        signature = (treedef, tuple(map(_signature, leaves)))
        _signatures.put(tree, signature, frozen(tree, leaves))  # one flatten, not two
    return (*signature, options.depth, options.threshold, options.accelerate, *static)


def _signature(x) -> tuple:
    """A leaf's shape and dtype (arrays have them; Python numbers are asked through jnp)."""
    try:
        return x.shape, x.dtype
    except AttributeError:
        return jnp.shape(x), jnp.result_type(x)


# The remembered capacity: what the last concrete run needed, with room for parameters that move a
# few rays (a fit), in steps of GRAIN of the primary rays (a few distinct programs per structure).
HEADROOM = 1.25
GRAIN = 1 / 64


def _sufficient(record: Record, depth: int) -> float:
    """The capacity a structure is remembered with after a run that produced `record` (of
    `depth` levels): `HEADROOM` times what it needed, c, or 1/floor(1/c) where that traces fewer
    slots in all. Each step traces a buffer, and the primary level takes ceil(1/c) steps, the
    last part empty, at c, or floor(1/c) full ones at 1/floor(1/c) (`_buffer.py`)."""
    fraction = float(jnp.max(record.needed)) / record.size
    c = max(GRAIN, math.ceil(fraction * HEADROOM / GRAIN) * GRAIN)
    if c >= 1:
        return c
    n = record.size

    def slots(capacity):  # (primary steps + depth) x the buffer
        cap = buffer_size(capacity, n)
        return (-(-n // cap) + depth) * cap

    return min((c, 1 / math.floor(1 / c)), key=slots)


def run_with_retry(call, options: TraceOptions, key: tuple | None = None):
    """`call(options) -> (result, record)` with the buffer rule of `render`'s `capacity`.

    `options.capacity` None is automatic: the first concrete run of a structure (`key`) searches
    with capacity 1.0 and remembers `HEADROOM` times what its largest level needed; later runs
    use that (a second compile, not a second search in the first call: the first render is what
    a command-line user waits for). Different buffer sizes compile to different programs, whose
    images may differ in the last bit. Where the count of dropped rays can be read (concrete
    values) an overflow is retried with a buffer that holds what the failed run asked for, at
    least twice as large, and remembered. Under jit or vmap it cannot be read:
    the remembered capacity is used when there is one, else the dense tree (`capacity=inf`),
    which holds every ray of any scene; a capacity that overflows there raises (`eqx.error_if`).
    """
    auto = options.capacity is None
    if auto:
        options = options._replace(capacity=_needed.get(key, 1.0))
    grown = False
    while True:
        result, record = call(options)
        dropped = jnp.max(record.dropped)
        if isinstance(dropped, jax.core.Tracer):
            if auto and key not in _needed and options.depth > 0:
                warnings.warn(DENSE_WARNING, DenseTreeWarning, stacklevel=4)
                return call(options._replace(capacity=math.inf))[0]
            return eqx.error_if(
                result,
                dropped > 0,
                "ray buffer overflow under a transformation: pass a larger `capacity`, or "
                "capacity=math.inf (the dense tree, which never overflows)",
            )
        if int(dropped) > 0:
            grown = True
            options = options._replace(
                capacity=max(2.0 * options.capacity, _sufficient(record, options.depth))
            )
            continue
        if auto:
            if key not in _needed:  # the first run of this structure sizes its buffer
                if len(_needed) > 256:  # many structures (a sweep over sizes): start afresh
                    _needed.clear()
                _needed[key] = _sufficient(record, options.depth)
            elif grown:
                _needed[key] = options.capacity
        return result


def trace_options(
    features, depth, capacity, threshold, accelerate, wavelengths: int = WAVELENGTHS
) -> TraceOptions:
    """Checked `TraceOptions`; depth 0 for a scene that spawns no ray (no branch)."""
    check_options(depth, capacity, threshold)
    if isinstance(wavelengths, bool) or not isinstance(wavelengths, int) or wavelengths < 1:
        raise ValueError(f"wavelengths must be an integer >= 1, got {wavelengths!r}")
    if not (features.reflection or features.refraction):
        depth = 0
    return TraceOptions(features, depth, capacity, threshold, accelerate, wavelengths)


def one_level(options: TraceOptions) -> TraceOptions:
    """At depth 0 the capacity changes nothing: one value, so that no capacity recompiles it."""
    return options if options.depth else options._replace(capacity=1.0)


def render(
    scene: Scene,
    *,
    depth: int = 5,
    spp: int = 1,
    capacity: float | None = None,
    threshold: float = 0.0,
    accelerate: bool = True,
    devices: Sequence[jax.Device] | None = None,
    gradients: str | EdgeGradients = "plain",
    wavelengths: int = WAVELENGTHS,
) -> Image:
    """Render `scene` as one XLA program: the search, then the differentiable replay along its
    record (`search` and `replay` run the two halves apart).

    **Arguments:**

    - `depth`: reflection/refraction levels after the primary hit (0: local shading only).
    - `spp`: samples per pixel on a deterministic stratified grid (a perfect square), box filter.
    - `capacity`: ray buffer size per level as a fraction of the primary rays; `inf` traces the
      dense tree. An overflow is retried with a larger buffer, never silently dropped. None
      (default): automatic, sized from the earlier concrete renders of the same structure
      (1.0 at first); under jit or vmap with no such render yet, the dense tree
      (see `run_with_retry` and docs/speed.md).
    - `threshold`: rays whose path weight falls below it (all channels) are not traced.
    - `accelerate`: use a BVH for meshes with many triangles and for kinds with many objects
      (else every triangle and object is tested).
    - `devices`: spread the image rows over these devices (e.g. `jax.devices()`); None: one device.
    - `gradients`: `"plain"`, AD of the samples (the image's derivative misses what edges that
      move contribute to the pixel integrals); `"edges"`, or an `EdgeGradients` with its
      settings, adds the boundary term of edges seen directly or through mirrors and glass,
      and takes the camera frame's derivative by the divergence theorem (the image is the
      same; docs/edges.md).
    - `wavelengths`: spectral samples of a scene with a dispersive (`Cauchy`) index: one image
      per sample, mixed by the CIE colour matching functions (`_dispersion.py`); else unused.

    **Returns:** linear RGB, shape (height, width, 3), row 0 at the top.
    """
    edges = _edge_settings(gradients)
    trace = dict(depth=depth, capacity=capacity, threshold=threshold, accelerate=accelerate)
    scene, guard, options, mesh, key = _prepared(
        scene, spp, devices, wavelengths=wavelengths, **trace
    )
    if edges is not None and is_dispersive(scene):
        raise ValueError("gradients='edges' does not handle dispersion (a Cauchy index) yet")
    warp = edges is not None and edges.warp > 0 and bool(scene.objects) and _frame_moves(scene)
    # with the frame's term, the image and the edges see the camera's frame fixed (`_warp.py`)
    inner = eqx.tree_at(lambda s: s.camera, scene, frame_fixed(scene.camera)) if warp else scene
    # one program: the search and the replay of its record (an overflow reruns it)
    call = lambda options: _render(inner, one_level(options), spp, mesh)
    image = run_with_retry(call, options, key)
    if edges is None or not scene.objects:  # no object: no edge
        return guard(image)
    if warp:
        image = image + _warp_term(scene, options, edges.warp)
    return guard(image + _edge_term_with_retry(inner, options, edges))


def _frame_moves(scene: Scene) -> bool:
    """Whether a leaf of the camera's frame (view and up directions, fov, aspect) is traced, so
    may carry a derivative: concrete, as under eager jax.grad of another leaf, the frame's term
    has derivative 0 and its samples would be wasted."""
    camera = scene.camera
    frame = (camera.viewdir, camera.look_at, camera.updir, camera.fov, camera.aspect)
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(frame))


def _edge_term_with_retry(scene: Scene, options: TraceOptions, edges: EdgeGradients) -> Array:
    """The edge term (height, width, 3) of `scene` (`render`'s, with the frame fixed where the
    frame's term runs); a crossing buffer that overflowed is retried larger, as the ray buffer
    is."""
    # under jit/vmap (leaves traced even without gradient) nothing can be retried: an overflow
    # raises; stop_gradient makes eager jax.grad's leaves concrete, where retries work
    traced = any(
        isinstance(jax.lax.stop_gradient(x), jax.core.Tracer) for x in jax.tree.leaves(scene)
    )
    while True:
        term, count = _edge_term(scene, options, edges, strict=traced)
        if isinstance(count, jax.core.Tracer):
            if not traced:  # a concrete scene closed over by jit: trace it again with the check
                term = _edge_term(scene, options, edges, strict=True)[0]
            return term
        slots = crossing_slots(scene.camera, edges)
        if int(count) <= slots:
            return term
        edges = edges._replace(capacity=2.0 * edges.capacity * int(count) / slots)


def remembered_capacity(scene: Scene, **render_options) -> float | None:
    """The ray buffer `render(scene, **render_options)` would trace with: the given `capacity`,
    else what the concrete renders of the scene's structure needed (None before any)."""
    bound = inspect.signature(render).bind(scene, **render_options)
    bound.apply_defaults()
    given = bound.arguments
    if given["capacity"] is not None:
        return given["capacity"]
    trace = {k: given[k] for k in ("depth", "capacity", "threshold", "accelerate")}
    key = _prepared(
        scene, given["spp"], given["devices"], wavelengths=given["wavelengths"], **trace
    ).key
    return _needed.get(key)


def _edge_settings(gradients) -> EdgeGradients | None:
    """The checked settings of `render`'s `gradients` (None: plain AD)."""
    if isinstance(gradients, str) and gradients == "plain":
        return None
    if isinstance(gradients, str) and gradients == "edges":
        return EdgeGradients()
    if not isinstance(gradients, EdgeGradients):
        raise ValueError(
            f"gradients must be 'plain', 'edges' or an EdgeGradients, got {gradients!r}"
        )
    for name in ("spp", "refine"):
        value = getattr(gradients, name)
        k = math.isqrt(value) if isinstance(value, int) and value > 0 else 0
        if k * k != value:
            raise ValueError(f"EdgeGradients.{name} must be a perfect square, got {value!r}")
    if not gradients.capacity > 0:
        raise ValueError(f"EdgeGradients.capacity must be > 0, got {gradients.capacity!r}")
    if not 0 <= gradients.crowded < math.inf:
        raise ValueError(
            f"EdgeGradients.crowded must be finite and >= 0, got {gradients.crowded!r}"
        )
    for name, least in (("iterations", 1), ("rounds", 1), ("warp", 0)):
        value = getattr(gradients, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"EdgeGradients.{name} must be an integer >= {least}, got {value!r}")
    return gradients


_edge_term = jax.jit(edge_term, static_argnames=("options", "edges", "strict"))
_warp_term = jax.jit(warp_term, static_argnames=("options", "points"))


class _Prepared(NamedTuple):
    """What `render` and `search` check and derive before tracing: the checked scene and the
    guard of its outputs (`checked_scene`), the options, the device mesh and the structure key
    of the remembered capacity."""

    scene: Scene
    guard: Callable
    options: TraceOptions
    mesh: Mesh | None
    key: tuple


def _prepared(scene, spp, devices, **trace) -> _Prepared:
    """`_Prepared` for a render of `scene` (`trace`: the arguments of `trace_options`)."""
    scene.camera.sample_offsets(spp)  # validates spp before tracing
    cam = scene.camera
    check_ray_count(cam.width * cam.height * spp, f"{cam.width} x {cam.height} pixels x {spp} spp")
    scene, guard = checked_scene(scene)
    options = trace_options(Features.of(scene), **trace)
    mesh = device_mesh(devices)
    key = structure_key(scene, options._replace(depth=trace["depth"]), "render", spp, mesh)
    return _Prepared(scene, guard, options, mesh, key)


class Paths(eqx.Module):
    """The ray paths a render's `search` found (integers only: which rays exist, what each meets,
    which objects each shadow ray crosses), with the static settings to `replay` them."""

    record: Record
    options: TraceOptions = eqx.field(static=True)
    spp: int = eqx.field(static=True)
    mesh: Mesh | None = eqx.field(static=True)
    structure: tuple = eqx.field(static=True)  # `structure_key` of the scene searched


def search(
    scene: Scene,
    *,
    depth: int = 5,
    spp: int = 1,
    capacity: float | None = None,
    threshold: float = 0.0,
    accelerate: bool = True,
    devices: Sequence[jax.Device] | None = None,
) -> Paths:
    """The first half of `render` (same arguments): which rays exist and what each meets, found
    on `stop_gradient(scene)`. Its result holds no float, so it can be kept and replayed for
    scenes whose values differ (e.g. the shading coefficients of a fit's later steps): the rays
    are those this scene spawned, and a branch whose coefficient is concretely 0 here is not
    replayed (search with the coefficients being fitted nonzero, or traced)."""
    if is_dispersive(scene):
        raise ValueError(
            "search: a dispersive scene (a Cauchy index) has one set of paths per wavelength; "
            "render it with `render`"
        )
    trace = dict(depth=depth, capacity=capacity, threshold=threshold, accelerate=accelerate)
    scene, guard, options, mesh, key = _prepared(scene, spp, devices, **trace)
    fixed = jax.lax.stop_gradient(scene)  # integers out: concrete even under eager grad

    def call(options):
        record = _search_image(fixed, one_level(options), spp, mesh)
        return record, record

    record = guard(run_with_retry(call, options, key))
    return Paths(record, options._replace(capacity=None), spp, mesh, _structure(scene))


def replay(scene: Scene, paths: Paths) -> Image:
    """The second half of `render`: the image (height, width, 3) of `scene` along `paths` found
    by `search` for a scene of the same structure, as straight-line differentiable code."""
    if _structure(scene) != paths.structure:
        raise ValueError(
            "replay: the scene differs in structure (objects, lights, their kinds and order, "
            "camera size, conventions, leaf shapes) from the one the paths were searched for"
        )
    scene, guard = checked_scene(scene)
    return guard(_replay_image(scene, paths.record, paths.options, paths.spp, paths.mesh))


def _structure(scene: Scene) -> tuple:
    leaves, treedef = jax.tree.flatten(scene)
    return treedef, tuple(jnp.shape(x) for x in leaves)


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
    dtype = jnp.result_type(float)
    origins = jnp.asarray(origins, dtype).reshape(-1, 3)
    directions = jnp.asarray(directions, dtype).reshape(-1, 3)
    if origins.shape != directions.shape:
        raise ValueError(
            f"trace_rays: origins {origins.shape} and directions {directions.shape} differ in shape"
        )
    check_ray_count(origins.shape[0], "trace_rays' batch")
    scene, guard = checked_scene(scene)
    options = trace_options(Features.of(scene), depth, capacity, threshold, accelerate)
    directions = safe_normalize(directions)
    key = structure_key((scene, origins), options._replace(depth=depth), "trace_rays")
    call = lambda options: _trace_rays(scene, origins, directions, one_level(options))
    return guard(run_with_retry(call, options, key))


def check_options(depth, capacity, threshold):
    """Validate the render options on the host, before anything is traced."""
    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 0:
        raise ValueError(f"depth must be an integer >= 0, got {depth!r}")
    if capacity is not None and not capacity > 0:
        raise ValueError(f"capacity must be None or > 0, got {capacity!r}")
    if not threshold >= 0:
        raise ValueError(f"threshold must be >= 0, got {threshold!r}")
