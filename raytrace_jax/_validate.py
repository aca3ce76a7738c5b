"""Host-side checks run when a scene is built: clear `ValueError`s instead of NaN images.

Values that are JAX tracers (inside `jit`, `grad`, `vmap`) cannot be inspected and are let through.
"""

import dataclasses
import functools
import typing

import equinox as eqx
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


def check_non_negative(owner: str, field: str, x) -> None:
    """Raise ValueError when a concrete `x` is not finite or not >= 0."""
    check_finite(owner, field, x)
    a = concrete(x)
    if a is not None and not np.all(a >= 0):
        raise ValueError(f"{owner}.{field} must be >= 0, got {a.tolist()}")


# Fields whose values must be > 0 (beyond being finite), by field name.
POSITIVE = {"index"}
# Fields whose values must be >= 0.
NON_NEGATIVE = {"constant", "linear", "quadratic", "absorption"}


def _expected_shape(annotation) -> tuple[int, ...] | None:
    """The fixed shape a jaxtyping annotation (or a union with one) names, e.g. (3,) for RGB."""
    for option in (annotation, *typing.get_args(annotation)):
        dims = getattr(option, "dim_str", None)
        if dims is not None:
            words = dims.split()
            return tuple(int(w) for w in words) if all(w.isdigit() for w in words) else None
    return None


@functools.cache
def _field_shapes(cls: type) -> dict:
    return {k: _expected_shape(v) for k, v in typing.get_type_hints(cls).items()}


def _shapes(module: eqx.Module, path: str, batch: int, out: list) -> None:
    """(path, name, leaf, expected shape, leading axes) of every array field below `module`;
    under a `vertex_materials` field each has one leading axis more (one row per vertex)."""
    shapes = _field_shapes(type(module))
    for field in dataclasses.fields(module):
        if field.metadata.get("static", False):
            continue
        value = getattr(module, field.name)
        where = f"{path}.{field.name}"
        extra = batch + (field.name == "vertex_materials")
        if isinstance(value, eqx.Module):
            _shapes(value, where, extra, out)
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                if isinstance(item, eqx.Module):
                    _shapes(item, f"{where}[{i}]", extra, out)
        elif value is not None and hasattr(value, "shape"):
            shape = shapes.get(field.name)
            out.append((where, field.name, value, shape, extra))


def checked_scene(scene):
    """The scene, checked before tracing: every leaf that has a fixed shape has it (else
    ValueError naming the leaf's path); concrete float leaves are finite, `index` > 0 and the
    attenuation coefficients >= 0 (ValueError); traced ones get the same checks in the program
    (one `eqx.branched_error_if` over all of them, naming the first bad one). Catches values set
    around the constructors, e.g. by `eqx.tree_at`."""
    leaves: list = []
    _shapes(scene, "Scene", 0, leaves)
    traced, flags, messages = [], [], []
    for where, name, value, shape, batch in leaves:
        if shape is not None and jnp.shape(value)[batch:] != shape:
            raise ValueError(
                f"{where} must have shape {shape}, got {tuple(jnp.shape(value)[batch:])}"
                + (f" (after {batch} leading axis)" if batch else "")
            )
        if not jnp.issubdtype(jnp.result_type(value), jnp.floating):
            continue
        bad = lambda a, xp: ~xp.isfinite(a)
        rule = "be finite"
        if name in POSITIVE:
            bad, rule = (lambda a, xp: ~(a > 0) | ~xp.isfinite(a)), "be finite and > 0"
        elif name in NON_NEGATIVE:
            bad, rule = (lambda a, xp: ~(a >= 0) | ~xp.isfinite(a)), "be finite and >= 0"
        a = concrete(value)
        if a is not None:  # NumPy on the host: under an outer jit, jnp would stage the check
            if np.any(bad(a, np)):
                raise ValueError(f"{where} must {rule}, got {a.tolist()}")
        else:
            traced.append(value)
            flags.append(jnp.any(bad(value, jnp)))
            messages.append(f"{where} must {rule}")
    if not traced:
        return scene
    flags = jnp.stack(flags)
    checked = eqx.branched_error_if(traced, jnp.any(flags), jnp.argmax(flags), messages)
    replaced = {id(old): new for old, new in zip(traced, checked)}
    return jax.tree.map(lambda x: replaced.get(id(x), x), scene)
