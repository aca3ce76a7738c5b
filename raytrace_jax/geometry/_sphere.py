"""The unit sphere at the origin (the SBT format's), placed by its transform."""

import jax.numpy as jnp

from .._custom_types import ArrayLike, Matrix4
from .._materials import Material
from .._math import distance_div, dot, safe_atan2, safe_div, safe_sqrt
from .._validate import check_bound, concrete, float_array
from ._shape import AbstractShape, first_valid, init_shape
from ._transform import scale, translate


class Sphere(AbstractShape):
    """A sphere: the unit sphere mapped by `transform`, or given by `center` and `radius`."""

    material: Material
    transform: Matrix4

    def __init__(
        self,
        material: Material | None = None,
        transform: ArrayLike | None = None,
        *,
        center: ArrayLike | None = None,
        radius: ArrayLike | None = None,
    ):
        if center is not None or radius is not None:
            if transform is not None:
                raise ValueError("Sphere: give either transform or center/radius, not both")
            r = float_array(1.0 if radius is None else radius)
            if concrete(r) is not None:
                check_bound("Sphere", "radius", r)
            c = float_array((0.0, 0.0, 0.0) if center is None else center, (3,))
            transform = translate(c[0], c[1], c[2]) @ scale(r)
        init_shape(self, material, transform)

    def params(self) -> tuple:
        return ()

    @staticmethod
    def candidates(params: tuple, o, d):
        """Roots of |o + t d|^2 = 1 with the cancellation-free form q = -(b + sign(b) sqrt(disc)),
        t = q / a and c / q (Numerical Recipes 5.6); a tangent ray (disc = 0) misses."""
        a, b, c = dot(d, d), dot(o, d), dot(o, o) - 1.0
        disc = b * b - a * c
        hit = disc > 0
        q = -(b + jnp.where(b >= 0, 1.0, -1.0) * safe_sqrt(disc))
        ta, tb = distance_div(q, a), distance_div(c, q)
        t = jnp.stack(
            [first_valid(hit, jnp.minimum(ta, tb)), first_valid(hit, jnp.maximum(ta, tb))]
        )
        n = o[None, :] + jnp.where(jnp.isfinite(t), t, 0.0)[:, None] * d[None, :]
        return t, n

    @staticmethod
    def uv(params: tuple, p):
        """Longitude and latitude about the z axis: u = 1/2 + atan2(y, x) / 2 pi, v = 1/2 +
        atan2(z, sqrt(x^2 + y^2)) / pi (v = 1 at the +z pole)."""
        return jnp.stack(
            [
                0.5 + safe_atan2(p[1], p[0]) / (2 * jnp.pi),
                0.5 + safe_atan2(p[2], safe_sqrt(p[0] ** 2 + p[1] ** 2)) / jnp.pi,
            ]
        )

    @staticmethod
    def margin(params: tuple, o, d):
        """1 - the squared distance of the line from the centre: |o|^2 - (o.d)^2 / |d|^2."""
        return 1.0 - dot(o, o) + safe_div(dot(o, d) ** 2, dot(d, d))
