"""The edge-aware part of a render's derivative behind one call: `boundary_terms`.

`render(gradients="edges")` adds two terms whose value is 0 and whose derivative is what plain
AD of the samples misses: the boundary term of the edges that move (`_edges.py`), and the camera
frame's term by the divergence theorem (`_warp.py`), which needs the image itself rendered with
the frame fixed. `boundary_terms` gives the scene to render and the function that adds both
terms to its image; for plain AD, the scene itself and the identity.
"""

from collections.abc import Callable

import equinox as eqx
import jax

from ._custom_types import Image
from ._dispersion import is_dispersive
from ._edges import EdgeGradients
from ._programs import TraceOptions, warp_term_program
from ._scene import Scene
from ._sizing import edge_term_with_retry
from ._warp import frame_fixed


def boundary_terms(
    scene: Scene, options: TraceOptions, edges: EdgeGradients | None, key: tuple
) -> tuple[Scene, Callable[[Image], Image]]:
    """(the scene whose image to render, image -> image plus the edge and frame terms);
    `key`: the render's structure key, under which grown edge buffers are remembered."""
    if edges is None or not scene.objects:  # plain AD; no object: no edge
        return scene, lambda image: image
    if is_dispersive(scene):
        raise ValueError("gradients='edges' does not handle dispersion (a Cauchy index) yet")
    warp = edges.warp > 0 and _frame_moves(scene)
    inner = eqx.tree_at(lambda s: s.camera, scene, frame_fixed(scene.camera)) if warp else scene

    def added(image: Image) -> Image:
        if warp:
            image = image + warp_term_program(scene, options, edges.warp)
        return image + edge_term_with_retry(inner, options, edges, (*key, edges))

    return inner, added


def _frame_moves(scene: Scene) -> bool:
    """Whether a leaf of the camera's frame (view and up directions, fov, aspect) is traced, so
    may carry a derivative: concrete, as under eager jax.grad of another leaf, the frame's term
    has derivative 0 and its samples would be wasted."""
    camera = scene.camera
    frame = (camera.viewdir, camera.look_at, camera.updir, camera.fov, camera.aspect)
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(frame))
