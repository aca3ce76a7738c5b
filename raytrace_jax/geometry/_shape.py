"""What every analytic primitive shares: a material, an object-to-world transform, and a per-ray
kernel in object space that lists the ray's intersections with the surface.

A kernel takes the kind's per-object parameters and one ray (o, d) in object space (d not normalised,
so the object-space t is the world-space t) and returns `(t, n)`: shape (m,) distances along the ray
line, +inf where a candidate does not exist (negative t are kept: the interval inside a closed shape
is [min t, max t]), and (m, 3) object-space normals pointing out of the shape.
"""

import jax.numpy as jnp

from .._materials import Material
from .._validate import float_array
from ._transform import check_transform

INF = float("inf")


def init_shape(shape, material: Material | None, transform) -> None:
    """Set and check the fields every primitive has (called from each primitive's `__init__`)."""
    shape.material = Material() if material is None else material
    shape.transform = (
        jnp.eye(4, dtype=jnp.result_type(float)) if transform is None else (float_array(transform))
    )
    check_transform(type(shape).__name__, shape.transform)


def first_valid(valid: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
    """`t` where `valid`, else +inf."""
    return jnp.where(valid, t, INF)
