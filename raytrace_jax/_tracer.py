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

import inspect
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.sharding import Mesh

from ._buffer import check_ray_count
from ._custom_types import Array, Float, Image
from ._devices import device_mesh
from ._dispersion import WAVELENGTHS, is_dispersive
from ._edges import EdgeGradients
from ._math import safe_normalize
from ._programs import (
    TraceOptions,
    one_level,
    render_program,
    replay_program,
    search_program,
    trace_options,
    trace_rays_program,
    warp_term_program,
)
from ._scene import Features, Scene
from ._search import Record
from ._sizing import (
    DEFAULT_CAPACITY,
    edge_term_with_retry,
    needed_capacity,
    run_with_retry,
    structure_key,
)
from ._validate import checked_scene
from ._warp import frame_fixed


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
    - `capacity`: ray buffer size per level as a fraction of the primary rays (its chunks
      that no ray fills are skipped: a larger buffer costs memory, little time); `inf` traces
      the dense tree. An overflow is retried with a larger buffer, never silently dropped;
      under jit or vmap, where it cannot be retried, it raises. None (default): 1.0, or what
      an overflow of a concrete render of the same structure grew it to (`run_with_retry`
      and docs/speed.md).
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
    call = lambda options: render_program(inner, one_level(options), spp, mesh)
    image = run_with_retry(call, options, key)
    if edges is None or not scene.objects:  # no object: no edge
        return guard(image)
    if warp:
        image = image + warp_term_program(scene, options, edges.warp)
    return guard(image + edge_term_with_retry(inner, options, edges))


def _frame_moves(scene: Scene) -> bool:
    """Whether a leaf of the camera's frame (view and up directions, fov, aspect) is traced, so
    may carry a derivative: concrete, as under eager jax.grad of another leaf, the frame's term
    has derivative 0 and its samples would be wasted."""
    camera = scene.camera
    frame = (camera.viewdir, camera.look_at, camera.updir, camera.fov, camera.aspect)
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(frame))


def remembered_capacity(scene: Scene, **render_options) -> float:
    """The ray buffer `render(scene, **render_options)` would trace with: the given `capacity`,
    else the default, or what an overflow of a concrete render of the structure grew it to."""
    bound = inspect.signature(render).bind(scene, **render_options)
    bound.apply_defaults()
    given = bound.arguments
    if given["capacity"] is not None:
        return given["capacity"]
    trace = {k: given[k] for k in ("depth", "capacity", "threshold", "accelerate")}
    key = _prepared(
        scene, given["spp"], given["devices"], wavelengths=given["wavelengths"], **trace
    ).key
    return needed_capacity.get(key, DEFAULT_CAPACITY)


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
        record = search_program(fixed, one_level(options), spp, mesh)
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
    return guard(replay_program(scene, paths.record, paths.options, paths.spp, paths.mesh))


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
    call = lambda options: trace_rays_program(scene, origins, directions, one_level(options))
    return guard(run_with_retry(call, options, key))
