"""optimistix's Dogleg with its step to the trust region's edge computed stably in float32."""

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from ._math import safe_div


def _dot(x, y) -> jax.Array:
    return sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y)))


class StableDoglegDescent(optx.DoglegDescent):
    """`optx.DoglegDescent` (a two-norm trust region of radius r) whose step on the leg from the
    Cauchy point C to the Newton point N, C + s (N - C) with |.| = r, takes the root s in [0, 1]
    of a s^2 + 2 b s - c = 0 (a = |N - C|^2, b = <C, N - C>, c = r^2 - |C|^2 >= 0) in the form
    without cancellation: s = c / (b + sqrt(b^2 + a c)) for b >= 0, else (sqrt(b^2 + a c) - b)
    / a (Press et al., Numerical Recipes, 5.6). Its discriminant is a sum of non-negative terms.
    optimistix solves for t = 1 + s: in float32, where |N| is thousands of times |C| (a
    near-singular J^T J, as plain AD's d/d(index) makes it), its b^2 - 4ac cancels to rounding
    error, and the step misses the edge by up to 67% (`test_fit.py`'s cases), or is NaN on
    the glass fit."""

    def step(self, step_size, state):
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


def dogleg(rtol: float, atol: float) -> optx.Dogleg:
    """`optx.Dogleg(rtol, atol)` with the `StableDoglegDescent`: what `fit(solver="dogleg")`
    runs."""
    solver = optx.Dogleg(rtol=rtol, atol=atol)
    return eqx.tree_at(lambda s: s.descent, solver, StableDoglegDescent())
