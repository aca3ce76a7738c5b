"""Triangle meshes. Intersection is watertight (`barycentric_hit`), in world space, per triangle;
a scene's meshes gather the triangles of every mesh into one `TriangleGroup`, with a BVH over
them."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, ArrayLike, Float, Int, Matrix4
from .._materials import Material
from .._math import cross, dot, safe_div, safe_normalize, transform_normal, transform_point
from .._validate import check_finite, float_array
from ._bvh import BVH, BVH_MIN_TRIANGLES, BVHLayout, build_layout, combine_layouts, refit
from ._group import AbstractGroup
from ._shape import INF, AbstractShape, init_shape


class TriangleMesh(AbstractShape):
    """A triangle mesh: `vertices` (V, 3), `faces` (F, 3) vertex indices, optional per-vertex
    `normals` (V, 3) for smooth shading; placed by `transform`.

    `uv`, optional, (V, 2): texture coordinates of the vertices, blended at hits (for mapped
    materials; a mesh without them reads its map at uv (0, 0)).

    `vertex_materials`, optional, is a `Material` whose fields carry a leading axis V (one per
    vertex, `Material.stack`): a hit takes the barycentric blend of its triangle's corners
    (the SBT `materials` list); `material` then stands for the mesh as a whole.

    `bvh_layout`, the topology of a BVH over the faces, is built here from the concrete vertices
    and kept when the vertices or the transform change later (fitting, `eqx.tree_at`, jit): each
    render refits its boxes to the triangles as they are then. None when the mesh is built from
    traced vertices (then every triangle is tested).

    `neighbourhoods` (F, 13), also built here from the faces: each face, the faces across its
    edges and the faces across theirs (`neighbourhoods`); the outline of the mesh that
    edge-aware gradients follow near a face is that of its neighbourhood (`margin`)."""

    material: Material
    transform: Matrix4
    vertices: Float[ArrayLike, "V 3"]
    faces: Int[ArrayLike, "F 3"]
    normals: Float[ArrayLike, "V 3"] | None
    vertex_materials: Material | None
    bvh_layout: BVHLayout | None
    uv: Float[ArrayLike, "V 2"] | None
    neighbourhoods: Int[ArrayLike, "F 13"]

    def __init__(
        self,
        vertices: ArrayLike,
        faces: ArrayLike,
        normals: ArrayLike | None = None,
        material: Material | None = None,
        transform: ArrayLike | None = None,
        vertex_materials: Material | None = None,
        uv: ArrayLike | None = None,
    ):
        init_shape(self, material, transform)
        self.uv = None if uv is None else float_array(uv)
        self.vertex_materials = vertex_materials
        self.vertices = float_array(vertices)
        self.faces = jnp.asarray(faces, dtype=jnp.int32)
        self.normals = None if normals is None else float_array(normals)
        v = self.vertices
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
            raise ValueError(f"TriangleMesh.vertices must have shape (V, 3), V > 0, got {v.shape}")
        check_finite("TriangleMesh", "vertices", v)
        f = np.asarray(self.faces)
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
            raise ValueError(f"TriangleMesh.faces must have shape (F, 3), F > 0, got {f.shape}")
        if f.min() < 0 or f.max() >= v.shape[0]:
            bad = int(np.argmax((f < 0).any(1) | (f >= v.shape[0]).any(1)))
            raise ValueError(
                f"TriangleMesh.faces[{bad}] = {f[bad].tolist()} is out of range for "
                f"{v.shape[0]} vertices"
            )
        if self.normals is not None:
            if self.normals.shape != v.shape:
                raise ValueError(
                    f"TriangleMesh.normals must have shape {v.shape}, got {self.normals.shape}"
                )
            check_finite("TriangleMesh", "normals", self.normals)
        if self.uv is not None:
            if self.uv.shape != (v.shape[0], 2):
                raise ValueError(
                    f"TriangleMesh.uv must have shape ({v.shape[0]}, 2), got {self.uv.shape}"
                )
            check_finite("TriangleMesh", "uv", self.uv)
        if vertex_materials is not None:
            for name, x in zip(Material.__dataclass_fields__, jax.tree.leaves(vertex_materials)):
                if jnp.shape(x)[:1] != (v.shape[0],):
                    raise ValueError(
                        f"TriangleMesh.vertex_materials.{name} must have {v.shape[0]} rows (one "
                        f"per vertex), got shape {jnp.shape(x)}"
                    )
        traced = isinstance(self.vertices, jax.core.Tracer)
        self.bvh_layout = None if traced else build_layout(np.asarray(v)[f])
        same = np.arange(v.shape[0])
        if not traced:
            same = np.unique(np.asarray(v), axis=0, return_inverse=True)[1]
        # faces meet where their corners do: vertices repeated per face (an STL) are one
        self.neighbourhoods = jnp.asarray(neighbourhoods(np.reshape(same, -1)[f]), jnp.int32)
        if traced and f.shape[0] >= BVH_MIN_TRIANGLES:
            warnings.warn(
                f"TriangleMesh of {f.shape[0]} triangles built from traced vertices: no BVH can "
                "be built, so every ray tests every triangle. Build the mesh outside jit and set "
                "traced vertices with eqx.tree_at: its BVH is then refitted to them.",
                stacklevel=2,
            )

    blends_corners = True

    def params(self) -> tuple:
        """The world-space triangles: corners and corner normals (`triangles`)."""
        return self.triangles()

    @classmethod
    def gather(cls, members: list, accelerate: bool) -> "TriangleGroup":
        """The `TriangleGroup` of the meshes `members`, (scene index, mesh) pairs."""
        return TriangleGroup.of(cls, members, accelerate)

    def triangles(self):
        """World-space corners (F, 3, 3) and corner normals (F, 3, 3) (geometric if none given)."""
        v = transform_point(self.transform, self.vertices)[self.faces]
        if self.normals is None:
            n = cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
            n = jnp.broadcast_to(n[:, None, :], v.shape)
        else:
            inv = jnp.linalg.inv(self.transform)
            n = safe_normalize(transform_normal(inv, self.normals))[self.faces]
        return v, n

    @classmethod
    def extents(cls, objects: list) -> Array:
        """Bounds (k,) on the absolute world coordinates of the meshes' triangles."""
        return jnp.stack([jnp.max(jnp.abs(o.triangles()[0])) for o in objects])

    def materials(self) -> tuple[Material, ...]:
        """The mesh's `material`, and its `vertex_materials` where it has them."""
        if self.vertex_materials is None:
            return (self.material,)
        return (self.material, self.vertex_materials)

    def corner_materials(self) -> Material:
        """The material at each corner of each triangle: fields with leading axes (F, 3)."""
        if self.vertex_materials is None:
            f = self.faces.shape[0]
            return jax.tree.map(lambda x: jnp.broadcast_to(x, (f, 3, *x.shape)), self.material)
        return jax.tree.map(lambda x: x[self.faces], self.vertex_materials)

    def corner_uv(self) -> Array:
        """The uv (F, 3, 2) at each corner of each triangle (0 for a mesh without uv)."""
        uv = jnp.zeros((self.vertices.shape[0], 2)) if self.uv is None else self.uv
        return uv[self.faces]

    @staticmethod
    def candidates(params: tuple, o, d):
        """One triangle's hit distance (1,) (inf on a miss) and interpolated normal (1, 3)."""
        v, n = params
        t, b = barycentric_hit(v, o, d)
        return t[None], blend_corners(b, n)[None]

    # the edge functions of `AbstractShape`: the mesh's outline near a triangle, and the edges
    # of a triangle between its neighbours (a flat mesh's facets are its triangles)
    @staticmethod
    def margin(params: tuple, o, d):
        """The mesh's outline near a triangle: the largest over its neighbourhood (corners (13,
        3, 3), `TriangleGroup.outline_params`) of the smallest barycentric coordinate of the
        line's crossing of a triangle's plane ahead of the ray. It is > 0 where the ray meets one
        of them and 0 on the outline of their union, whichever of them a ray at a lattice point
        met: near a silhouette seen edge on, the triangles are thinner than the lattice's
        spacing."""

        def inside(v):  # a triangle the line crosses behind the ray's origin counts for none
            t, b = line_crossing(v, o, d)
            return jnp.where(t > 0, jnp.min(b), -1.0)

        return jnp.max(jax.vmap(inside)(params[0]))

    @staticmethod
    def face_edge(params: tuple, o, d, fa, fb):
        """The triangle's own outline (corners and corner normals, `params`): the smallest
        barycentric coordinate of the line's crossing, 0 on the edge it shares with the next
        facet (fa and fb, the facets' faces, tell nothing more)."""
        return jnp.min(barycentric_hit(params[0], o, d)[1])


class TriangleGroup(AbstractGroup):
    """Every triangle of a scene's meshes, stacked mesh after mesh in world space: `params` are
    the corners (T, 3, 3) and the corner normals (T, 3, 3); no transforms."""

    piecewise = True
    # each triangle's neighbourhood (k, 13) in the group (`TriangleMesh.neighbourhoods`)
    neighbourhoods: Int[Array, "k 13"] | None = None

    def local_ray(self, w2o, o, d):
        return o, d

    def outline_params(self, item):
        """The corners (n, 13, 3, 3) of each item's neighbourhood: the mesh's outline near it."""
        return (self.params[0][self.neighbourhoods[item]],)

    def hit(self, item, o, d, tmin):
        v, corner_normals = self.params
        t, bary = jax.vmap(barycentric_hit)(v[item], o, d)
        normal = safe_normalize(blend_corners(bary, corner_normals[item]))
        return jnp.where(t > tmin, t, INF), normal, bary

    def corner_weights(self, item, o, d):
        return jax.vmap(barycentric_hit)(self.params[0][item], o, d)[1]

    def faces(self, item, o, d, tmin):
        """A flat triangle's own number, -1 - item (a facet: < 0): its corners' normals are equal
        (a mesh without `normals`, or with a normal per face), so the shading jumps across its
        edges. 0 on smooth triangles, whose blended normals are continuous across them."""
        n = self.params[1][item]
        flat = jnp.all((n[:, 0] == n[:, 1]) & (n[:, 1] == n[:, 2]), axis=-1)
        return jnp.where(flat, -1 - item, 0).astype(jnp.int32)

    def bvh_items(self, per_item):
        items = (self.params[0], self.object_id)  # the kernel reads only the corners
        return items, lambda item, o, d: per_item((item[0], item[0]), None, item[1], o, d)

    @classmethod
    def of(cls, kind: type, members: list, accelerate: bool) -> "TriangleGroup":
        """The triangles of `members`, (scene index, mesh) pairs (traced: differentiable); with
        `accelerate`, a BVH over them (`mesh_bvh`)."""
        tris = [o.params() for _, o in members]
        v = jnp.concatenate([t[0] for t in tris])
        ids = [jnp.full(t[0].shape[0], i, jnp.int32) for (i, _), t in zip(members, tris)]
        starts = np.cumsum([0] + [t[0].shape[0] for t in tris])
        for _, o in members:
            if o.neighbourhoods.shape[0] != o.faces.shape[0]:
                raise ValueError(
                    f"TriangleMesh.neighbourhoods has {o.neighbourhoods.shape[0]} rows for "
                    f"{o.faces.shape[0]} faces: faces set after the mesh was built (build a new "
                    "TriangleMesh for new faces)"
                )
        return cls(
            shape=kind,
            params=(v, jnp.concatenate([t[1] for t in tris])),
            world_to_object=None,
            object_id=jnp.concatenate(ids),
            members=tuple(i for i, _ in members),
            bvh=mesh_bvh([o for _, o in members], v) if accelerate else None,
            neighbourhoods=jnp.concatenate(
                [o.neighbourhoods + int(start) for (_, o), start in zip(members, starts)]
            ),
        )


def neighbourhoods(faces: np.ndarray) -> np.ndarray:
    """Each face of `faces` (F, 3), the faces across its edges (up to 3) and the faces across
    theirs: (F, 13) face indices, the face itself in the places of neighbours it lacks (an edge
    of one face, or of three or more, has no face across it)."""
    f = faces.shape[0]
    adjacent = _face_pairs(faces)
    pairs = np.concatenate([adjacent, adjacent[:, ::-1]]).reshape(-1, 2)
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    rank = np.arange(len(pairs)) - np.searchsorted(pairs[:, 0], pairs[:, 0])
    pairs, rank = pairs[rank < 3], rank[rank < 3]
    across = np.repeat(np.arange(f)[:, None], 3, axis=1)
    across[pairs[:, 0], rank] = pairs[:, 1]
    return np.concatenate([np.arange(f)[:, None], across, across[across].reshape(f, 9)], axis=1)


def _face_pairs(faces: np.ndarray) -> np.ndarray:
    """The pairs (m, 2) of distinct faces that share an edge no other face has: what
    `trimesh.graph.face_adjacency` gives, without importing trimesh (about 0.7 s) for every
    mesh built."""
    edges = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]], axis=-1).reshape(-1, 2).astype(np.int64)
    key = edges[:, 0] * (int(faces.max()) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    _, start, count = np.unique(key[order], return_index=True, return_counts=True)
    owner = order // 3
    pairs = np.stack([owner[start[count == 2]], owner[start[count == 2] + 1]], axis=1)
    return pairs[pairs[:, 0] != pairs[:, 1]]


def mesh_bvh(meshes: list, triangles: Array, min_triangles: int = BVH_MIN_TRIANGLES) -> BVH | None:
    """A BVH over `triangles` (T, 3, 3), the world-space triangles of `meshes` stacked in order:
    their layouts, built when the meshes were, joined and refitted to the triangles as they are
    now (traceable: vertices and transforms may be traced). None below `min_triangles`
    triangles, or when a mesh was built from traced vertices and so has no layout."""
    if triangles.shape[0] < min_triangles or any(m.bvh_layout is None for m in meshes):
        return None
    return refit(combine_layouts([m.bvh_layout for m in meshes]), triangles)


def blend_corners(b, x):
    """The barycentric blend sum_c b_c x_c of corner values: weights b (..., 3), values x
    (..., 3, *rest) with the corner axis where b has it."""
    axis = b.ndim - 1
    w = b.reshape(b.shape + (1,) * (x.ndim - b.ndim))
    return sum(jnp.take(w, c, axis=axis) * jnp.take(x, c, axis=axis) for c in range(3))


def barycentric_hit(v, o, d):
    """A ray's hit on the triangle of corners v (3, 3), watertight (Woop, Benthin and Wald 2013;
    pbrt-v4, section 6.5.3): t (inf on a miss) and the barycentric weights (3,) of the corners.
    A line through an edge or a corner of a closed mesh crosses at least one of the faces that
    meet there; a degenerate triangle never hits.

    In the ray's frame (the origin at o, the axes permuted so that z is d's largest component,
    sheared along z so that d is +z, and scaled by d_z) a corner is a point (x_i, y_i), a_z,i
    its height, and the line is the z axis. The edge functions e_i = x_j y_k - y_j x_k ((i, j,
    k) cyclic) are the weights times their sum, det, and t = sum_i e_i a_z,i / (d_z det). The
    line crosses the triangle where the e_i share a sign. A corner's (x, y) depends on it and
    the ray only, so faces that share an edge compute the same two products for it, and each
    face's sign is a comparison of them: rounding is monotonic, so no rounding reverses a
    comparison (it can make one a tie, which counts for both faces), and no fused multiply-add
    enters a comparison."""
    ad = jnp.abs(d)
    kz = jnp.where((ad[..., 0] >= ad[..., 1]) & (ad[..., 0] >= ad[..., 2]), 0, 1)
    kz = jnp.where((kz == 1) & (ad[..., 2] > ad[..., 1]), 2, kz)  # the largest |d| component
    kx, ky = (kz + 1) % 3, (kz + 2) % 3

    def axis(x, k):  # x[..., k] written out (no gather, and no reduction: both end a fusion)
        return jnp.where(k == 0, x[..., 0], jnp.where(k == 1, x[..., 1], x[..., 2]))

    dx, dy, dz = axis(d, kx), axis(d, ky), axis(d, kz)
    x, y, z = [], [], []
    for corner in range(3):
        a = v[corner] - o  # the corner from the origin
        z.append(axis(a, kz))
        x.append(dz * axis(a, kx) - dx * z[-1])  # d_z times the sheared x: no division
        y.append(dz * axis(a, ky) - dy * z[-1])
    left = [x[j] * y[k] for j, k in ((1, 2), (2, 0), (0, 1))]
    right = [y[j] * x[k] for j, k in ((1, 2), (2, 0), (0, 1))]
    every = lambda b: b[0] & b[1] & b[2]
    none_negative = every([l >= r for l, r in zip(left, right)])
    none_positive = every([l <= r for l, r in zip(left, right)])
    crosses = none_negative != none_positive  # both: every e_i is 0, the line in the plane
    e = [l - r for l, r in zip(left, right)]
    det = e[0] + e[1] + e[2]
    # a crossing has det != 0 (its e_i share a sign, one is not 0); a miss divides by 1, so a
    # tiny det there gives no overflowing gradient
    t = safe_div(e[0] * z[0] + e[1] * z[1] + e[2] * z[2], dz * det, INF, ok=crosses)
    return t, jnp.stack([safe_div(w, det) for w in e])


def line_crossing(v, o, d):
    """Where the line o + t d crosses the plane of corners v (3, 3): t and the barycentric
    weights (3,), inside or not, by Cramer's rule (0 for a line parallel to the plane)."""
    u_det, w_det, t_det, det = _cramer(v, o, d)
    u, w = safe_div(u_det, det), safe_div(w_det, det)
    return safe_div(t_det, det), jnp.stack([1 - u - w, u, w])


def _cramer(v, o, d):
    """Cramer's rule for o + t d = v0 + u e1 + w e2: u, w and t times det, and det."""
    e1, e2 = v[1] - v[0], v[2] - v[0]
    p = cross(d, e2)
    s = o - v[0]
    q = cross(s, e1)
    return dot(s, p), dot(d, q), dot(e2, q), dot(e1, p)
