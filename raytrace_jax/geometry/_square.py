"""The square x, y in [-0.5, 0.5] in the plane z = 0 (the SBT format's); two-sided."""

import jax.numpy as jnp

from .._custom_types import ArrayLike, Matrix4
from .._materials import Material
from .._math import distance_div
from ._shape import AbstractShape, first_valid, init_shape


class Square(AbstractShape):
    """A unit square in the object's z = 0 plane, normal +z, placed by `transform`."""

    material: Material
    transform: Matrix4

    def __init__(self, material: Material | None = None, transform: ArrayLike | None = None):
        init_shape(self, material, transform)

    def params(self) -> tuple:
        return ()

    @staticmethod
    def candidates(params: tuple, o, d):
        """t = -o_z / d_z; a ray parallel to the plane (`distance_div`) misses."""
        t = distance_div(-o[2], d[2])
        finite_t = jnp.where(jnp.isfinite(t), t, 0.0)
        px, py = o[0] + finite_t * d[0], o[1] + finite_t * d[1]
        hit = jnp.isfinite(t) & (jnp.abs(px) <= 0.5) & (jnp.abs(py) <= 0.5)
        n = jnp.zeros((1, 3), o.dtype).at[0, 2].set(1.0)
        return first_valid(hit, t)[None], n

    @staticmethod
    def uv(params: tuple, p):
        """The SBT format's (x + 0.5, y + 0.5)."""
        return jnp.stack([p[0] + 0.5, p[1] + 0.5])

    @staticmethod
    def margin(params: tuple, o, d):
        """0.5 - max(|x|, |y|) where the line meets the plane z = 0."""
        t = distance_div(-o[2], d[2], 0.0)
        return 0.5 - jnp.maximum(jnp.abs(o[0] + t * d[0]), jnp.abs(o[1] + t * d[1]))
