"""Many variants of one scene in one program: `render_batch`, mapped and sharded over devices.

The scenes must share their structure (the same kinds of objects and lights in the same order,
camera size and conventions); their float leaves may differ. Leaves equal in every scene are
given whole to each element, the others are stacked along a batch axis, so a batch of camera
views of one mesh holds the mesh once.
"""

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ._buffer import check_ray_count
from ._custom_types import Array, Float
from ._devices import device_mesh, map_batch
from ._options import RenderOptions, options_of
from ._programs import one_level, render_counted, trace_options
from ._scene import Features, Scene
from ._sizing import run_with_retry, structure_key
from ._validate import checked_scene


def _same(leaves: list) -> bool:
    first = leaves[0]
    if all(x is first for x in leaves):
        return True
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return False
    return all(np.array_equal(np.asarray(x), np.asarray(first)) for x in leaves[1:])


def _split(scenes: list[Scene]):
    """(stacked leaves that differ, leaves shared by all, which leaves are stacked, treedef)."""
    flat = [jax.tree.flatten(s) for s in scenes]
    treedef = flat[0][1]
    for i, (_, other) in enumerate(flat[1:], start=1):
        if other != treedef:
            raise ValueError(
                f"render_batch: scenes[{i}] differs from scenes[0] in structure (the objects and "
                "lights, their kinds and order, the camera's size and sampling, the conventions)"
            )
    columns = list(zip(*(leaves for leaves, _ in flat)))
    stacked = tuple(not _same(list(column)) for column in columns)
    batched = [jnp.stack(c) for c, s in zip(columns, stacked) if s]
    shared = [c[0] for c, s in zip(columns, stacked) if not s]
    return batched, shared, stacked, treedef


def _unstack(stacked: Scene) -> list[Scene]:
    """The scenes of a Scene whose every leaf carries a leading batch axis of one size."""
    sizes = {jnp.shape(x)[0] if jnp.ndim(x) else None for x in jax.tree.leaves(stacked)}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(
            "render_batch: a stacked Scene needs a leading batch axis of one size on every leaf, "
            f"got leading sizes {sorted(map(str, sizes))}"
        )
    (size,) = sizes
    return [jax.tree.map(lambda x: x[i], stacked) for i in range(size)]


def _merge(batched, shared, stacked, treedef) -> Scene:
    batched, shared = iter(batched), iter(shared)
    return jax.tree.unflatten(treedef, [next(batched) if s else next(shared) for s in stacked])


def _union(features: list[Features]) -> Features:
    """Features covering every scene of the batch: a branch is compiled if any scene needs it."""
    first = features[0]
    return Features(
        kinds=first.kinds,
        may_reflect=tuple(map(any, zip(*(f.may_reflect for f in features)))),
        may_transmit=tuple(map(any, zip(*(f.may_transmit for f in features)))),
        n_lights=first.n_lights,
        vertex_materials=first.vertex_materials,  # part of the structure: the same in all
        fresnel=first.fresnel,  # static: part of the structure as well
        may_absorb=tuple(map(any, zip(*(f.may_absorb for f in features)))),
        textured=first.textured,
    )


def _render_stacked(batched, shared, stacked, treedef, size, options, spp, mesh):
    one = lambda batched, shared: render_counted(
        _merge(batched, shared, stacked, treedef), options, spp
    )
    images, counts = map_batch(one, batched, shared, size, mesh)
    return images, jax.tree.map(jnp.max, counts)  # the batch's most


_compiled = jax.jit(
    _render_stacked, static_argnames=("stacked", "treedef", "size", "options", "spp", "mesh")
)


def render_batch(
    scenes: Sequence[Scene] | Scene, options: RenderOptions | None = None, **settings
) -> Float[Array, "batch height width 3"]:
    """Render scenes of one structure as one XLA program, (batch, height, width, 3).

    `scenes` is a sequence of scenes, or one Scene whose leaves are stacked along a leading axis
    (e.g. `jax.tree.map(lambda *x: jnp.stack(x), *scenes)`). `options` and `settings` as for
    `render` (its gradients are plain AD); `devices` (e.g. `jax.devices()`) shards the batch
    over them, each device rendering its share of the scenes (the batch is padded to a multiple
    of their number). Differentiable like `render`: the scenes may be built from traced
    parameters.
    """
    options = options_of("render_batch", options, settings)
    options.refuse("render_batch", {"gradients": "render each scene with `render`"})
    if isinstance(scenes, Scene):  # one Scene whose leaves are stacked along a leading axis
        scenes = _unstack(scenes)
    scenes = list(scenes)
    if not scenes or not all(isinstance(s, Scene) for s in scenes):
        raise ValueError("render_batch: give a non-empty sequence of Scene, or a stacked Scene")
    cam, spp = scenes[0].camera, options.spp
    check_ray_count(
        len(scenes) * cam.width * cam.height * spp,
        f"{len(scenes)} scenes x {cam.width} x {cam.height} pixels x {spp} spp",
    )
    scenes, guards = zip(*map(checked_scene, scenes))
    scenes = list(scenes)
    batched, shared, stacked, treedef = _split(scenes)
    trace = trace_options(_union([Features.of(s) for s in scenes]), options)
    mesh = device_mesh(options.devices)

    def call(trace):
        size = len(scenes)
        return _compiled(batched, shared, stacked, treedef, size, one_level(trace), spp, mesh)

    key = structure_key(
        (batched, shared), trace._replace(depth=options.depth), "batch", stacked, spp, mesh
    )
    images = run_with_retry(call, trace, key)
    for guard in guards:
        images = guard(images)
    return images
