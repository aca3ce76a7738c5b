"""A Dogleg trust-region solver whose step to the region's edge is computed stably in float32,
made of optimistix's public parts (a descent of our own in an `optx.AbstractGaussNewton` with
`optx.ClassicalTrustRegion`), as optimistix's guide to mixing solvers describes."""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from ._math import safe_div


def _dot(x, y) -> jax.Array:
    return sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y)))


class DoglegPoints(eqx.Module):
    """The two ends of the dogleg: the Newton point N and the Cauchy point C (pytrees like y)."""

    newton: object
    cauchy: object
    newton_norm: jax.Array
    cauchy_norm: jax.Array
    result: optx.RESULTS


class StableDoglegDescent(optx.AbstractDescent):
    """The dogleg in a two-norm trust region of radius r: C scaled onto the edge while |C| >= r,
    else on the leg C + s (N - C) with |.| = r, s the root in [0, 1] of a s^2 + 2 b s - c = 0
    (a = |N - C|^2, b = <C, N - C>, c = r^2 - |C|^2 >= 0) in the form without cancellation:
    s = c / (b + sqrt(b^2 + a c)) for b >= 0, else (sqrt(b^2 + a c) - b) / a (Press et al.,
    Numerical Recipes, 5.6); N itself once r >= |N|. The discriminant is a sum of non-negative
    terms. `optx.DoglegDescent`'s closed form, in t = 1 + s, cancels to rounding error in float32
    where |N| is thousands of times |C| (a near-singular J^T J, as plain AD's d/d(index) makes
    it): its step missed the edge by up to 67% (`test_fit.py`'s cases), or was NaN."""

    linear_solver: lx.AbstractLinearSolver = lx.AutoLinearSolver(well_posed=None)

    def init(self, y, f_info_struct) -> DoglegPoints:
        del f_info_struct
        zero = jnp.zeros((), jnp.result_type(*jax.tree.leaves(y)))
        return DoglegPoints(y, y, zero, zero, optx.RESULTS.successful)

    def query(self, y, f_info: optx.FunctionInfo.ResidualJac, state) -> DoglegPoints:
        del y, state
        if not isinstance(f_info, optx.FunctionInfo.ResidualJac):
            raise ValueError("StableDoglegDescent needs a least-squares solver (residuals)")
        grad = f_info.compute_grad()  # J^T r
        along = f_info.jac.mv(grad)
        curvature = _dot(along, along)  # |J g|^2
        # the Cauchy point's length along -g, 0 where J g is too small to divide by (as
        # optimistix's DoglegDescent guards it: a tiny curvature would overflow the step)
        scale = safe_div(_dot(grad, grad), curvature, tiny=jnp.finfo(curvature.dtype).eps)
        cauchy = jax.tree.map(lambda g: -scale * g, grad)
        solution = lx.linear_solve(f_info.jac, f_info.residual, self.linear_solver, throw=False)
        newton = jax.tree.map(jnp.negative, solution.value)  # N = -J^+ r
        result = optx.RESULTS.promote(solution.result)
        return DoglegPoints(newton, cauchy, optx.two_norm(newton), optx.two_norm(cauchy), result)

    def step(self, step_size, state: DoglegPoints):
        radius = state.newton_norm * step_size
        leg = jax.tree.map(lambda n, c: n - c, state.newton, state.cauchy)
        a, b = _dot(leg, leg), _dot(state.cauchy, leg)
        c = jnp.maximum(radius**2 - state.cauchy_norm**2, 0.0)
        root = jnp.sqrt(b**2 + a * c)
        num, den = jnp.where(b >= 0, c, root - b), jnp.where(b >= 0, b + root, a)
        s = jnp.where(step_size < 1, jnp.clip(safe_div(num, den), 0.0, 1.0), 1.0)
        # inside the radius: along the leg (or N itself); else C scaled onto the edge (0 if C is)
        shrink = safe_div(radius, state.cauchy_norm)
        on_leg = state.cauchy_norm <= radius
        step = jax.tree.map(
            lambda c, d: jnp.where(on_leg, c + s * d, c * shrink), state.cauchy, leg
        )
        return step, state.result


def _quiet(**_) -> None:
    """A solver's `verbose` that prints nothing."""


class StableDogleg(optx.AbstractGaussNewton):
    """Gauss-Newton with the `StableDoglegDescent` in a classical trust region: what
    `fit(solver="dogleg")` runs."""

    rtol: float
    atol: float
    norm: Callable = optx.max_norm
    descent: StableDoglegDescent = StableDoglegDescent()
    search: optx.ClassicalTrustRegion = optx.ClassicalTrustRegion()
    verbose: Callable[..., None] = _quiet
