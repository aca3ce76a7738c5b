"""Cylinders and truncated cones about the z axis, z in [0, height] (the SBT format's).

Both share one kernel: the surface x^2 + y^2 = r(z)^2 with r(z) = r0 + (r1 - r0) z / h, plus the
optional caps z = 0 (radius r0) and z = h (radius r1). The cylinder is r0 = r1 = 1, h = 1.
A capped one is a solid, met where the line's interval in it begins and ends: the slab
0 <= z <= h met with the side's inside, decided by comparing distances as the box's slab test
does, so no ray passes between the side and a cap at a rim. Without caps the side is an open
surface, not a solid: `open_surface` tells the shadow code.
"""

from typing import Literal

import equinox as eqx
import jax.numpy as jnp

from .._custom_types import ArrayLike, Matrix4, Scalar
from .._materials import Material
from .._math import distance_div, parallel_tolerance, safe_atan2, safe_sqrt
from .._validate import check_bound, concrete, float_array
from ._shape import INF, AbstractShape, first_valid, init_shape, slab


def _frustum_uv(p, height):
    """u = 1/2 + atan2(y, x) / 2 pi around the axis, v = z / height along it (the caps take the
    u of their angle and v = 0 or 1)."""
    return jnp.stack([0.5 + safe_atan2(p[1], p[0]) / (2 * jnp.pi), p[2] / height])


def _side_roots(o, d, height, r0, r1):
    """The side x^2 + y^2 = r(z)^2 against the line, A t^2 + 2 B t + C = 0: k = dr/dz, the
    quadratic's (A, C, discriminant) and its roots (2,) in the cancellation-free form (t = q / A,
    C / q, which also gives the single root -C / 2B when A = 0). A root past `distance_div`'s
    divisor (A = 0, or q = 0) is inf with the sign of its quotient, A = 0 counting as
    positive."""
    k = (r1 - r0) / height
    r_o = r0 + k * o[2]
    a = d[0] ** 2 + d[1] ** 2 - (k * d[2]) ** 2
    b = o[0] * d[0] + o[1] * d[1] - k * r_o * d[2]
    c = o[0] ** 2 + o[1] ** 2 - r_o**2
    disc = b * b - a * c
    q = -(b + jnp.where(b >= 0, 1.0, -1.0) * safe_sqrt(disc))
    return k, (a, c, disc), jnp.stack([_signed_div(q, a), _signed_div(c, q)])


def _signed_div(num, den):
    """num / den, or inf with the quotient's sign where `distance_div` has none (0 positive)."""
    return distance_div(num, den, jnp.where((num < 0) != (den < 0), -INF, INF))


def _cap_plane(o, d, z):
    """Where the line meets the plane z (t, inf if parallel to it), and x, y there."""
    t = distance_div(z - o[2], d[2])
    finite = jnp.where(jnp.isfinite(t), t, 0.0)
    return t, o[0] + finite * d[0], o[1] + finite * d[1]


def _rim(o, d, z, r):
    """r^2 - x^2 - y^2 where the line meets the plane z: > 0 inside the disc of radius r, 0 on
    its rim; -inf for a line parallel to the plane."""
    t, x, y = _cap_plane(o, d, z)
    return jnp.where(jnp.isfinite(t), r * r - x * x - y * y, -INF)


def _inside_side(a, c, disc, roots):
    """Where the line is inside the side's surface, A t^2 + 2 B t + C <= 0, as two intervals
    [a0, a1], [b0, b1] (the second read only where the first misses the slab, or for its end;
    an empty one is (inf, -inf) or (inf, inf)): between the roots if A > 0; outside them
    if A < 0 (the line crosses both nappes of the double cone); with A = 0 a half-line, the
    roots being -C / 2B and -sign(B) inf. Without two roots: none if A > 0, the whole line if
    A < 0; for a line parallel to the side (|A| at or below `parallel_tolerance`, as along a
    cylinder's axis, where the discriminant may round to 0), the whole line if it starts
    within (C <= 0), else none."""
    two = disc > 0
    whole = (jnp.abs(a) <= parallel_tolerance(a.dtype)) & (c <= 0)
    lo = jnp.where(two, jnp.minimum(roots[0], roots[1]), jnp.where(whole, -INF, INF))
    hi = jnp.where(two, jnp.maximum(roots[0], roots[1]), jnp.where(whole, INF, -INF))
    gap = a < 0
    return (
        jnp.where(gap, -INF, lo),
        jnp.where(gap, lo, hi),
        jnp.where(gap, hi, INF),
        jnp.where(gap, INF, -INF),
    )


def _solid_interval(s0, s1, sides):
    """The line's interval [t_in, t_out] in the capped solid (inf, inf where it misses): the
    slab's interval [s0, s1] met with the side's inside (convex within the slab, so at most one
    of its two pieces meets it), and whether each end lies on the side (else on a cap). Each end
    is one of the numbers that decide it, as in the box's slab test: rays aimed at a rim meet
    the side or the cap, never neither."""
    a0, a1, b0, b1 = sides
    first = (jnp.maximum(s0, a0), jnp.minimum(s1, a1))
    second = (jnp.maximum(s0, b0), jnp.minimum(s1, b1))
    t_in = jnp.where(first[0] <= first[1], first[0], second[0])
    t_out = jnp.where(second[0] <= second[1], second[1], first[1])
    hit = (t_in <= t_out) & jnp.isfinite(t_in) & jnp.isfinite(t_out)
    return (first_valid(hit, t_in), t_in > s0), (first_valid(hit, t_out), t_out < s1)


def _frustum_candidates(o, d, height, r0, r1, capped, normal_z=1.0):
    """Capped: the ends of the line's interval in the solid (`_solid_interval`). Open: the side's
    roots within the slab 0 <= z <= height. The side normal is the gradient (x, y, -k r(z)), its
    z term scaled by `normal_z`; a cap's is (0, 0, -1) at z = 0 and (0, 0, 1) at z = height."""
    k, quadratic, roots = _side_roots(o, d, height, r0, r1)
    s0, s1 = slab(o[2], d[2], 0.0, height)
    ends = _solid_interval(s0, s1, _inside_side(*quadratic, roots))
    # each candidate its own expression: a mask shared by both would be a loop of its own, with
    # the divisions behind it stored, where this way XLA fuses the pair into one loop
    t, on_side = [], []
    for j, (solid_t, solid_side) in enumerate(ends):
        root = roots[j]
        in_slab = (quadratic[2] > 0) & jnp.isfinite(root) & (root >= s0) & (root <= s1)
        t.append(jnp.where(capped, solid_t, first_valid(in_slab, root)))
        on_side.append(~capped | solid_side)
    t, on_side = jnp.stack(t), jnp.stack(on_side)
    p = o[None, :] + jnp.where(jnp.isfinite(t), t, 0.0)[:, None] * d[None, :]
    side_n = jnp.stack([p[:, 0], p[:, 1], -normal_z * k * (r0 + k * p[:, 2])], axis=-1)
    # the near cap faces the ray, the far cap faces along it
    along = jnp.where(d[2] >= 0, 1.0, -1.0).astype(side_n.dtype)
    zero = jnp.zeros(2, side_n.dtype)
    cap_n = jnp.stack([zero, zero, jnp.stack([-along, along])], axis=-1)
    return t, jnp.where(on_side[:, None], side_n, cap_n)


def _frustum_margin(o, d, height, r0, r1, capped):
    """The edge function of `AbstractShape.margin` for the frustum: the line meets the side
    within z in [0, height] (discriminant > 0 and a root's z in range), or crosses a cap disc
    (r^2 - x^2 - y^2 > 0 on the cap's plane); the max of the pieces (a min within the side's).
    Only the side's roots ahead of o count: a ray that leaves the side (offset off it) has a
    root just behind its origin in z range, which would hide the rim it may leave through."""
    _, (*_, disc), roots = _side_roots(o, d, height, r0, r1)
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
