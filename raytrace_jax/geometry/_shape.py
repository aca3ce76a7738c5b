"""What every primitive shares (`AbstractShape`): a material, an object-to-world transform, and a
per-ray kernel in object space that lists the ray's intersections with the surface.

A kernel takes the kind's per-object parameters and one ray (o, d) in object space (d not normalised,
so the object-space t is the world-space t) and returns `(t, n)`: shape (m,) distances along the ray
line, +inf where a candidate does not exist (negative t are kept: the interval inside a closed shape
is [min t, max t]), and (m, 3) object-space normals pointing out of the shape.
"""

import abc
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import Array, Matrix4
from .._materials import Material
from .._stacking import stack
from .._validate import float_array
from ._transform import check_transform

INF = float("inf")


class AbstractShape(eqx.Module):
    """The interface of a primitive kind (each kind is a final subclass; equinox's abstract/final
    pattern). The tracer stacks the `params()` of a kind's objects into one group and vmaps the
    kind's `candidates` kernel over rays and objects; a new analytic kind is one file that
    implements these, listed in `geometry.ANALYTIC_KINDS`."""

    material: eqx.AbstractVar[Material]
    transform: eqx.AbstractVar[Matrix4]
    # `open_surface(params) -> bool`: whether an object encloses no volume (shadow rays that
    # start inside it, in the UT 2026 convention); None for kinds that are always closed
    open_surface: ClassVar[Callable | None] = None
    # The edge functions of edge-aware gradients (`_edges.py`); None where a kind has none (its
    # outlines then get no boundary term):
    # `margin(params, o, d) -> ()`: smooth in the object-space ray line, > 0 where the line meets
    #   the shape, 0 on its outline;
    # `face(n) -> int`: the face an object-space normal belongs to (colour edges within a shape);
    # `face_edge(params, o, d, fa, fb) -> ()`: 0 where the line meets faces fa and fb at once.
    margin: ClassVar[Callable | None] = None
    # `uv(params, p) -> (2,)`: texture coordinates of the object-space surface point p, for
    # mapped materials (`_textures.py`); None where a kind has none (a map on it is refused)
    uv: ClassVar[Callable | None] = None
    face: ClassVar[Callable | None] = None
    face_edge: ClassVar[Callable | None] = None

    @abc.abstractmethod
    def params(self) -> tuple:
        """The per-object arrays the kernel takes (stacked over a kind's objects)."""

    @staticmethod
    @abc.abstractmethod
    def candidates(params: tuple, o, d) -> tuple[Array, Array]:
        """The kernel: see the module docstring for its contract."""

    def reach(self) -> Array | float:
        """The radius of a ball about the object-space origin that holds the shape."""
        return 1.0

    @classmethod
    def extents(cls, objects: list) -> Array:
        """Bounds (k,) on the absolute world coordinates of k objects of this kind (they scale
        RAY_EPSILON): |translation|_max + |linear part|_F reach. Stacked, so a scene of many
        objects adds a few operations, not a few per object."""
        m, reach = stacked_placement(objects)
        linear = jnp.sqrt(jnp.sum(m[:, :3, :3] ** 2, axis=(1, 2)))
        return jnp.max(jnp.abs(m[:, :3, 3]), axis=1) + linear * reach


def ball_bounds(transforms: Array, reach: Array) -> tuple[Array, Array]:
    """World boxes (lo, hi), each (k, 3), of balls of radius `reach` (k,) about the object-space
    origin mapped by `transforms` (k, 4, 4): the box of a ball of radius r mapped by M has half
    extent r |M_i| along axis i, |M_i| the norm of row i of M's linear part."""
    half = reach[:, None] * jnp.sqrt(jnp.sum(transforms[:, :3, :3] ** 2, axis=2))
    return transforms[:, :3, 3] - half, transforms[:, :3, 3] + half


def stacked_placement(objects: list) -> tuple[Array, Array]:
    """The transforms (k, 4, 4) and reaches (k,) of objects of one kind."""
    m = stack([o.transform for o in objects])
    return m, stack([o.reach() for o in objects]).astype(m.dtype)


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
