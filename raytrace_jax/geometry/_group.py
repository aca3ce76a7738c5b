"""Groups: the primitives of one kind as one structure of arrays, the unit over which the tracer
vmaps a kind's kernel (rays x items). Each kind gathers its objects into a group
(`AbstractShape.gather`): analytic objects into an `ObjectGroup` (kernel parameters in object space
beside each object's world-to-object transform), meshes into a `TriangleGroup` (`_mesh.py`: every
triangle of every mesh, in world space). The tracer reads a group only through the methods of
`AbstractGroup`, whichever kind it holds.
"""

import abc
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array, Float, Int
from .._math import safe_normalize, transform_normal, transform_point, transform_vector
from .._stacking import stack, stack_trees
from ._bvh import BVH, BVH_MIN_OBJECTS, box_layout, refit

INF = float("inf")
# from this many analytic objects of a kind, the rays of a pencil (a camera's, a point light's
# shadow rays) test only those in their light buffer cell (`benchmarks/many_spheres.py`)
LIGHT_BUFFER_MIN_OBJECTS = 64


class AbstractGroup(eqx.Module):
    """All primitives of one kind (`shape`, the `AbstractShape` subclass): its stacked per-item
    kernel `params` (leading axis k), per-item `world_to_object` transforms (k, 4, 4) where
    items live in their own spaces (None where they are stored in world space), the scene index
    of each item's object `object_id` (k,) and the objects' scene indices `members`.
    Optionally a `bvh` over the items and their world boxes `bounds` (lo, hi), each (k, 3), for
    light buffers."""

    shape: type = eqx.field(static=True)
    params: tuple
    world_to_object: Float[Array, "k 4 4"] | None
    object_id: Int[Array, " k"]
    members: tuple[int, ...] = eqx.field(static=True)
    bvh: BVH | None = None
    bounds: tuple[Array, Array] | None = None

    # Whether items are pieces of their objects (a mesh's triangles) rather than whole ones: a
    # shadow ray that crosses such an object meets it once, at its nearest crossing, by default,
    # where it meets a closed solid at every crossing.
    piecewise: ClassVar[bool] = False

    @property
    def kind(self) -> str:
        """The kind's name (e.g. "Sphere"): its named scope, its light buffer's key."""
        return self.shape.__name__

    @property
    def candidates(self) -> Callable:
        """The kind's kernel, `AbstractShape.candidates`."""
        return self.shape.candidates

    @property
    def open_surface(self) -> Callable | None:
        """`AbstractShape.open_surface` of the kind: params -> bool, or None."""
        return self.shape.open_surface

    @property
    def size(self) -> int:
        return self.object_id.shape[0]

    @abc.abstractmethod
    def local_ray(self, w2o, o: Array, d: Array) -> tuple[Array, Array]:
        """One ray (3,), (3,) in the space of an item whose row of `world_to_object` is `w2o`."""

    def local(self, params, w2o, o: Array, d: Array) -> tuple[Array, Array]:
        """One item's candidates for one ray (3,), (3,): distances t (m,) and item-space
        normals n (m, 3) (`AbstractShape.candidates`)."""
        return self.candidates(params, *self.local_ray(w2o, o, d))

    def item_rays(self, item: Array, o: Array, d: Array) -> tuple[Array, Array]:
        """Rays (n, 3) in the spaces of their items (n,)."""
        w2o = jax.tree.map(lambda x: x[item], self.world_to_object)
        return jax.vmap(self.local_ray)(w2o, o, d)

    def local_hit(self, item: Array, o: Array, d: Array, tmin) -> tuple[Array, Array]:
        """t (n,) and the item-space normal (n, 3) (not normalised) of each ray on its item."""
        w2o = jax.tree.map(lambda x: x[item], self.world_to_object)
        t, n = jax.vmap(self.local)(self.item_params(item), w2o, o, d)
        t, j = nearest(t, tmin)
        return t, sum(jnp.where((j == c)[:, None], n[:, c], 0.0) for c in range(n.shape[1]))

    def item_params(self, item: Array) -> tuple:
        """The kernel `params` of items (n,), leading axis n."""
        return jax.tree.map(lambda x: x[item], self.params)

    def outline_params(self, item: Array) -> tuple:
        """What the kind's `margin` reads for items (n,), leading axis n: `item_params` (a
        mesh's triangles give their neighbourhoods: `TriangleGroup`)."""
        return self.item_params(item)

    def faces(self, item: Array, o: Array, d: Array, tmin) -> Array:
        """The face (n,) of its item each ray meets, where the image may jump within one object
        (`AbstractShape.face` of the item-space normal and direction); 0 for kinds without faces;
        < 0 for a mesh's flat triangles (facets, `TriangleGroup.faces`)."""
        if self.shape.face is None:
            return jnp.zeros(item.shape, jnp.int32)
        normal = self.local_hit(item, o, d, tmin)[1]
        return jax.vmap(self.shape.face)(normal, self.item_rays(item, o, d)[1])

    @abc.abstractmethod
    def hit(self, item: Array, o: Array, d: Array, tmin) -> tuple[Array, Array, Array | None]:
        """t (n,), the unit world normal (n, 3) and the `corner_weights` (n, 3) (or None) of
        each ray on its item."""

    def corner_weights(self, item: Array, o: Array, d: Array) -> Array | None:
        """The weights (n, 3) of the corners of each ray's item where its line crosses it, for
        kinds whose items blend per-corner values (a mesh's triangles); None for the others."""
        return None

    def bvh_items(self, per_item: Callable) -> tuple:
        """What a BVH traversal tests: the items' leaves (leading axis k) and
        `item_t(item, o, d) -> ()` of one item's leaves and one ray, from
        `per_item(params, w2o, object_id, o, d) -> ()`."""
        items = (self.params, self.world_to_object, self.object_id)
        return items, lambda item, o, d: per_item(*item, o, d)


class ObjectGroup(AbstractGroup):
    """Analytic objects of one kind, each in its own object space."""

    def local_ray(self, w2o, o, d):
        return transform_point(w2o, o), transform_vector(w2o, d)

    def world_normal(self, item, n):
        """Item-space normals (n, 3) of items (n,) in world space (not normalised)."""
        return transform_normal(self.world_to_object[item], n)

    def hit(self, item, o, d, tmin):
        t, n = self.local_hit(item, o, d, tmin)
        return t, safe_normalize(self.world_normal(item, n)), None

    @classmethod
    def of(cls, kind: type, members: list, accelerate: bool) -> "ObjectGroup":
        """The group of `members`, (scene index, object) pairs of one analytic `kind` (traced:
        differentiable). With `accelerate`, many objects come with their world boxes (for the
        light buffers of pencils of rays) and more with a BVH over them."""
        params = stack_trees([o.params() for _, o in members])
        transforms, reach = stacked_placement([o for _, o in members])
        many = accelerate and len(members) >= min(BVH_MIN_OBJECTS, LIGHT_BUFFER_MIN_OBJECTS)
        bounds = object_boxes(transforms, reach) if many else None
        return cls(
            shape=kind,
            params=params,
            world_to_object=jnp.linalg.inv(transforms),
            object_id=jnp.array([i for i, _ in members], jnp.int32),
            members=tuple(i for i, _ in members),
            bvh=object_bvh(*bounds) if many and len(members) >= BVH_MIN_OBJECTS else None,
            bounds=bounds if many and len(members) >= LIGHT_BUFFER_MIN_OBJECTS else None,
        )


def nearest(t: Array, tmin) -> tuple[Array, Array]:
    """Smallest candidate beyond tmin over the last (small) axis, inf if none, and its position.

    Unrolled over the candidates: on XLA:CPU a reduction over a tiny trailing axis does not fuse,
    elementwise minima do."""
    best = jnp.full(t.shape[:-1], INF, t.dtype)
    which = jnp.zeros(t.shape[:-1], jnp.int32)
    for j in range(t.shape[-1]):
        tj = t[..., j]
        better = (tj > tmin) & (tj < best)
        best = jnp.where(better, tj, best)
        which = jnp.where(better, j, which)
    return best, which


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


def object_boxes(transforms: Array, reach: Array) -> tuple[Array, Array]:
    """World boxes (lo, hi) (k, 3) of analytic objects placed by `transforms` (k, 4, 4): those of
    their bounding balls (radius `reach` (k,), `ball_bounds`), a few ulps wider, since the
    kernel's hits near an outline (in object space) must not fall outside a box rounded in world
    space. No gradient."""
    lo, hi = jax.lax.stop_gradient(ball_bounds(transforms, reach))
    pad = 8 * jnp.finfo(lo.dtype).eps * jnp.maximum(jnp.abs(lo), jnp.abs(hi))
    return lo - pad, hi + pad


def object_bvh(lo: Array, hi: Array) -> BVH:
    """A BVH over analytic objects of one kind around their `object_boxes` (lo, hi) (k, 3); the
    layout is the boxes' Morton order (`box_layout`), so it follows traced transforms."""
    return refit(box_layout(lo, hi), jnp.stack([lo, hi], axis=1))
