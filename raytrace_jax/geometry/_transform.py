"""Affine 4x4 transforms acting on column vectors (as in the SBT format): compose with `@`,
the outermost transform on the left, e.g. `translate(0, 0, -2) @ scale(15, 15, 1)`."""

import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import ArrayLike, Matrix4
from .._validate import FieldError, check_finite, concrete, float_array


def _values(*xs, shapes=None):
    """The array module and the values `xs` as its float arrays (broadcast to `shapes`): NumPy
    in float64 where every value is known now (no program compiled per operation, one rounding
    to JAX's float at the end, `_affine`), jax.numpy where one is traced (differentiable)."""
    shapes = shapes or (None,) * len(xs)
    if any(isinstance(x, jax.core.Tracer) for x in xs):
        return jnp, [float_array(x, shape) for x, shape in zip(xs, shapes)]
    with np.errstate(over="ignore"):
        arrays = [np.asarray(x, np.float64) for x in xs]
    return np, [
        a if shape is None else np.broadcast_to(a, shape) for a, shape in zip(arrays, shapes)
    ]


def _affine(xp, linear, offset) -> Matrix4:
    """The 4x4 transform x -> linear x + offset, in JAX's default float dtype."""
    top = xp.concatenate([linear, offset[:, None]], axis=1)
    bottom = xp.asarray([[0.0, 0.0, 0.0, 1.0]], linear.dtype)
    return float_array(xp.concatenate([top, bottom]))


def translate(x: ArrayLike, y: ArrayLike, z: ArrayLike) -> Matrix4:
    """Translation by (x, y, z)."""
    xp, (x, y, z) = _values(x, y, z)
    return _affine(xp, xp.eye(3, dtype=x.dtype), xp.stack([x, y, z]))


def scale(sx: ArrayLike, sy: ArrayLike | None = None, sz: ArrayLike | None = None) -> Matrix4:
    """Scaling: uniform with one argument, per axis with three."""
    if (sy is None) != (sz is None):
        raise ValueError("scale takes one factor or three")
    xp, factors = _values(sx, sx, sx) if sy is None else _values(sx, sy, sz)
    factors = xp.stack(factors)
    return _affine(xp, xp.diag(factors), xp.zeros(3, factors.dtype))


def rotate(axis: ArrayLike, radians: ArrayLike) -> Matrix4:
    """Right-handed rotation by `radians` about `axis` (normalised), Rodrigues' formula."""
    xp, (a, theta) = _values(axis, radians, shapes=((3,), None))
    length = xp.sqrt(xp.sum(a * a))
    c = concrete(length)
    if c is not None and not c > 0:
        raise ValueError("rotate: the axis must be a non-zero vector")
    x, y, z = a / length
    cos, sin = xp.cos(theta), xp.sin(theta)
    k = xp.stack([xp.stack([0 * x, -z, y]), xp.stack([z, 0 * x, -x]), xp.stack([-y, x, 0 * x])])
    r = xp.eye(3, dtype=a.dtype) + sin * k + (1 - cos) * (k @ k)
    return _affine(xp, r, xp.zeros(3, a.dtype))


def check_transform(owner: str, m) -> None:
    """Raise FieldError for a non-finite, non-affine or singular 4x4 transform."""
    check_finite(owner, "transform", m)
    a = concrete(m)
    if a is None:
        return
    if a.shape != (4, 4):
        raise FieldError(owner, "transform", f"must have shape (4, 4), got {a.shape}")
    if not np.allclose(a[3], [0, 0, 0, 1]):
        raise FieldError(
            owner, "transform", f"must be affine (last row 0 0 0 1), got {a[3].tolist()}"
        )
    lin = a[:3, :3].astype(np.float64)
    size = np.abs(lin).max()
    if size == 0 or abs(np.linalg.det(lin)) <= 1e-12 * size**3:
        raise FieldError(owner, "transform", f"is singular: {a.tolist()}")
