"""Affine 4x4 transforms acting on column vectors (as in the SBT format): compose with `@`,
the outermost transform on the left, e.g. `translate(0, 0, -2) @ scale(15, 15, 1)`."""

import jax.numpy as jnp
import numpy as np

from .._custom_types import ArrayLike, Matrix4
from .._validate import check_finite, concrete, float_array


def translate(x: ArrayLike, y: ArrayLike, z: ArrayLike) -> Matrix4:
    """Translation by (x, y, z)."""
    m = jnp.eye(4, dtype=jnp.result_type(float))
    return m.at[:3, 3].set(float_array(jnp.stack([float_array(x), float_array(y), float_array(z)])))


def scale(sx: ArrayLike, sy: ArrayLike | None = None, sz: ArrayLike | None = None) -> Matrix4:
    """Scaling: uniform with one argument, per axis with three."""
    if (sy is None) != (sz is None):
        raise ValueError("scale takes one factor or three")
    s = float_array(sx)
    factors = (
        jnp.stack([s, s, s]) if sy is None else jnp.stack([s, float_array(sy), float_array(sz)])
    )
    return jnp.diag(jnp.concatenate([factors, jnp.ones(1, factors.dtype)]))


def rotate(axis: ArrayLike, radians: ArrayLike) -> Matrix4:
    """Right-handed rotation by `radians` about `axis` (normalised), Rodrigues' formula."""
    a = float_array(axis, (3,))
    length = jnp.sqrt(jnp.sum(a * a))
    c = concrete(length)
    if c is not None and not c > 0:
        raise ValueError("rotate: the axis must be a non-zero vector")
    x, y, z = a / length
    theta = float_array(radians)
    cos, sin = jnp.cos(theta), jnp.sin(theta)
    k = jnp.stack([jnp.stack([0 * x, -z, y]), jnp.stack([z, 0 * x, -x]), jnp.stack([-y, x, 0 * x])])
    r = jnp.eye(3, dtype=a.dtype) + sin * k + (1 - cos) * (k @ k)
    return jnp.eye(4, dtype=a.dtype).at[:3, :3].set(r)


def check_transform(owner: str, m) -> None:
    """Raise ValueError for a non-finite, non-affine or singular 4x4 transform."""
    check_finite(owner, "transform", m)
    a = concrete(m)
    if a is None:
        return
    if a.shape != (4, 4):
        raise ValueError(f"{owner}.transform must have shape (4, 4), got {a.shape}")
    if not np.allclose(a[3], [0, 0, 0, 1]):
        raise ValueError(
            f"{owner}.transform must be affine (last row 0 0 0 1), got {a[3].tolist()}"
        )
    lin = a[:3, :3].astype(np.float64)
    size = np.abs(lin).max()
    if size == 0 or abs(np.linalg.det(lin)) <= 1e-12 * size**3:
        raise ValueError(f"{owner}.transform is singular: {a.tolist()}")
