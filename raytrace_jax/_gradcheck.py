"""`check_gradients`: automatic differentiation against central finite differences, per parameter.

No reference renderer ships one. Run it in float64 (`jax.enable_x64`): finite differences in
float32 cannot resolve more than a few digits.
"""

import dataclasses
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._scene import Scene
from ._tracer import render, trace_rays


@dataclasses.dataclass(frozen=True)
class GradientCheck:
    """One scalar parameter: `ad` and `fd` derivatives of the loss, their relative error, and the
    finite-difference step that agreed best."""

    parameter: str
    ad: float
    fd: float
    error: float
    step: float

    def __str__(self) -> str:
        return (
            f"{self.parameter:32s} AD {self.ad: .9e}  FD {self.fd: .9e}  "
            f"rel. error {self.error:.2e} (h = {self.step:g})"
        )


def check_gradients(
    scene: Scene,
    where: Callable[[Scene], Sequence],
    *,
    loss: Callable[[jax.Array], jax.Array] | None = None,
    rays: tuple | None = None,
    steps: Sequence[float] = (1e-3, 1e-4, 1e-5, 1e-6),
    **render_options,
) -> list[GradientCheck]:
    """Compare AD with central finite differences for every scalar in the leaves `where(scene)`.

    **Arguments:**
    - `where`: selects the parameters, as for `eqx.tree_at`, e.g.
      `lambda s: (s.objects[0].material.index, s.lights[0].color)`.
    - `loss`: image -> scalar (default: the sum of the image).
    - `rays`: `(origins, directions)` to check `trace_rays` along these rays instead of `render`.
    - `steps`: finite-difference steps, relative to max(1, |x|); the best-agreeing one is kept.
    - `render_options`: passed to `render` (depth, spp, ...).

    **Returns:** one `GradientCheck` per scalar parameter.
    """
    if jnp.result_type(float) != jnp.float64:
        raise ValueError(
            "check_gradients needs float64: wrap it in `with jax.enable_x64(True):` "
            "and build the scene inside"
        )
    loss = (lambda image: jnp.sum(image)) if loss is None else loss
    leaves = [jnp.asarray(x) for x in where(scene)]

    def objective(values):
        s = eqx.tree_at(where, scene, values)
        if rays is None:
            return loss(render(s, **render_options))
        return loss(trace_rays(s, *rays, **render_options))

    grads = jax.grad(objective)(leaves)
    results = []
    for i, (leaf, grad) in enumerate(zip(leaves, grads)):
        for index in np.ndindex(leaf.shape):
            x = float(leaf[index])
            ad = float(grad[index])
            best = None
            for rel in steps:
                h = rel * max(1.0, abs(x))

                def at(value):
                    values = list(leaves)
                    values[i] = leaf.at[index].set(value)
                    return float(objective(values))

                fd = (at(x + h) - at(x - h)) / (2 * h)
                error = abs(ad - fd) / max(abs(fd), abs(ad), 1e-12)
                if best is None or error < best.error:
                    name = f"where[{i}]" + (str(list(index)) if index else "")
                    best = GradientCheck(name, ad, fd, error, h)
            results.append(best)
    return results
