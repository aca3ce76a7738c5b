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

This module holds the public entry points: each checks its scene and options on the host
(`_validate.py`), picks the ray buffer (`_sizing.py`) and runs the compiled programs
(`_programs.py`).
"""

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.sharding import Mesh

from ._boundary import boundary_terms
from ._buffer import check_ray_count
from ._custom_types import Array, Float, Image
from ._devices import device_mesh
from ._dispersion import is_dispersive
from ._math import safe_normalize
from ._options import RenderOptions, options_of
from ._programs import (
    TraceOptions,
    one_level,
    render_program,
    replay_program,
    search_program,
    trace_options,
    trace_rays_program,
)
from ._scene import Features, Scene
from ._search import Record
from ._sizing import (
    DEFAULT_CAPACITY,
    needed_capacity,
    run_with_retry,
    structure_key,
)
from ._stored import run
from ._validate import checked_scene


def render(scene: Scene, options: RenderOptions | None = None, **settings) -> Image:
    """Render `scene` as one XLA program: the search, then the differentiable replay along its
    record (`search` and `replay` run the two halves apart).

    **Arguments:**

    - `options`: a `RenderOptions` (None: its defaults).
    - `settings`: fields of `RenderOptions` over `options`: `depth`, `spp`, `capacity`,
      `threshold`, `accelerate`, `devices`, `gradients`, `wavelengths`
      (`render(scene, depth=3, spp=4)`).

    **Returns:** linear RGB, shape (height, width, 3), row 0 at the top.
    """
    options = options_of("render", options, settings)
    scene, guard, trace, mesh, key = _prepared(scene, options)
    inner, with_boundary_terms = boundary_terms(scene, trace, options.edges, key)
    # one program: the search and the replay of its record (an overflow reruns it)
    call = lambda trace: run(
        render_program, (inner,), options=one_level(trace), spp=options.spp, mesh=mesh
    )
    return guard(with_boundary_terms(run_with_retry(call, trace, key)))


def remembered_capacity(scene: Scene, options: RenderOptions | None = None, **settings) -> float:
    """The ray buffer `render(scene, options, **settings)` would trace with: the given
    `capacity`, else the default, or what an overflow of a concrete render of the structure grew
    it to."""
    options = options_of("remembered_capacity", options, settings)
    if options.capacity is not None:
        return options.capacity
    return needed_capacity.get(_prepared(scene, options).key, DEFAULT_CAPACITY)


class _Prepared(NamedTuple):
    """What `render` and `search` check and derive before tracing: the checked scene and the
    guard of its outputs (`checked_scene`), the options, the device mesh and the structure key
    of the remembered capacity."""

    scene: Scene
    guard: Callable
    options: TraceOptions
    mesh: Mesh | None
    key: tuple


def _prepared(scene: Scene, options: RenderOptions) -> _Prepared:
    """`_Prepared` for a render of `scene` with `options`."""
    cam, spp = scene.camera, options.spp
    check_ray_count(cam.width * cam.height * spp, f"{cam.width} x {cam.height} pixels x {spp} spp")
    scene, guard = checked_scene(scene)
    trace = trace_options(Features.of(scene), options)
    mesh = device_mesh(options.devices)
    key = structure_key(scene, trace._replace(depth=options.depth), "render", spp, mesh)
    return _Prepared(scene, guard, trace, mesh, key)


class Paths(eqx.Module):
    """The ray paths a render's `search` found (integers only: which rays exist, what each meets,
    which objects each shadow ray crosses), with the static settings to `replay` them."""

    record: Record
    options: TraceOptions = eqx.field(static=True)
    spp: int = eqx.field(static=True)
    mesh: Mesh | None = eqx.field(static=True)
    structure: tuple = eqx.field(static=True)  # `structure_key` of the scene searched


def search(scene: Scene, options: RenderOptions | None = None, **settings) -> Paths:
    """The first half of `render` (same options; its gradients are plain AD): which rays exist
    and what each meets, found on `stop_gradient(scene)`. Its result holds no float, so it can
    be kept and replayed for scenes whose values differ (e.g. the shading coefficients of a
    fit's later steps): the rays are those this scene spawned, and a branch whose coefficient
    is concretely 0 here is not replayed (search with the coefficients being fitted nonzero, or
    traced)."""
    options = options_of("search", options, settings)
    options.refuse("search", {"gradients": "the edge term is added by `render`"})
    if is_dispersive(scene):
        raise ValueError(
            "search: a dispersive scene (a Cauchy index) has one set of paths per wavelength; "
            "render it with `render`"
        )
    scene, guard, trace, mesh, key = _prepared(scene, options)
    fixed = jax.lax.stop_gradient(scene)  # integers out: concrete even under eager grad
    call = lambda trace: search_program(fixed, one_level(trace), options.spp, mesh)
    record = guard(run_with_retry(call, trace, key))
    return Paths(record, trace._replace(capacity=None), options.spp, mesh, _structure(scene))


def replay(scene: Scene, paths: Paths) -> Image:
    """The second half of `render`: the image (height, width, 3) of `scene` along `paths` found
    by `search` for a scene of the same structure, as straight-line differentiable code."""
    if _structure(scene) != paths.structure:
        raise ValueError(
            "replay: the scene differs in structure (objects, lights, their kinds and order, "
            "camera size, conventions, leaf shapes) from the one the paths were searched for"
        )
    scene, guard = checked_scene(scene)
    return guard(replay_program(scene, paths.record, paths.options, paths.spp, paths.mesh))


def _structure(scene: Scene) -> tuple:
    leaves, treedef = jax.tree.flatten(scene)
    return treedef, tuple(jnp.shape(x) for x in leaves)


def trace_rays(
    scene: Scene,
    origins: Float[Array, "n 3"],
    directions: Float[Array, "n 3"],
    options: RenderOptions | None = None,
    **settings,
) -> Float[Array, "n 3"]:
    """Colours (n, 3) seen along the given rays (directions are normalised here); `options`
    and `settings` as for `render`, of which `spp`, `devices`, `gradients` and `wavelengths`
    do not apply."""
    options = options_of("trace_rays", options, settings).refuse("trace_rays", _NOT_FOR_RAYS)
    dtype = jnp.result_type(float)
    origins = jnp.asarray(origins, dtype).reshape(-1, 3)
    directions = jnp.asarray(directions, dtype).reshape(-1, 3)
    if origins.shape != directions.shape:
        raise ValueError(
            f"trace_rays: origins {origins.shape} and directions {directions.shape} differ in shape"
        )
    check_ray_count(origins.shape[0], "trace_rays' batch")
    scene, guard = checked_scene(scene)
    trace = trace_options(Features.of(scene), options)
    directions = safe_normalize(directions)
    key = structure_key((scene, origins), trace._replace(depth=options.depth), "trace_rays")
    call = lambda trace: trace_rays_program(scene, origins, directions, one_level(trace))
    return guard(run_with_retry(call, trace, key))


_NOT_FOR_RAYS = {
    "spp": "the rays are given",
    "devices": "trace_rays runs on one device",
    "gradients": "the edge term is of images (`render`)",
    "wavelengths": "a ray carries one colour (`render` mixes a dispersive scene's wavelengths)",
}
