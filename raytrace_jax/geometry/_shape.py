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
from .._math import distance_div, parallel_tolerance
from .._validate import float_array
from ._group import AbstractGroup, ObjectGroup, stacked_placement
from ._transform import check_transform

INF = float("inf")


def kinds_of(objects) -> tuple[type, ...]:
    """The kinds (types) of `objects`, each once, in the order they first appear."""
    return tuple(dict.fromkeys(map(type, objects)))


class AbstractShape(eqx.Module):
    """The interface of a primitive kind: each kind is a final subclass (equinox's abstract/final
    pattern) with the fields `material` and `transform` (4x4, object to world).

    The tracer gathers a kind's objects into one group (`gather`: their `params()` stacked) and
    vmaps the kind's `candidates(params, o, d) -> (t, n)` over rays and objects: one object's
    parameters and one ray in object space (d not normalised) give the distances t (m,) of the
    ray's line to its m candidate intersections (+inf where one does not exist) and their
    object-space normals n (m, 3), pointing out of the shape. `reach()` bounds the shape's
    object-space radius (it scales the scene's ray offsets). A new kind implements these; the
    optional abilities below (outlines for edge-aware gradients, texture coordinates, open
    surfaces) default to none."""

    material: eqx.AbstractVar[Material]
    transform: eqx.AbstractVar[Matrix4]
    # `open_surface(params) -> bool`: whether an object encloses no volume (shadow rays that
    # start inside it, in the UT 2026 convention); None for kinds that are always closed
    open_surface: ClassVar[Callable | None] = None
    # The edge functions of edge-aware gradients (`_edges.py`); None where a kind has none (its
    # outlines then get no boundary term):
    # `margin(params, o, d) -> ()`: smooth in the object-space ray line, > 0 where the line meets
    #   the shape, 0 on its outline (params: `AbstractGroup.outline_params`, the kernel's);
    # `face(n, d) -> int >= 0`: the face a ray of object-space direction d meets where the
    #   kernel's outward normal (not normalised) is n (colour edges within a shape; the two sides
    #   of an open surface differ);
    # `face_edge(params, o, d, fa, fb) -> ()`: 0 where the line meets faces fa and fb at once.
    margin: ClassVar[Callable | None] = None
    # `uv(params, p) -> (2,)`: texture coordinates of the object-space surface point p, for
    # mapped materials (`_textures.py`); None where a kind has none (a map on it is refused)
    uv: ClassVar[Callable | None] = None
    face: ClassVar[Callable | None] = None
    face_edge: ClassVar[Callable | None] = None
    # Whether a hit blends values given at the corners of its item (a mesh's per-vertex
    # materials and uv): then `corner_materials()` and `corner_uv()` give them per item.
    blends_corners: ClassVar[bool] = False

    @abc.abstractmethod
    def params(self) -> tuple:
        """The per-object arrays the kernel takes (stacked over a kind's objects)."""

    @staticmethod
    @abc.abstractmethod
    def candidates(params: tuple, o, d) -> tuple[Array, Array]:
        """The kernel: see the module docstring for its contract."""

    def materials(self) -> tuple[Material, ...]:
        """Every material a render may read of this object: its `material`, and the materials
        that a kind which `blends_corners` gives its corners, if any."""
        return (self.material,)

    def corner_materials(self) -> Material:
        """The material at each corner of each item, fields with leading axes (items, 3), for
        kinds that `blends_corners`."""
        raise NotImplementedError(f"a {type(self).__name__} blends no corners")

    def corner_uv(self) -> Array:
        """The uv (items, 3, 2) at each corner of each item, for kinds that `blends_corners`."""
        raise NotImplementedError(f"a {type(self).__name__} blends no corners")

    def reach(self) -> Array | float:
        """The radius of a ball about the object-space origin that holds the shape."""
        return 1.0

    @classmethod
    def gather(cls, members: list, accelerate: bool) -> AbstractGroup:
        """The group of `members`, (scene index, object) pairs of this kind, in that order."""
        return ObjectGroup.of(cls, members, accelerate)

    @classmethod
    def extents(cls, objects: list) -> Array:
        """Bounds (k,) on the absolute world coordinates of k objects of this kind (they scale
        RAY_EPSILON): |translation|_max + |linear part|_F reach. Stacked, so a scene of many
        objects adds a few operations, not a few per object."""
        m, reach = stacked_placement(objects)
        linear = jnp.sqrt(jnp.sum(m[:, :3, :3] ** 2, axis=(1, 2)))
        return jnp.max(jnp.abs(m[:, :3, 3]), axis=1) + linear * reach


def init_shape(shape, material: Material | None, transform) -> None:
    """Set and check the fields every primitive has (called from each primitive's `__init__`)."""
    shape.material = Material() if material is None else material
    shape.transform = (
        jnp.eye(4, dtype=jnp.result_type(float)) if transform is None else (float_array(transform))
    )
    check_transform(type(shape).__name__, shape.transform)


def slab(o: Array, d: Array, lo, hi) -> tuple[Array, Array]:
    """The line x = o + t d's interval [near, far] in the slab lo <= x <= hi, along one axis
    (Kay and Kajiya): the whole line for one parallel to it (`parallel_tolerance`) within it,
    empty (inf, -inf) for one outside it."""
    parallel = jnp.abs(d) <= parallel_tolerance(d.dtype)
    inside = (o >= lo) & (o <= hi)
    t_lo, t_hi = distance_div(lo - o, d), distance_div(hi - o, d)
    near = jnp.where(parallel, jnp.where(inside, -INF, INF), jnp.minimum(t_lo, t_hi))
    far = jnp.where(parallel, jnp.where(inside, INF, -INF), jnp.maximum(t_lo, t_hi))
    return near, far


def first_valid(valid: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
    """`t` where `valid`, else +inf."""
    return jnp.where(valid, t, INF)
