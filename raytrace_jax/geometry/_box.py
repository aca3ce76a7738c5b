"""The axis-aligned cube [-0.5, 0.5]^3 (the SBT format's), placed by its transform."""

import jax.numpy as jnp

from .._custom_types import ArrayLike, Matrix4
from .._materials import Material
from .._math import distance_div
from .._validate import check_bound, concrete, float_array
from ._shape import AbstractShape, first_valid, init_shape, slab
from ._transform import scale, translate


class Box(AbstractShape):
    """A box: the unit cube mapped by `transform`, or given by `center` and `size` (3 edge lengths)."""

    material: Material
    transform: Matrix4

    def __init__(
        self,
        material: Material | None = None,
        transform: ArrayLike | None = None,
        *,
        center: ArrayLike | None = None,
        size: ArrayLike | None = None,
    ):
        if center is not None or size is not None:
            if transform is not None:
                raise ValueError("Box: give either transform or center/size, not both")
            s = float_array(1.0 if size is None else size, (3,))
            if concrete(s) is not None:
                check_bound("Box", "size", s)
            c = float_array((0.0, 0.0, 0.0) if center is None else center, (3,))
            transform = translate(c[0], c[1], c[2]) @ scale(s[0], s[1], s[2])
        init_shape(self, material, transform)

    def params(self) -> tuple:
        return ()

    @staticmethod
    def candidates(params: tuple, o, d):
        """Slab test (Kay and Kajiya): entry = max of the per-axis near planes, exit = min of the far
        planes; points on edges count as hits. A ray parallel to a slab is inside it or misses."""
        lo, hi = zip(*(slab(o[i], d[i], -0.5, 0.5) for i in range(3)))
        t_in = jnp.maximum(jnp.maximum(lo[0], lo[1]), lo[2])
        t_out = jnp.minimum(jnp.minimum(hi[0], hi[1]), hi[2])
        hit = (t_in <= t_out) & jnp.isfinite(t_in) & jnp.isfinite(t_out)
        sign = jnp.where(d >= 0, 1.0, -1.0)
        # the face entered is the slab whose near plane is the last crossed (first one on ties)
        in_x = lo[0] == t_in
        in_y = ~in_x & (lo[1] == t_in)
        out_x = hi[0] == t_out
        out_y = ~out_x & (hi[1] == t_out)
        axis_in = jnp.stack([in_x, in_y, ~in_x & ~in_y])
        axis_out = jnp.stack([out_x, out_y, ~out_x & ~out_y])
        n_in = -sign * axis_in
        n_out = sign * axis_out
        t = jnp.stack([first_valid(hit, t_in), first_valid(hit, t_out)])
        return t, jnp.stack([n_in, n_out])

    @staticmethod
    def uv(params: tuple, p):
        """The SBT skeletons' face charts: on the face of axis a (|p_a| = 0.5), with the other
        axes i < j, (0.5 + p_i, 0.5 + p_j) on the + face and (0.5 - p_i, 0.5 + p_j) on the - face."""
        a = jnp.argmax(jnp.abs(p))
        i = jnp.where(a == 0, 1, 0)
        j = jnp.where(a == 2, 1, 2)
        sign = jnp.where(p[a] >= 0, 1.0, -1.0)
        return jnp.stack([0.5 + sign * p[i], 0.5 + p[j]])

    @staticmethod
    def margin(params: tuple, o, d):
        """The length of the line's interval inside the cube: min of the far planes' t - max of
        the near planes' (Kay and Kajiya, the slabs of `candidates`); -1 where that is not
        finite (a line parallel to a slab it lies outside)."""
        near, far = zip(*(slab(o[i], d[i], -0.5, 0.5) for i in range(3)))
        length = jnp.min(jnp.stack(far)) - jnp.max(jnp.stack(near))
        return jnp.where(jnp.isfinite(length), length, -1.0)

    @staticmethod
    def face(n, d):
        """Faces 0-2: the -x, -y, -z sides; 3-5: +x, +y, +z (from either side)."""
        axis = jnp.argmax(jnp.abs(n))
        return (axis + 3 * (n[axis] > 0)).astype(jnp.int32)

    @staticmethod
    def face_edge(params: tuple, o, d, fa, fb):
        """t of the line on face fa's plane - t on fb's: 0 on the edge the two faces share."""

        def plane_t(f):
            axis = f % 3
            side = jnp.where(f >= 3, 0.5, -0.5)
            return distance_div(side - jnp.take(o, axis), jnp.take(d, axis), 0.0)

        return plane_t(fa) - plane_t(fb)
