"""The traced bodies of a render and their compiled programs: the search and the replay of
camera rays (or of given rays), with the image rows dealt to devices, under static
`TraceOptions`. `_tracer.py` calls these with the ray buffer `_sizing.py` chooses."""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._custom_types import Array, Float
from ._devices import map_batch
from ._dispersion import WAVELENGTHS, is_dispersive, spectral
from ._edges import edge_term
from ._level import Rays, World, primary, world_of
from ._options import RenderOptions
from ._replay import replay as replay_levels
from ._scene import Features, Scene
from ._search import Record
from ._search import search as search_levels
from ._warp import warp_term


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
    with jax.named_scope("search"):  # the stage's name in profiles
        return search_levels(world, rays, options.depth, options.capacity, eye)


def replay_rays(world: World, rays: Rays, record: Record, n_pixels: int) -> Array:
    """The image (n_pixels, 3) along a `record` of `search_rays` for the same rays."""
    with jax.named_scope("replay"):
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


def render_counted(scene: Scene, options: TraceOptions, spp: int, mesh=None):
    """`render_image`, with its record reduced to its `Counts` (all a retry reads)."""
    image, record = render_image(scene, options, spp, mesh)
    return image, record.counts()


render_program = jax.jit(render_counted, static_argnames=("options", "spp", "mesh"))


def search_counted(scene: Scene, options: TraceOptions, spp: int, mesh=None):
    """`search_image`'s record and its `Counts` (all a retry reads)."""
    record = search_image(scene, options, spp, mesh)
    return record, record.counts()


search_program = jax.jit(search_counted, static_argnames=("options", "spp", "mesh"))
replay_program = jax.jit(replay_image, static_argnames=("options", "spp", "mesh"))


@functools.partial(jax.jit, static_argnames=("options",))
def trace_rays_program(scene: Scene, origins, directions, options: TraceOptions):
    """`trace` of the rays (n,): their colours (n, 3) and the search record's `Counts`."""
    n = origins.shape[0]
    colours, record = trace(scene, origins, directions, jnp.arange(n), None, n, **options._asdict())
    return colours, record.counts()


def trace_options(features: Features, options: RenderOptions) -> TraceOptions:
    """The static `TraceOptions` of a render with `options`; depth 0 for a scene that spawns no
    ray (no branch)."""
    depth = options.depth if features.reflection or features.refraction else 0
    return TraceOptions(
        features=features,
        depth=depth,
        capacity=options.capacity,
        threshold=options.threshold,
        accelerate=options.accelerate,
        wavelengths=options.wavelengths,
    )


def one_level(options: TraceOptions) -> TraceOptions:
    """At depth 0 the capacity changes nothing: one value, so that no capacity recompiles it."""
    return options if options.depth else options._replace(capacity=1.0)


edge_term_program = jax.jit(edge_term, static_argnames=("options", "edges", "strict"))
warp_term_program = jax.jit(warp_term, static_argnames=("options", "points"))
