"""Inverse rendering: `fit` scene parameters to target images with optimistix (imported by the
functions that step a solver: its import is no part of `import raytrace_jax`).

The fit is least squares on the residual image r(u) = sqrt(w) (render(scene(u)) - target), with
u the free values of the selected parameters (`_parameters`). The solver is stepped from Python
(`init`, then jitted `step` and `terminate`), so that each step can be reported, Ctrl-C returns
the last accepted point, and a buffer overflow is retried with a larger buffer. The step is
compiled once per structure (`_advance`: the scene's values but the fitted ones, which prune its
branches, the parameters, solver and options); targets, weights and start values are arguments,
so a second fit of the structure from another start or to another target compiles nothing.

Gradients: a parameter that moves no edge (shading coefficients, light colours) gets plain AD,
its exact derivative. One that moves edges (index, geometry, camera, light positions) needs the
derivative of the pixel integrals, which plain AD misses (docs/edges.md). `gradients="auto"`
gives those central differences of the rendered image (`DIFFERENCE_STEP` of the value, 2 renders
per parameter in the Jacobian); `"edges"` the edge-sampling term of `render`; `"plain"` AD only.
"""

import dataclasses
import hashlib
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ._camera import Camera
from ._colour import srgb_encode
from ._edges import EdgeGradients
from ._image_files import read_image
from ._options import RenderOptions, checked_edges, options_of
from ._parameters import Parameter, from_free, inside, select, to_free
from ._scene import Scene
from ._tracer import remembered_capacity, render

# Central differences move a value by this fraction of max(|value|, 1) either way.
DIFFERENCE_STEP = 1e-2
# The verdict probes each value this far (same units) either way from where the solver stopped.
PROBES = (1e-3, 1e-2)
# A probe lower than the final loss by more than this fraction says the fit stalled.
PROBE_RTOL = 1e-4
# The solver is stopped when this many steps in a row lower the loss by less than rtol of it
# (in float32 a solver's own test on the step can fail to pass at a nonzero residual).
STATIONARY_STEPS = 10

GRADIENTS = ("auto", "plain", "edges", "differences")  # `fit`'s modes, the CLI's choices
SOLVERS = ("levenberg-marquardt", "gauss-newton", "dogleg", "bfgs")  # `solver=` by name


def solver_class(name: str) -> type:
    """The optimistix solver class of one of `SOLVERS`' names."""
    import optimistix as optx

    from ._dogleg import StableDogleg

    classes = (optx.LevenbergMarquardt, optx.GaussNewton, StableDogleg, optx.BFGS)
    return dict(zip(SOLVERS, classes))[name]


class FitStep(NamedTuple):
    """What a progress callback receives after each solver step: its number, the `loss` at the
    `values` it started from, and its time."""

    step: int
    loss: float
    values: dict[str, np.ndarray]
    seconds: float


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The outcome of `fit`.

    **Attributes:** `scene` (the fitted scene), `values` (fitted values by parameter name),
    `losses` (the loss of each accepted point, the start first), `steps` (solver steps),
    `seconds` (wall time of the fit), `result` (the optimistix `RESULTS`), `converged` and
    `message` (the verdict: a fit that stops at `max_steps`, on a staircase, at a step to a
    non-finite value, or is interrupted says so).
    """

    scene: Scene
    values: dict[str, np.ndarray]
    losses: tuple[float, ...]
    steps: int
    seconds: float
    result: Any
    converged: bool
    message: str


def fit(
    scene: Scene,
    targets,
    where,
    *,
    solver=None,
    loss: str = "l2",
    space: str = "linear",
    mask=None,
    weights=None,
    cameras: Sequence[Camera] | None = None,
    bounds: dict | None = None,
    gradients: str | EdgeGradients = "auto",
    max_steps: int = 256,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    progress: bool | Callable[[FitStep], None] | None = None,
    options: RenderOptions | None = None,
    **settings,
) -> FitResult:
    """Fit the parameters `where` selects so that `scene` renders as `targets`.

    **Arguments:**

    - `targets`: a linear RGB image (height, width, 3), a stack (views, height, width, 3), or an
      image file (`read_image`: EXR as stored, 8-bit sRGB decoded).
    - `where`: a function of the scene returning the fitted leaves (as `eqx.tree_at` takes it),
      or names: `"glass.index"` (a `.ray` object or material `name`), `"objects[2].translation"`,
      `"camera.fov"`, `"lights[0].position"`, `"ambient"`; see `_parameters.select`.
    - `solver`: an optimistix least-squares solver (default `LevenbergMarquardt(rtol, atol)`),
      minimiser (on the loss), or one of the names in `SOLVERS`.
    - `loss`: `"l2"`, the mean of the squared (weighted) residuals.
    - `space`: `"linear"` or `"srgb"` (residuals of sRGB-encoded values).
    - `mask`, `weights`: per-pixel (height, width) or per-value, broadcast to the targets; a
      residual is weighted by sqrt(weight), masked-out pixels not at all.
    - `cameras`: one camera per target view (same size); None: every target shows `scene.camera`.
    - `bounds`: `{name: (lo, hi)}` replacing the defaults (coefficients [0, 1], index > 1, ...).
    - `gradients`: `"auto"`, `"plain"`, `"edges"`, `"differences"` or an `EdgeGradients`
      (see the module docstring).
    - `max_steps`, `rtol`, `atol`: the solver's budget and tolerances.
    - `progress`: True prints each step; a function is called with a `FitStep`.
    - `options`, `settings`: the renders' `RenderOptions` and fields over them, as for
      `render` (`depth`, `spp`, ...); the gradient is chosen by `gradients` above.
    """
    render_options = options_of("fit", options, settings)
    render_options.refuse("fit", {"gradients": "fit chooses the gradient with `gradients=`"})
    start = time.perf_counter()
    params = select(scene, where, bounds)
    problem = _Problem.build(
        scene,
        targets,
        params,
        cameras=cameras,
        mask=mask,
        weights=weights,
        space=space,
        loss=loss,
        gradients=_gradient_mode(gradients, params),
        options=render_options,
    )
    solver = _solver(solver, rtol, atol)
    u, losses, steps, result, stop = _solve(problem, solver, max_steps, progress, rtol)
    values = problem.values(u)
    converged, message = _verdict(problem, values, losses, steps, result, stop, max_steps)
    fitted = problem.scene_at(values, base=scene)
    named = {p.name: np.asarray(v) for p, v in zip(params, values)}
    seconds = time.perf_counter() - start
    return FitResult(fitted, named, tuple(losses), steps, seconds, result, converged, message)


def _gradient_mode(gradients, params: tuple[Parameter, ...]):
    if isinstance(gradients, EdgeGradients):
        return checked_edges(gradients)  # checked before any render
    if not isinstance(gradients, str) or gradients not in GRADIENTS:
        raise ValueError(
            f"gradients must be one of {GRADIENTS} or an EdgeGradients, got {gradients!r}"
        )
    if gradients == "auto":
        return "differences" if any(p.moves_edges for p in params) else "plain"
    return gradients


def _solver(solver, rtol: float, atol: float):
    import optimistix as optx

    if solver is None:
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if isinstance(solver, str):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {sorted(SOLVERS)} or a solver, got {solver!r}")
        return solver_class(solver)(rtol=rtol, atol=atol)
    if not isinstance(solver, optx.AbstractLeastSquaresSolver | optx.AbstractMinimiser):
        raise ValueError(
            f"solver must be an optimistix least-squares solver or minimiser, got {solver!r}"
        )
    return solver


class _Problem(eqx.Module):
    """The residual of a fit: the scene with the start values, the views, encoded targets and
    the square roots of the weights (views, height, width, 3). A pytree whose static part
    (parameters, space, modes) is compared by value, so fits of one structure share a compiled
    step (`_advance`)."""

    views: Camera | None  # cameras stacked along a leading axis, or None: the scene's own
    targets: jax.Array
    sqrt_weights: jax.Array
    # the scene with the start values: static (its values prune the program's branches)
    frozen: "_Frozen" = eqx.field(static=True)
    count: float = eqx.field(static=True)  # the number of weighted values (their mean: the loss)
    params: tuple[Parameter, ...] = eqx.field(static=True)
    space: str = eqx.field(static=True)
    gradients: Any = eqx.field(static=True)  # "plain", "differences" or render's `gradients`
    options: RenderOptions = eqx.field(static=True)  # the renders' options

    @property
    def start(self) -> Scene:
        return self.frozen.scene

    @classmethod
    def build(
        cls, scene, targets, params, *, cameras, mask, weights, space, loss, gradients, options
    ):
        """The checked problem: `gradients` the fit's mode, `options` the renders' options."""
        if loss != "l2":
            raise ValueError(f"loss must be 'l2', got {loss!r}")
        if space not in ("linear", "srgb"):
            raise ValueError(f"space must be 'linear' or 'srgb', got {space!r}")
        targets = _targets(targets)
        views = _views(scene, cameras, targets.shape)
        if views is not None and any(p.name.startswith("camera") for p in params):
            raise ValueError(
                "a camera parameter cannot be fitted with `cameras=` (they replace it)"
            )
        w = _weights(targets.shape, mask, weights)
        start = _with_values(scene, params, [inside(p, p.get(scene)) for p in params])
        encoded = srgb_encode(targets) if space == "srgb" else targets
        count = float(np.count_nonzero(np.broadcast_to(w, targets.shape)))
        if count == 0:
            raise ValueError("mask/weights leave no pixel to fit")
        dtype = jnp.result_type(float)
        return cls(
            views,
            jnp.asarray(encoded, dtype),
            jnp.sqrt(w).astype(dtype),
            _Frozen(start, params),
            count,
            params,
            space,
            gradients,
            options,
        )

    def free(self) -> tuple:
        return tuple(to_free(p.get(self.start), p.bounds) for p in self.params)

    def values(self, u: tuple) -> tuple:
        return tuple(from_free(ui, p.bounds) for ui, p in zip(u, self.params))

    def named(self, u: tuple) -> dict[str, np.ndarray]:
        return {p.name: np.asarray(v) for p, v in zip(self.params, self.values(u))}

    def scene_at(self, values: tuple, base: Scene | None = None) -> Scene:
        return _with_values(self.start if base is None else base, self.params, values)

    def render(self, scene: Scene, gradients="plain") -> jax.Array:
        """The images of every view, (views, height, width, 3)."""
        one = lambda s: render(s, self.options, gradients=gradients)
        if self.views is None:
            return one(scene)[None]
        at = lambda camera: one(eqx.tree_at(lambda s: s.camera, scene, camera))
        return jax.lax.map(at, self.views)  # in turn: a vmapped tracer runs every step

    def images(self, values: tuple) -> jax.Array:
        """The images at `values` with the gradient mode of the fit."""
        if self.gradients == "differences":
            edges = tuple(p.moves_edges for p in self.params)
            return _with_differences(lambda v: self.render(self.scene_at(v)), edges)(values)
        return self.render(self.scene_at(values), self.gradients)

    def residual(self, images: jax.Array) -> jax.Array:
        """sqrt(w) (images - targets), in the fit's colour space."""
        encoded = srgb_encode(images) if self.space == "srgb" else images
        return self.sqrt_weights * (encoded - self.targets)

    def loss(self, r) -> jax.Array:
        return jnp.sum(r**2) / self.count

    def each(self, values: tuple) -> np.ndarray:
        """The images at concrete `values`, rendered view by view outside jit: the first call
        sizes the ray buffer for the jitted steps, later ones reuse `render`'s compiled program."""
        scene = self.scene_at(values)
        if self.views is None:
            return np.asarray(render(scene, self.options))[None]
        cameras = [jax.tree.map(lambda x: x[i], self.views) for i in range(len(self.targets))]
        at = lambda c: np.asarray(render(eqx.tree_at(lambda s: s.camera, scene, c), self.options))
        return np.stack([at(c) for c in cameras])


class _Frozen:
    """A concrete scene as a static value of a jitted function, equal to another with the same
    structure and values but for the fitted `params` (which the step replaces)."""

    def __init__(self, scene: Scene, params: tuple[Parameter, ...]):
        self.scene = scene
        neutral = _with_values(scene, params, [jnp.zeros_like(p.get(scene)) for p in params])
        leaves, treedef = jax.tree.flatten(neutral)
        digest = hashlib.sha1()
        for x in leaves:
            x = np.asarray(x)
            digest.update(f"{x.dtype}{x.shape}".encode())
            digest.update(x.tobytes())
        self.key = (treedef, digest.hexdigest())

    def __hash__(self) -> int:
        return hash(self.key)

    def __eq__(self, other) -> bool:
        return isinstance(other, _Frozen) and self.key == other.key


def _with_values(scene: Scene, params, values) -> Scene:
    """`scene` with each parameter set to its value, in the dtype of the value it replaces."""
    for p, v in zip(params, values):
        scene = p.set(scene, jnp.asarray(v, jnp.result_type(p.get(scene))))
    return scene


def _with_differences(image_of: Callable, moves_edges: tuple[bool, ...]) -> Callable:
    """`image_of(values)` whose JVP is AD for the values that move no edge and, for each
    component x_j of those that do, the central difference (f(x + h e_j) - f(x - h e_j)) / 2h
    with h = `DIFFERENCE_STEP` max(|x_j|, 1): a Jacobian column of the primal alone, so the
    JVP stays linear in the tangent (transposable, as a least-squares solver needs)."""

    @jax.custom_jvp
    def images(values):
        return image_of(values)

    @images.defjvp
    def images_jvp(primals, tangents):
        (values,), (dvalues,) = primals, tangents
        shading = tuple(jnp.zeros_like(t) if e else t for t, e in zip(dvalues, moves_edges))
        out, d_out = jax.jvp(image_of, (values,), (shading,))
        moving = [i for i, e in enumerate(moves_edges) if e]
        if not moving:
            return out, d_out
        # every component that moves edges in one vector x (n,), so that the 2n moved renders
        # are one `lax.map` of one render in the program (vmapped, every buffer step of every
        # render would run)
        x, unravel = ravel_pytree([values[i] for i in moving])
        t = ravel_pytree([dvalues[i] for i in moving])[0]

        def at(v):  # the values with those components at v
            parts = iter(unravel(v))
            return image_of(tuple(next(parts) if e else w for w, e in zip(values, moves_edges)))

        h = DIFFERENCE_STEP * jnp.maximum(jnp.abs(x), 1.0)
        steps = jnp.eye(x.size, dtype=x.dtype) * h
        moved = jax.lax.map(at, jnp.concatenate([x + steps, x - steps]))
        columns = moved[: x.size] - moved[x.size :]
        return out, d_out + jnp.tensordot(t / (2 * h), columns, axes=1)

    return images


def _targets(targets) -> np.ndarray:

    if isinstance(targets, str) or hasattr(targets, "__fspath__"):
        targets = read_image(targets)
    elif isinstance(targets, (list, tuple)):
        targets = np.stack([np.asarray(t) for t in targets])
    targets = np.asarray(targets, dtype=np.float64)
    if targets.ndim == 3:
        targets = targets[None]
    if targets.ndim != 4 or targets.shape[-1] != 3:
        raise ValueError(
            f"targets must be RGB images (height, width, 3) or (views, height, width, 3), got "
            f"shape {targets.shape}"
        )
    if not np.all(np.isfinite(targets)):
        bad = np.argwhere(~np.isfinite(targets))[0]
        raise ValueError(f"targets hold NaN or Inf (first at view, row, column {tuple(bad[:3])})")
    return targets


def _views(scene: Scene, cameras, shape) -> Camera | None:
    k, h, w = shape[:3]
    cams = [scene.camera] if cameras is None else list(cameras)
    if cameras is not None and len(cams) != k:
        raise ValueError(f"{len(cams)} cameras for {k} target images")
    for i, c in enumerate(cams):
        if not isinstance(c, Camera):
            raise ValueError(f"cameras[{i}] is a {type(c).__name__}, not a Camera")
        if (c.height, c.width) != (h, w):
            which = "scene.camera" if cameras is None else f"cameras[{i}]"
            raise ValueError(f"the targets are {w}x{h} but {which} renders {c.width}x{c.height}")
    return None if cameras is None else jax.tree.map(lambda *x: jnp.stack(x), *cams)


def _weights(shape, mask, weights) -> np.ndarray:
    w = np.ones(shape)
    for what, value in (("mask", mask), ("weights", weights)):
        if value is None:
            continue
        value = np.asarray(value, dtype=np.float64)
        if value.ndim in (2, 3) and value.shape[-2:] == shape[1:3]:
            value = value[..., None]  # per pixel
        try:
            value = np.broadcast_to(value, shape)
        except ValueError:
            raise ValueError(
                f"{what} of shape {np.shape(value)} does not fit targets {shape}"
            ) from None
        if not np.all(np.isfinite(value)) or np.any(value < 0):
            raise ValueError(f"{what} must be finite and >= 0")
        w = w * (value != 0 if what == "mask" else value)
    return w


def _solve(problem: _Problem, solver, max_steps: int, progress, rtol: float):
    """Step `solver` from the start until it terminates, `max_steps`, a step to values the
    render refuses (non-finite), or Ctrl-C: the last accepted free values, the loss of each
    accepted point, steps, the result and why it stopped."""
    import optimistix as optx

    u = problem.free()
    problem.each(problem.values(u))  # sizes the ray buffer of the jitted steps
    buffer = remembered_capacity(problem.start, problem.options)
    state, grown = _init(solver, problem, buffer, u), 0
    losses, steps, result, stop = [], 0, optx.RESULTS.successful, "terminated"
    best, since = math.inf, 0
    try:
        while steps < max_steps:
            t0, at = time.perf_counter(), u  # a step's loss is that of the values it starts from
            try:
                u, state, loss, done, result, finite = _advance(solver, problem, buffer, u, state)
            except eqx.EquinoxRuntimeError:
                # a check inside the step failed: its trial point (or the current one) needs
                # more rays than the remembered buffer (a concrete render there grows it), else
                # the error is the user's to see
                _size_buffer_at(problem, (u, getattr(state, "y_eval", u)))
                before, buffer = buffer, remembered_capacity(problem.start, problem.options)
                if buffer == before or grown == 3:
                    raise
                grown += 1
                continue
            if not losses or float(loss) != losses[-1]:  # a rejected step repeats the loss
                losses.append(float(loss))  # the loss at `at`, where the step started
            if not bool(finite):  # the solver stepped to a non-finite value anyway
                u, stop = at, "non-finite"
                break
            steps += 1
            if progress:  # the values by name cost host round trips: only when reported
                seconds = time.perf_counter() - t0
                _report(progress, FitStep(steps, float(loss), problem.named(at), seconds))
            best, since = (float(loss), 0) if loss < best * (1 - rtol) else (best, since + 1)
            if bool(done) or result != optx.RESULTS.successful or since == STATIONARY_STEPS:
                break
        else:
            stop = "max_steps"
    except KeyboardInterrupt:
        stop = "interrupted"
    return u, losses, steps, result, stop


def _objective(solver) -> Callable:
    """fn(u, problem) -> (what `solver` minimises, the loss): the residual for least squares,
    half its squared norm for a minimiser."""
    minimiser = _minimises(solver)

    def fn(u, problem: _Problem):
        # a trial point with a non-finite value is rendered at the start values (the render
        # refuses non-finite values) and given an infinite residual: the solver rejects it, or,
        # if it steps there anyway, `_solve` stops at the last accepted point
        values = problem.values(u)
        finite = _all_finite(values)
        starts = tuple(p.get(problem.start) for p in problem.params)
        safe = tuple(jnp.where(finite, v, jnp.asarray(s, v.dtype)) for v, s in zip(values, starts))
        r = jnp.where(finite, problem.residual(problem.images(safe)), jnp.inf)
        return (0.5 * jnp.sum(r**2) if minimiser else r), problem.loss(r)

    return fn


def _all_finite(values: tuple) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in values]))


def _minimises(solver) -> bool:
    """Whether `solver` is an optimistix minimiser (else a least-squares solver)."""
    import optimistix as optx

    return isinstance(solver, optx.AbstractMinimiser)


def _solver_options(solver) -> dict:
    """Least squares: the Jacobian in forward mode (few parameters, many residuals). A
    minimiser: the loss's gradient in reverse mode, one backward pass however many parameters
    (the central differences' JVP is linear in the tangent, so it transposes too)."""
    return {"autodiff_mode": "bwd"} if _minimises(solver) else {"jac": "fwd"}


@eqx.filter_jit
def _init(solver, problem: _Problem, buffer, u):
    """The solver's state at `u`, jitted like `_advance`: its static part (the jaxprs of a
    linearised residual) then comes from the cache, so the next fit of the same structure
    finds `_advance` compiled."""
    del buffer
    fn, options = _objective(solver), _solver_options(solver)
    f_struct, aux_struct = jax.eval_shape(fn, u, problem)
    return solver.init(fn, u, problem, options, f_struct, aux_struct, frozenset())


@eqx.filter_jit
def _advance(solver, problem: _Problem, buffer, u, state):
    """One solver step and its termination test, compiled once per solver, problem structure
    and remembered ray `buffer` (static: the capacity the renders inside were traced with)."""
    del buffer  # only part of the cache key: `render` reads the remembered capacity
    fn, options, tags = _objective(solver), _solver_options(solver), frozenset()
    u, state, loss = solver.step(fn, u, problem, options, state, tags)
    done, result = solver.terminate(fn, u, problem, options, state, tags)
    return u, state, loss, done, result, _all_finite(problem.values(u))


def _size_buffer_at(problem: _Problem, points: tuple) -> None:
    """Concrete renders at each of the free `points` whose values are finite: an overflow of
    the remembered ray buffer there is retried larger and remembered (`render`)."""
    for u in points:
        values = problem.values(u)
        if bool(_all_finite(values)):
            problem.each(values)


def _report(progress, step: FitStep) -> None:
    if callable(progress):
        progress(step)
    elif progress:
        values = "  ".join(f"{k}={_short(v)}" for k, v in step.values.items())
        print(
            f"step {step.step:4d}  loss {step.loss:.6e}  {values}  {step.seconds:.2f} s", flush=True
        )


def _short(v: np.ndarray) -> str:
    return (
        f"{float(v):.6g}"
        if np.ndim(v) == 0
        else "(" + ", ".join(f"{x:.6g}" for x in np.ravel(v)) + ")"
    )


def _verdict(problem: _Problem, values, losses, steps, result, stop, max_steps):
    """(converged, message): the solver's word, checked by probing the loss around the end."""
    import optimistix as optx

    final = losses[-1] if losses else float("nan")
    if stop == "interrupted":
        return False, f"interrupted after {steps} steps (loss {final:.4g}): the last accepted point"
    if stop == "max_steps":
        return False, f"not converged: max_steps={max_steps} reached (loss {final:.4g})"
    if stop == "non-finite":
        return False, (
            f"the solver stepped to a non-finite value after {steps} steps (loss {final:.4g}): "
            "the last accepted point (try solver='levenberg-marquardt')"
        )
    if result != optx.RESULTS.successful:
        return False, f"the solver failed after {steps} steps: {optx.RESULTS[result]}"
    (name, value, lower), flat = _probe(problem, values)
    if lower < final * (1 - PROBE_RTOL):
        return False, (
            f"stalled after {steps} steps: the loss is {100 * (1 - lower / final):.2g}% lower "
            f"({lower:.4g} against {final:.4g}) at {name} = {_short(value)} (a staircase loss "
            "or a gradient that misses edges: try gradients='differences' or 'edges', or more spp)"
        )
    probes = "/".join(f"{100 * h:g}%" for h in PROBES)
    if flat is not None:  # a minimum raises the loss around it; a step of a staircase does not
        return False, (
            f"stalled after {steps} steps on a flat loss (loss {final:.4g}): moving {flat} by "
            f"{probes} leaves it exactly as it is (the image changes in steps, sample by "
            "sample, or not at all: try more spp, a larger image or gradients='edges')"
        )
    return True, f"converged after {steps} steps (loss {final:.4g}; no move of {probes} lowers it)"


def _probe(problem: _Problem, values):
    """The lowest loss with one value moved by each of `PROBES` (of max(|x|, 1)) either way,
    within its bounds: (which parameter, its value there, that loss); and the name of the first
    value whose every move one way leaves a loss above 0 exactly as at `values` (None if none):
    the tread of a staircase, not a minimum."""
    loss_at = lambda v: float(problem.loss(problem.residual(problem.each(v))))
    here = loss_at(values)
    best, flat = (None, None, math.inf), None
    for i, (p, x) in enumerate(zip(problem.params, values)):
        x = np.asarray(x, dtype=np.float64)
        for j in range(x.size):
            for sign in (1.0, -1.0):
                same = []
                for h in PROBES:
                    y = x.copy().reshape(-1)
                    y[j] = np.clip(y[j] + sign * h * max(abs(y[j]), 1.0), *p.bounds)
                    if y[j] == x.reshape(-1)[j]:  # on its bound: no move this way
                        continue
                    y = y.reshape(x.shape)
                    moved = (
                        *values[:i],
                        jnp.asarray(y, jnp.result_type(values[i])),
                        *values[i + 1 :],
                    )
                    loss = loss_at(moved)
                    same.append(loss == here)
                    if loss < best[2]:
                        best = (p.name, y, loss)
                if flat is None and here > 0 and same and all(same):
                    flat = (
                        p.name + (f"[{j}]" if x.size > 1 else "") + (" up" if sign > 0 else " down")
                    )
    return best, flat
