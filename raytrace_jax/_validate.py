"""Host-side checks run when a scene is built: clear `ValueError`s instead of NaN images.

Values that are JAX tracers (inside `jit`, `grad`, `vmap`) cannot be inspected and are let through.
"""

import jax
import jax.numpy as jnp
import numpy as np


def float_array(x, shape: tuple[int, ...] | None = None) -> jax.Array:
    """`x` as an array of JAX's default float dtype, broadcast to `shape` if given. Values too
    large for the dtype become inf (and are then refused by `check_finite`), without a warning."""
    dtype = jnp.result_type(float)
    if not isinstance(x, jax.Array | jax.core.Tracer):
        with np.errstate(over="ignore"):
            x = np.asarray(x, dtype=dtype)
        # broadcast on the host: a NaN then reaches `check_finite` even under jax_debug_nans
        return jnp.asarray(x if shape is None else np.broadcast_to(x, shape), dtype=dtype)
    a = jnp.asarray(x, dtype=dtype)
    return a if shape is None else jnp.broadcast_to(a, shape)


def concrete(x) -> np.ndarray | None:
    """`x` as a NumPy array, or None when it is a tracer."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def check_finite(owner: str, field: str, x) -> None:
    """Raise ValueError when a concrete `x` holds NaN or inf."""
    a = concrete(x)
    if a is not None and not np.all(np.isfinite(a)):
        raise ValueError(f"{owner}.{field} must be finite, got {a.tolist()}")


def check_positive(owner: str, field: str, x) -> None:
    """Raise ValueError when a concrete `x` is not finite or not > 0."""
    check_finite(owner, field, x)
    a = concrete(x)
    if a is not None and not np.all(a > 0):
        raise ValueError(f"{owner}.{field} must be > 0, got {a.tolist()}")
