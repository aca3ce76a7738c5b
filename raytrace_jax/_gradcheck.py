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

from ._options import RenderOptions, options_of
from ._scene import Scene
from ._tracer import render, trace_rays


@dataclasses.dataclass(frozen=True)
class GradientCheck:
    """One scalar parameter, named by its path in the scene: the `ad` derivative of the loss, the
    central finite differences `fds` at each of `steps`, and their relative `errors`.

    Central differences of a smooth loss err by c h^2 (plus rounding): a right `ad` is reached
    as the step shrinks, a wrong one is not. So with two steps or more (and plain AD) each pair of
    consecutive steps h1 > h2 gives a Richardson estimate, (h1^2 fd(h2) - h2^2 fd(h1)) /
    (h1^2 - h2^2), free of the h^2 term: these are the `estimates` (else the `fds` themselves).
    Every estimate is reported, none is picked: `error` is the largest relative error, `passed`
    says whether all are within `rtol`, and `step_dependent` whether the estimates themselves
    disagree by more than `rtol` (the loss is not smooth at this scale: an edge crosses a
    sample, and the derivative there is not what AD of the sampled image can give).
    """

    parameter: str
    ad: float
    steps: tuple[float, ...]
    fds: tuple[float, ...]
    errors: tuple[float, ...]
    rtol: float
    extrapolated: tuple[float, ...] = ()  # Richardson estimates of consecutive steps

    @property
    def estimates(self) -> tuple[float, ...]:
        return self.extrapolated or self.fds

    @property
    def estimate_errors(self) -> tuple[float, ...]:
        return tuple(_relative(self.ad, e) for e in self.estimates)

    @property
    def error(self) -> float:
        return max(self.estimate_errors)

    @property
    def fd(self) -> float:
        """The estimate that agrees least (the one `error` refers to)."""
        return self.estimates[self.estimate_errors.index(self.error)]

    @property
    def passed(self) -> bool:
        return self.error <= self.rtol

    @property
    def step_dependent(self) -> bool:
        estimates = self.estimates
        scale = max(max(abs(f) for f in estimates), abs(self.ad), 1e-12)
        return (max(estimates) - min(estimates)) > self.rtol * scale

    def __str__(self) -> str:
        verdict = "ok" if self.passed else "FAILED"
        if self.step_dependent:
            verdict += ", finite differences depend on the step (an edge?)"
        rows = "".join(
            f"\n    h = {h:<8g} FD {fd: .9e}  rel. error {e:.2e}"
            for h, fd, e in zip(self.steps, self.fds, self.errors)
        )
        rows += "".join(
            f"\n    h = {a:g}, {b:g} extrapolated {x: .9e}  rel. error {e:.2e}"
            for a, b, x, e in zip(
                self.steps, self.steps[1:], self.extrapolated, self.estimate_errors
            )
        )
        return f"{self.parameter}: AD {self.ad: .9e} ({verdict}){rows}"


def _relative(ad: float, fd: float) -> float:
    return abs(ad - fd) / max(abs(fd), abs(ad), 1e-12)


def richardson(steps: Sequence[float], fds: Sequence[float]) -> tuple[float, ...]:
    """The h^2-free estimate of each pair of consecutive central differences (h1, h2)."""
    pairs = zip(steps, steps[1:], fds, fds[1:])
    return tuple((a * a * g - b * b * f) / (a * a - b * b) for a, b, f, g in pairs)


def _leaf_names(scene: Scene, leaves: Sequence) -> list[str]:
    """The path of each selected leaf in the scene (`.objects[0].material.index`), found by
    identity; `where[i]` for a leaf that is not one of the scene's own arrays."""
    paths = {id(x): jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_leaves_with_path(scene)}
    return [paths.get(id(x), f"where[{i}]") for i, x in enumerate(leaves)]


def check_gradients(
    scene: Scene,
    where: Callable[[Scene], Sequence],
    *,
    loss: Callable[[jax.Array], jax.Array] | None = None,
    rays: tuple | None = None,
    steps: Sequence[float] | None = None,
    rtol: float | None = None,
    fd_spp: int | None = None,
    fd_sampling: str | None = None,
    options: RenderOptions | None = None,
    **settings,
) -> list[GradientCheck]:
    """Compare AD with central finite differences for every scalar in the leaves `where(scene)`.

    **Arguments:**

    - `where`: selects the parameters, as for `eqx.tree_at`: one leaf, e.g.
      `lambda s: s.objects[0].material.index`, or a tuple of them.
    - `loss`: image -> scalar (default: the sum of the image).
    - `rays`: `(origins, directions)` to check `trace_rays` along these rays instead of `render`.
    - `steps`: finite-difference steps, relative to max(1, |x|), largest first; each one is
      reported (default 1e-3 to 1e-6; with `gradients="edges"`, 2e-2 to 5e-3).
    - `rtol`: the relative error each estimate must meet for `passed` (default 1e-4; 5e-2 with
      edges): the Richardson estimate of each pair of consecutive steps for plain AD, each
      step's difference with edges (`GradientCheck`).
    - `fd_spp`, `fd_sampling`: with `gradients="edges"` (or an `EdgeGradients`; an error
      otherwise), the finite differences are of the pixel integral, rendered at `fd_spp`
      (default 1024) samples per pixel placed as
      the camera's `sampling=fd_sampling` places them (None: the scene camera's own), with
      steps large enough to move edges past many samples: what the boundary term estimates
      (finite differences of the sampled image at a small step reproduce plain AD, no sample
      crossing an edge). `"rotated"` lets
      an edge along the image's axes cross a sample every 1 / fd_spp px, where the grid of
      `"center"` has 1 / sqrt(fd_spp); some oblique edges fare better on the grid
      (docs/edges.md).
    - `options`, `settings`: the `RenderOptions` of the renders (or of `trace_rays`) and
      fields over them, as for `render` (`depth`, `spp`, `gradients`, ...).

    **Returns:** one `GradientCheck` per scalar parameter, in the order of `where`'s leaves.
    """
    if jnp.result_type(float) != jnp.float64:
        raise ValueError(
            "check_gradients needs float64: wrap it in `with jax.enable_x64(True):` "
            "and build the scene inside"
        )
    options = options_of("check_gradients", options, settings)
    edges = options.edges is not None
    steps, rtol = _checked_steps(steps, rtol, edges, rays, fd_spp, fd_sampling)
    # with edges, the finite differences are of the pixel integral: plain renders at fd_spp
    fd_spp = 1024 if fd_spp is None else fd_spp
    integral = dataclasses.replace(options, gradients="plain", spp=fd_spp) if edges else options
    selected = where(scene)
    single = not isinstance(selected, list | tuple)  # one leaf, as eqx.tree_at takes it
    selected = [selected] if single else list(selected)
    names = _leaf_names(scene, selected)
    leaves = [jnp.asarray(x, jnp.result_type(float)) for x in selected]
    loss = (lambda image: jnp.sum(image)) if loss is None else loss

    def objective(values, options=options):
        s = eqx.tree_at(where, scene, values[0] if single else values)
        if options is integral and edges and fd_sampling is not None:
            placed = dataclasses.replace(s.camera, sampling=fd_sampling)
            s = eqx.tree_at(lambda s: s.camera, s, placed)
        if rays is None:
            return loss(render(s, options))
        return loss(trace_rays(s, *rays, options))

    grads = jax.grad(objective)(leaves)
    results = []
    for i, (leaf, grad) in enumerate(zip(leaves, grads)):
        for index in np.ndindex(leaf.shape):

            def at(value, i=i, leaf=leaf, index=index):
                values = list(leaves)
                values[i] = leaf.at[index].set(value)
                return float(objective(values, integral))

            name = names[i] + (str(list(index)) if index else "")
            x, ad = float(leaf[index]), float(grad[index])
            results.append(_compared(name, ad, x, at, steps, rtol, extrapolate=not edges))
    return results


def _checked_steps(steps, rtol, edges: bool, rays, fd_spp, fd_sampling) -> tuple:
    """`check_gradients`' steps and rtol, their defaults filled in, after the checks of what
    goes with what."""
    if steps is None:
        steps = (2e-2, 1e-2, 5e-3) if edges else (1e-3, 1e-4, 1e-5, 1e-6)
    rtol = (5e-2 if edges else 1e-4) if rtol is None else rtol
    if len(set(steps)) < len(steps) or any(not h > 0 for h in steps):
        raise ValueError(f"check_gradients: steps must be distinct and > 0, got {tuple(steps)}")
    if edges and rays is not None:
        raise ValueError("check_gradients: gradients='edges' is for images, not `rays`")
    if not edges and (fd_spp, fd_sampling) != (None, None):
        raise ValueError(
            "check_gradients: fd_spp and fd_sampling place the samples of the pixel integral "
            "that gradients='edges' is checked against; plain AD is checked against the image "
            "as sampled (the options' spp and the camera's sampling)"
        )
    return tuple(steps), rtol


def _compared(name: str, ad: float, x: float, at, steps, rtol: float, extrapolate: bool):
    """The `GradientCheck` of one scalar at `x`: central differences of `at(value) -> loss` at
    each step (relative to max(1, |x|)) against `ad`; Richardson estimates where `extrapolate`
    (the pixel integral's differences are noisy, not c h^2: none there)."""
    hs = tuple(rel * max(1.0, abs(x)) for rel in steps)
    fds = tuple((at(x + h) - at(x - h)) / (2 * h) for h in hs)
    errors = tuple(_relative(ad, fd) for fd in fds)
    extrapolated = richardson(hs, fds) if extrapolate else ()
    return GradientCheck(name, ad, hs, fds, errors, rtol, extrapolated)
