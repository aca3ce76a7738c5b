"""Local illumination at hit points: the Phong model of the lecture notes (`sbt-ray-format.md` 3.2),

    I = k_e + k_a I_a + sum_lights f(d) S (k_d max(0, N.L) + k_s max(0, R.V)^n) I_light,

with f the point-light distance attenuation min(1, 1 / (a + b d + c d^2)) and S the shadow
transmittance along the ray to the light.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._conventions import Conventions
from ._custom_types import Array
from ._lights import PointLight
from ._math import dot, norm, safe_normalize, safe_pow
from .geometry import TriangleMesh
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
        ms = [o.material for o in objects]
        return cls(*(jnp.stack([getattr(m, f) for m in ms]) for f in cls._fields))

    def at(self, object_id: Array) -> "Materials":
        """Per-ray materials for the objects hit."""
        return Materials(*(x[object_id] for x in self))

    @classmethod
    def of_corners(cls, objects: tuple) -> "Materials":
        """The corner materials of every mesh triangle, in the mesh group's order: fields with
        leading axes (triangles, 3)."""
        ms = [o.corner_materials() for o in objects if isinstance(o, TriangleMesh)]
        return cls(*(jnp.concatenate([getattr(m, f) for m in ms]) for f in cls._fields))

    def blend(self, triangle: Array, bary: Array) -> "Materials":
        """Per-ray materials interpolated at barycentrics `bary` (n, 3) on triangles (n,)."""

        return Materials(*(blend_corners(bary, x[triangle]) for x in self))

    def where(self, mask: Array, other: "Materials") -> "Materials":
        """`other` for the rays (n,) in `mask`, these materials elsewhere."""
        return Materials(
            *(jnp.where(mask.reshape(-1, *[1] * (a.ndim - 1)), b, a) for a, b in zip(self, other))
        )


class Lights(NamedTuple):
    """Every light, stacked (lights, ...): point lights and directional lights in one table."""

    is_point: Array
    position: Array  # point lights
    direction: Array  # directional lights: where the light travels
    color: Array
    attenuation: Array  # (constant, linear, quadratic)

    @classmethod
    def of(cls, lights: tuple, dtype) -> "Lights":
        rows = []
        for light in lights:
            point = isinstance(light, PointLight)
            zero = jnp.zeros(3, dtype)
            rows.append(
                (
                    jnp.asarray(point),
                    light.position if point else zero,
                    zero if point else light.direction,
                    light.color,
                    jnp.stack([light.constant, light.linear, light.quadratic]) if point else zero,
                )
            )
        return cls(*(jnp.stack(col) for col in zip(*rows)))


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
