"""Cylinders and truncated cones about the z axis, z in [0, height] (the SBT format's).

Both share one kernel: the surface x^2 + y^2 = r(z)^2 with r(z) = r0 + (r1 - r0) z / h, plus the
optional caps z = 0 (radius r0) and z = h (radius r1). The cylinder is r0 = r1 = 1, h = 1.
Without caps the side is an open surface, not a solid: `open_surface` tells the shadow code.
"""

from typing import Literal

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import ArrayLike, Matrix4, Scalar
from .._materials import Material
from .._math import safe_atan2, safe_div, safe_sqrt
from .._validate import check_bound, concrete, float_array
from ._shape import INF, AbstractShape, first_valid, init_shape


def _frustum_uv(p, height):
    """u = 1/2 + atan2(y, x) / 2 pi around the axis, v = z / height along it (the caps take the
    u of their angle and v = 0 or 1)."""
    return jnp.stack([0.5 + safe_atan2(p[1], p[0]) / (2 * jnp.pi), p[2] / height])


def _side_roots(o, d, height, r0, r1):
    """The side x^2 + y^2 = r(z)^2 against the line: k = dr/dz, the discriminant of
    A t^2 + 2 B t + C = 0 and its roots (2,) in the cancellation-free form (t = q / A, C / q,
    which also gives the single root -C / 2B when A = 0; inf where one does not exist)."""
    k = (r1 - r0) / height
    r_o = r0 + k * o[2]
    a = d[0] ** 2 + d[1] ** 2 - (k * d[2]) ** 2
    b = o[0] * d[0] + o[1] * d[1] - k * r_o * d[2]
    c = o[0] ** 2 + o[1] ** 2 - r_o**2
    disc = b * b - a * c
    q = -(b + jnp.where(b >= 0, 1.0, -1.0) * safe_sqrt(disc))
    return k, disc, jnp.stack([safe_div(q, a, INF), safe_div(c, q, INF)])


def _cap_plane(o, d, z):
    """Where the line meets the plane z (t, inf if parallel to it), and x, y there."""
    t = safe_div(z - o[2], d[2], INF)
    finite = jnp.where(jnp.isfinite(t), t, 0.0)
    return t, o[0] + finite * d[0], o[1] + finite * d[1]


def _rim(o, d, z, r):
    """r^2 - x^2 - y^2 where the line meets the plane z: > 0 inside the disc of radius r, 0 on
    its rim; -inf for a line parallel to the plane."""
    t, x, y = _cap_plane(o, d, z)
    return jnp.where(jnp.isfinite(t), r * r - x * x - y * y, -INF)


def _frustum_candidates(o, d, height, r0, r1, capped, normal_z=1.0):
    """Side roots of A t^2 + 2 B t + C = 0 in the cancellation-free form (t = q / A, C / q, which
    also gives the single root -C / 2B when A = 0), then the two cap discs. The side normal is the
    gradient (x, y, -k r(z)), its z term scaled by `normal_z`."""
    k, disc, side_t = _side_roots(o, d, height, r0, r1)
    side_hit = disc > 0
    side_z = o[2] + jnp.where(jnp.isfinite(side_t), side_t, 0.0) * d[2]
    side_ok = side_hit & jnp.isfinite(side_t) & (side_z >= 0) & (side_z <= height)
    side_t = first_valid(side_ok, side_t)
    side_p = o[None, :] + jnp.where(side_ok, side_t, 0.0)[:, None] * d[None, :]
    side_z_n = -normal_z * k * (r0 + k * side_p[:, 2])
    side_n = jnp.stack([side_p[:, 0], side_p[:, 1], side_z_n], axis=-1)

    cap_t, cap_n = [], []
    for z, r, sign in ((0.0, r0, -1.0), (height, r1, 1.0)):
        t, x, y = _cap_plane(o, d, z)
        ok = capped & jnp.isfinite(t) & (x * x + y * y <= r * r)
        cap_t.append(first_valid(ok, t))
        cap_n.append(jnp.stack([0.0 * x, 0.0 * x, sign + 0.0 * x]))
    t = jnp.concatenate([side_t, jnp.stack(cap_t)])
    return t, jnp.concatenate([side_n, jnp.stack(cap_n)])


def _frustum_margin(o, d, height, r0, r1, capped):
    """The edge function of `AbstractShape.margin` for the frustum: the line meets the side
    within z in [0, height] (discriminant > 0 and a root's z in range), or crosses a cap disc
    (r^2 - x^2 - y^2 > 0 on the cap's plane); the max of the pieces (a min within the side's).
    Only the side's roots ahead of o count: a ray that leaves the side (offset off it) has a
    root just behind its origin in z range, which would hide the rim it may leave through."""
    _, disc, roots = _side_roots(o, d, height, r0, r1)
    z = o[2] + jnp.where(jnp.isfinite(roots), roots, 0.0) * d[2]
    ahead = jnp.isfinite(roots) & (roots > 0)
    in_range = jnp.where(ahead, jnp.minimum(z, height - z), -INF)
    margin = jnp.minimum(disc, jnp.maximum(in_range[0], in_range[1]))
    for z, r in ((0.0, r0), (height, r1)):
        margin = jnp.where(capped, jnp.maximum(margin, _rim(o, d, z, r)), margin)
    return jnp.where(jnp.isfinite(margin), margin, -1.0)


SIDE, BOTTOM, TOP, INSIDE = range(4)  # the faces: INSIDE is the side met from within


def _frustum_face(n, d):
    """The side (met from without or from within: an open side seen over its rim) or a cap at
    z = 0 or z = height (normals (0, 0, -1) and (0, 0, 1))."""
    on_cap = (n[0] == 0) & (n[1] == 0) & (n[2] != 0)
    side = jnp.where(jnp.dot(n, d) > 0, INSIDE, SIDE)
    return jnp.where(on_cap, jnp.where(n[2] > 0, TOP, BOTTOM), side).astype(jnp.int32)


def _frustum_face_edge(o, d, height, r0, r1, fa, fb):
    """r^2 - x^2 - y^2 on the plane of a rim, 0 on it: the rim of the cap among faces fa, fb;
    between the side's two sides (an open side's rim), the rim nearer the line."""
    bottom, top = _rim(o, d, 0.0, r0), _rim(o, d, height, r1)
    nearer_top = jnp.abs(top) < jnp.abs(bottom)
    at_top = jnp.where(
        (fa == TOP) | (fb == TOP), True, nearer_top & (fa != BOTTOM) & (fb != BOTTOM)
    )
    return jnp.where(at_top, top, bottom)


def _uncapped(params: tuple):
    """Whether an object encloses no volume: no caps (`capped` is its last parameter)."""
    return ~params[-1]


class Cylinder(AbstractShape):
    """Radius 1 about the z axis, z in [0, 1], with or without the end caps; placed by `transform`."""

    material: Material
    transform: Matrix4
    capped: bool = eqx.field(static=True)

    def __init__(
        self,
        material: Material | None = None,
        transform: ArrayLike | None = None,
        capped: bool = True,
    ):
        init_shape(self, material, transform)
        self.capped = bool(capped)

    def params(self) -> tuple:
        return (jnp.asarray(self.capped),)

    open_surface = staticmethod(_uncapped)

    @staticmethod
    def candidates(params: tuple, o, d):
        (capped,) = params
        one = jnp.ones((), o.dtype)
        return _frustum_candidates(o, d, one, one, one, capped)

    @staticmethod
    def uv(params: tuple, p):
        return _frustum_uv(p, 1.0)

    @staticmethod
    def margin(params: tuple, o, d):
        (capped,) = params
        one = jnp.ones((), o.dtype)
        return _frustum_margin(o, d, one, one, one, capped)

    face = staticmethod(_frustum_face)

    @staticmethod
    def face_edge(params: tuple, o, d, fa, fb):
        one = jnp.ones((), o.dtype)
        return _frustum_face_edge(o, d, one, one, one, fa, fb)


class Cone(AbstractShape):
    """A truncated cone about the z axis: radius `bottom_radius` at z = 0, `top_radius` at
    z = `height`; placed by `transform`.

    `normal="sbt"` shades with the side normal of the SBT skeletons' cone, (x, y, -2 k r(z)) with
    k = (r1 - r0) / h: the gradient with its z term doubled (x and y are not), which the UT 2026
    reference images show; the default `"gradient"` is the true surface normal."""

    material: Material
    transform: Matrix4
    height: Scalar
    bottom_radius: Scalar
    top_radius: Scalar
    capped: bool = eqx.field(static=True)
    normal: str = eqx.field(static=True)

    def __init__(
        self,
        material: Material | None = None,
        transform: ArrayLike | None = None,
        height: ArrayLike = 1.0,
        bottom_radius: ArrayLike = 1.0,
        top_radius: ArrayLike = 0.0,
        capped: bool = True,
        normal: Literal["gradient", "sbt"] = "gradient",
    ):
        init_shape(self, material, transform)
        if normal not in ("gradient", "sbt"):
            raise ValueError(f"Cone.normal must be 'gradient' or 'sbt', got {normal!r}")
        self.normal = normal
        self.height = float_array(height)
        self.bottom_radius = float_array(bottom_radius)
        self.top_radius = float_array(top_radius)
        self.capped = bool(capped)
        for name in ("height", "bottom_radius", "top_radius"):
            check_bound("Cone", name, getattr(self, name))
        r0, r1 = concrete(self.bottom_radius), concrete(self.top_radius)
        if r0 is not None and r1 is not None and r0 == 0 and r1 == 0:
            raise ValueError("Cone: bottom_radius and top_radius cannot both be 0")

    def params(self) -> tuple:
        normal_z = jnp.asarray(2.0 if self.normal == "sbt" else 1.0, self.height.dtype)
        return (
            self.height,
            self.bottom_radius,
            self.top_radius,
            normal_z,
            jnp.asarray(self.capped),
        )

    @staticmethod
    def candidates(params: tuple, o, d):
        height, r0, r1, normal_z, capped = params
        return _frustum_candidates(o, d, height, r0, r1, capped, normal_z)

    @staticmethod
    def margin(params: tuple, o, d):
        height, r0, r1, _, capped = params
        return _frustum_margin(o, d, height, r0, r1, capped)

    face = staticmethod(_frustum_face)

    @staticmethod
    def uv(params: tuple, p):
        return _frustum_uv(p, params[0])

    @staticmethod
    def face_edge(params: tuple, o, d, fa, fb):
        height, r0, r1 = params[:3]
        return _frustum_face_edge(o, d, height, r0, r1, fa, fb)

    def reach(self):
        return jnp.maximum(self.height, jnp.maximum(self.bottom_radius, self.top_radius))

    open_surface = Cylinder.open_surface
