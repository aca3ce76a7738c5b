"""Local illumination at hit points: the Phong model of the lecture notes,

    I = k_e + k_a I_a + sum_lights f(d) S (k_d max(0, N.L) + k_s max(0, R.V)^n) I_light,

with f the point-light distance attenuation min(1, 1 / (a + b d + c d^2)) and S the shadow
transmittance along the ray to the light.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._conventions import Conventions
from ._custom_types import Array
from ._materials import RGB_FIELDS
from ._math import dot, norm, safe_div, safe_normalize, safe_pow
from ._stacking import stack
from ._textures import Texture
from .geometry._mesh import blend_corners

INF = float("inf")


class Materials(NamedTuple):
    """The material of every object, stacked: RGB fields (objects, 3), scalars (objects,)."""

    emissive: Array
    ambient: Array
    diffuse: Array
    specular: Array
    reflective: Array
    transmissive: Array
    shininess: Array
    index: Array
    absorption: Array

    @classmethod
    def of(cls, objects: tuple) -> "Materials":
        """The table; a mapped field holds 0 (its texture replaces it at hits)."""
        ms = [o.material for o in objects]
        value = lambda m, f: (
            jnp.zeros(_SHAPES[f]) if isinstance(getattr(m, f), Texture) else getattr(m, f)
        )
        return cls(*(stack([value(m, f) for m in ms]) for f in cls._fields))

    def at(self, object_id: Array) -> "Materials":
        """Per-ray materials for the objects hit."""
        return Materials(*(x[object_id] for x in self))

    @classmethod
    def of_corners(cls, objects: tuple) -> "Materials":
        """The corner materials of every mesh triangle, in the mesh group's order: fields with
        leading axes (triangles, 3)."""
        ms = [o.corner_materials() for o in objects if o.blends_corners]
        return cls(*(jnp.concatenate([getattr(m, f) for m in ms]) for f in cls._fields))

    def blend(self, triangle: Array, bary: Array) -> "Materials":
        """Per-ray materials interpolated at barycentrics `bary` (n, 3) on triangles (n,)."""

        return Materials(*(blend_corners(bary, x[triangle]) for x in self))

    def where(self, mask: Array, other: "Materials") -> "Materials":
        """`other` for the rays (n,) in `mask`, these materials elsewhere."""
        return Materials(
            *(jnp.where(mask.reshape(-1, *[1] * (a.ndim - 1)), b, a) for a, b in zip(self, other))
        )


class Spot(NamedTuple):
    """The cones of the spot lights among the light table's rows (is_spot False elsewhere)."""

    is_spot: Array
    axis: Array  # unit, where the light points
    cos_outer: Array
    cos_inner: Array
    exponent: Array
    cutoff: Array  # the distance where the window max(0, 1 - d / cutoff)^2 reaches 0; inf: none


_SHAPES = {f: (3,) if f in RGB_FIELDS else () for f in Materials._fields}


class Lights(NamedTuple):
    """Every light sample, stacked (rows, ...): what each light's `rows()` gives, point and
    directional samples in one table; `spot` and `emitter` only where some light has them."""

    is_point: Array
    position: Array  # point samples
    direction: Array  # directional lights: where the light travels
    color: Array
    attenuation: Array  # (constant, linear, quadratic)
    spot: Spot | None = None
    emitter: Array | None = None  # outward normals of a sphere light's samples, 0 elsewhere

    @classmethod
    def of(cls, lights: tuple, dtype) -> "Lights":
        rows = [light.rows() for light in lights]
        cat = lambda xs: jnp.concatenate([jnp.asarray(x, dtype) for x in xs])
        table = {k: cat([r[k] for r in rows]) for k in cls._fields[:5]}
        table["is_point"] = table["is_point"].astype(bool)
        if any("spot" in r for r in rows):
            table["spot"] = Spot(
                jnp.concatenate([jnp.full(len(r["is_point"]), "spot" in r) for r in rows]),
                *(
                    cat([r.get("spot", _NO_SPOT(len(r["is_point"])))[k] for r in rows])
                    for k in _CONE
                ),
            )
        if any("emitter" in r for r in rows):
            zeros = lambda r: jnp.zeros((len(r["is_point"]), 3))
            table["emitter"] = cat([r.get("emitter", zeros(r)) for r in rows])
        return cls(**table)


_CONE = ("axis", "cos_outer", "cos_inner", "exponent", "cutoff")
_NO_SPOT = lambda k: {
    "axis": jnp.zeros((k, 3)),
    **{c: jnp.zeros(k) for c in _CONE[1:4]},
    "cutoff": jnp.full(k, jnp.inf),
}


def spot_factor(spot: Spot, l_dir: Array, dist: Array) -> Array:
    """A spot light's cone (n,) in the unit directions l_dir (n, 3) to it at distances `dist`
    (n,): cos(a)^exponent for the angle a from its axis, times smoothstep(cos_outer, cos_inner,
    cos a) (a step at cos_outer where the two are equal), times the window
    max(0, 1 - dist / cutoff)^2; 1 for the rows that are not spots."""
    cos_a = -dot(l_dir, spot.axis)
    width = spot.cos_inner - spot.cos_outer
    x = jnp.clip(safe_div(cos_a - spot.cos_outer, width), 0.0, 1.0)
    edge = jnp.where(width > 0, x * x * (3.0 - 2.0 * x), (cos_a >= spot.cos_outer).astype(x.dtype))
    window = jnp.maximum(0.0, 1.0 - dist / spot.cutoff) ** 2  # d / inf = 0: no window
    cone = edge * safe_pow(jnp.maximum(cos_a, 0.0), spot.exponent) * window
    return jnp.where(spot.is_spot, cone, 1.0)


def emitter_factor(normal: Array, l_dir: Array) -> Array:
    """A sphere light's sample weight (n,): 4 max(0, n . -l) for its outward normal `normal`
    (3,) (the samples average to an evenly lit disc); 1 for rows with no emitting surface."""
    surface = jnp.any(normal != 0)
    return jnp.where(surface, 4.0 * jnp.maximum(-dot(l_dir, normal), 0.0), 1.0)


def light_direction(light: Lights, p: Array) -> tuple[Array, Array]:
    """Unit directions (n, 3) from points p (n, 3) towards one light, and the distances (n,) to
    it (inf for a directional light)."""
    to_light = light.position - p
    l_dir = jnp.where(light.is_point, safe_normalize(to_light), safe_normalize(-light.direction))
    return l_dir, jnp.where(light.is_point, norm(to_light), INF)


def shadow_ray(light: Lights, p: Array, n: Array, eps) -> tuple[Array, Array, Array]:
    """The shadow rays towards one light from points p (n, 3) with unit normals n: origins offset
    by `eps` to the light's side of the surface, unit directions, and their lengths (n,)."""
    l_dir, tmax = light_direction(light, p)
    side = jnp.where((dot(n, l_dir) >= 0)[:, None], n, -n)
    return p + eps * side, l_dir, tmax


def shade(
    mat: Materials,
    p: Array,
    n: Array,
    d: Array,
    ambient: Array,
    lights: Lights | None,
    visibility: Array | None,
    conventions: Conventions,
) -> Array:
    """Phong colour (n, 3) at hit points p (n, 3) with unit normals n facing the incoming unit
    directions d (n, 3), for per-ray materials `mat`; `visibility` (lights, n, 3) is the light
    let through along each shadow ray (computed by the tracer)."""
    colour = mat.emissive + mat.ambient * ambient
    if lights is None:
        return colour
    view = -d

    def one_light(total, xs):
        light, shadow = xs
        l_dir, dist = light_direction(light, p)
        a, b, c = light.attenuation[0], light.attenuation[1], light.attenuation[2]
        # min(1, 1/x) written as 1/max(1, x): the same value for x >= 0 (coefficients are >= 0),
        # without the 1/x branch whose derivative overflows near x = 0 (0 * inf in the backward)
        near = jnp.where(light.is_point, dist, 0.0)
        falloff = 1.0 / jnp.maximum(1.0, a + b * near + c * near**2)
        falloff = jnp.where(light.is_point, falloff, 1.0)
        if light.spot is not None:
            with jax.named_scope("spot"):
                falloff = falloff * spot_factor(light.spot, l_dir, near)
        if light.emitter is not None:
            with jax.named_scope("emitter"):
                falloff = falloff * emitter_factor(light.emitter, l_dir)
        n_dot_l = dot(n, l_dir)
        if conventions.diffuse == "two_sided":
            lambert = jnp.abs(n_dot_l)
        else:
            lambert = jnp.maximum(n_dot_l, 0.0)
        if conventions.specular == "phong":
            r = 2.0 * n_dot_l[:, None] * n - l_dir
            cos_s = jnp.maximum(dot(r, view), 0.0)
        else:
            cos_s = jnp.maximum(dot(n, safe_normalize(l_dir + view)), 0.0)
        specular = mat.specular * safe_pow(cos_s, mat.shininess)[:, None]
        direct = mat.diffuse * lambert[:, None] + specular
        return total + (falloff[:, None] * shadow) * light.color * direct, None

    return colour + jax.lax.scan(one_light, jnp.zeros_like(colour), (lights, visibility))[0]
