"""Light sources (the SBT format's and the course's extensions): point, directional and
spot lights, and area lights (rectangle, disc, sphere) as fixed stratified sets of point samples.

Every light is an `AbstractLight`: its `rows()` are the rows it adds to the tracer's light
table (`_shading.Lights`): point samples with a position (or a direction at infinity), a colour
and distance attenuation, and optionally a spot cone or an emitting surface normal. An area light
of colour C with S samples is S point lights of colour C / S: a small one equals the point light
of the same colour, a large one casts a penumbra (the fraction of its samples each point sees).
The samples are deterministic, so images and gradients are reproducible.

The scene's ambient light I_a is a field of `Scene`, not a light object.
"""

import abc
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import RGB, Array, Scalar, Vec3
from ._validate import FieldError, check_bound, check_finite, concrete, float_array, is_count

_vec3 = lambda x: float_array(x, (3,))


class AbstractLight(eqx.Module):
    """A light: `rows()` are its rows of the light table, a dict of arrays with a leading
    axis of its sample count: `position` (k, 3), `direction` (k, 3, where a light at infinity
    travels; 0 for point samples), `color` (k, 3), `attenuation` (k, 3: constant, linear,
    quadratic) and `is_point` (k,); optionally `spot` (a dict of `axis` (k, 3), `cos_outer`,
    `cos_inner`, `exponent`, `cutoff` (k,)) and `emitter` (k, 3), the outward normal of an emitting surface
    whose samples are weighted by 4 max(0, n . l) (a uniformly bright sphere)."""

    @abc.abstractmethod
    def rows(self) -> dict:
        raise NotImplementedError


def _check_attenuation(owner: str, light, *points: str) -> None:
    """The colour, the attenuation coefficients and the point fields `points` of a light."""
    for name in (*points, "color", "constant", "linear", "quadratic"):
        check_finite(owner, name, getattr(light, name))
    for name in ("constant", "linear", "quadratic"):
        check_bound(owner, name, getattr(light, name))  # >= 0, as values set around them
    coeffs = [concrete(getattr(light, n)) for n in ("constant", "linear", "quadratic")]
    if all(c is not None for c in coeffs):
        if not any(c > 0 for c in coeffs):
            raise ValueError(
                f"{owner} attenuation coefficients must be >= 0 and not all 0, got "
                f"constant={float(coeffs[0])}, linear={float(coeffs[1])}, "
                f"quadratic={float(coeffs[2])}"
            )


def _check_nonzero(owner: str, name: str, v) -> None:
    check_finite(owner, name, v)
    a = concrete(v)
    if a is not None and not np.any(a != 0):
        raise FieldError(owner, name, "must be a non-zero vector")


def _points(light, positions: Array) -> dict:
    """Rows of point samples at `positions` (k, 3) sharing the light's colour (split evenly) and
    attenuation."""
    k = positions.shape[0]
    attenuation = jnp.stack([light.constant, light.linear, light.quadratic])
    return {
        "is_point": jnp.ones(k, bool),
        "position": positions,
        "direction": jnp.zeros_like(positions),
        "color": jnp.broadcast_to(light.color / k, (k, 3)),
        "attenuation": jnp.broadcast_to(attenuation, (k, 3)),
    }


class PointLight(AbstractLight):
    """A point light. Distance attenuation f(d) = min(1, 1 / (constant + linear d + quadratic d^2)).

    **Attributes:** `position` (3,), `color` (3,), `constant`, `linear`, `quadratic` scalars.
    """

    position: Vec3 = eqx.field(converter=_vec3)
    color: RGB = eqx.field(converter=_vec3, default=1.0)
    constant: Scalar = eqx.field(converter=float_array, default=0.0)
    linear: Scalar = eqx.field(converter=float_array, default=0.0)
    quadratic: Scalar = eqx.field(converter=float_array, default=1.0)

    def __check_init__(self):
        _check_attenuation("PointLight", self, "position")

    def rows(self) -> dict:
        return _points(self, self.position[None])


class DirectionalLight(AbstractLight):
    """A light at infinity. `direction` is where the light travels (the light is at -direction)."""

    direction: Vec3 = eqx.field(converter=_vec3)
    color: RGB = eqx.field(converter=_vec3, default=1.0)

    def __check_init__(self):
        _check_nonzero("DirectionalLight", "direction", self.direction)
        check_finite("DirectionalLight", "color", self.color)

    def rows(self) -> dict:
        zero = jnp.zeros((1, 3), self.color.dtype)
        return {
            "is_point": jnp.zeros(1, bool),
            "position": zero,
            "direction": self.direction[None],
            "color": self.color[None],
            "attenuation": zero,
        }


class SpotLight(AbstractLight):
    """A point light shining into a cone around `direction`: at angle a from the axis its light
    is scaled by cos(a)^exponent (Warn's model) and by a smoothstep (in cos a) from 1 at angle
    `angle` (1 - `blend`) down to 0 at `angle` (a hard edge for blend 0). At distance d its
    attenuation is `PointLight`'s times the window max(0, 1 - d / `cutoff`)^2, which reaches 0
    at `cutoff` (1 everywhere for the default inf).

    **Attributes:** `position`, `direction` (where the light points), `color` (3,); `angle` the
    cone's half-angle in degrees, (0, 180]; `blend` in [0, 1]; `exponent` >= 0; attenuation
    `constant`, `linear`, `quadratic` as `PointLight`'s; `cutoff` > 0 or inf.
    """

    position: Vec3 = eqx.field(converter=_vec3)
    direction: Vec3 = eqx.field(converter=_vec3)
    color: RGB = eqx.field(converter=_vec3, default=1.0)
    angle: Scalar = eqx.field(converter=float_array, default=30.0)
    blend: Scalar = eqx.field(converter=float_array, default=0.0)
    exponent: Scalar = eqx.field(converter=float_array, default=0.0)
    constant: Scalar = eqx.field(converter=float_array, default=0.0)
    linear: Scalar = eqx.field(converter=float_array, default=0.0)
    quadratic: Scalar = eqx.field(converter=float_array, default=1.0)
    cutoff: Scalar = eqx.field(converter=float_array, default=math.inf)

    def __check_init__(self):
        _check_attenuation("SpotLight", self, "position")
        _check_nonzero("SpotLight", "direction", self.direction)
        for name in ("angle", "blend", "exponent", "cutoff"):
            check_bound("SpotLight", name, getattr(self, name))

    def rows(self) -> dict:
        rows = _points(self, self.position[None])
        outer = jnp.radians(self.angle)
        rows["spot"] = {
            "axis": (self.direction / jnp.linalg.norm(self.direction))[None],
            "cos_outer": jnp.cos(outer)[None],
            "cos_inner": jnp.cos(outer * (1.0 - self.blend))[None],
            "exponent": self.exponent[None],
            "cutoff": self.cutoff[None],
        }
        return rows


def _check_samples(owner: str, samples, square: bool = True) -> None:
    """A sample count: an integer >= 1, a perfect square for a stratified grid."""
    if not is_count(samples, square=square):
        kind = "a perfect square" if square else "an integer"
        raise FieldError(owner, "samples", f"must be {kind} >= 1, got {samples!r}")


def stratified(samples: int) -> np.ndarray:
    """The centres (samples, 2) of a k x k grid over [0, 1]^2 (samples = k^2)."""
    k = math.isqrt(samples)
    u = (np.arange(k) + 0.5) / k
    return np.stack(np.meshgrid(u, u, indexing="ij"), axis=-1).reshape(-1, 2)


def concentric_disc(uv: np.ndarray) -> np.ndarray:
    """Shirley and Chiu's concentric map of [0, 1]^2 onto the unit disc (pbrt-v4 A.5.1): strata
    of equal area stay of equal area."""
    a, b = 2 * uv[:, 0] - 1, 2 * uv[:, 1] - 1
    first = np.abs(a) > np.abs(b)
    r = np.where(first, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(first, np.pi / 4 * (b / a), np.pi / 2 - np.pi / 4 * (a / b))
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


def fibonacci_sphere(samples: int) -> np.ndarray:
    """`samples` unit vectors spread evenly over the sphere: the Fibonacci lattice, z in equal
    steps, longitudes by the golden angle."""
    i = np.arange(samples) + 0.5
    z = 1 - 2 * i / samples
    phi = i * np.pi * (3 - math.sqrt(5))
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _basis(n: Array) -> tuple[Array, Array]:
    """Two unit vectors that complete the unit n to an orthonormal basis (Duff et al. 2017)."""
    sign = jnp.where(n[2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    return (
        jnp.stack([1 + sign * n[0] ** 2 * a, sign * b, -sign * n[0]]),
        jnp.stack([b, sign + n[1] ** 2 * a, -n[1]]),
    )


class RectLight(AbstractLight):
    """A rectangular area light, the parallelogram `corner` + s `u` + t `v` for s, t in [0, 1]
    (the course's `area_light` with `u` and `v`), as `samples` (a perfect square) point lights on
    its stratified grid, each of colour `color` / samples; attenuation as `PointLight`'s."""

    corner: Vec3 = eqx.field(converter=_vec3)
    u: Vec3 = eqx.field(converter=_vec3)
    v: Vec3 = eqx.field(converter=_vec3)
    color: RGB = eqx.field(converter=_vec3, default=1.0)
    constant: Scalar = eqx.field(converter=float_array, default=0.0)
    linear: Scalar = eqx.field(converter=float_array, default=0.0)
    quadratic: Scalar = eqx.field(converter=float_array, default=1.0)
    samples: int = eqx.field(static=True, default=16)

    def __check_init__(self):
        _check_attenuation("RectLight", self, "corner", "u", "v")
        _check_samples("RectLight", self.samples)

    def rows(self) -> dict:
        st = jnp.asarray(stratified(self.samples), self.u.dtype)
        return _points(self, self.corner + st[:, :1] * self.u + st[:, 1:] * self.v)


class DiscLight(AbstractLight):
    """A disc-shaped area light of `radius` around `center`, facing `normal`, as `samples` (a
    perfect square) point lights on its concentric stratified grid; colour and attenuation as
    `RectLight`'s."""

    center: Vec3 = eqx.field(converter=_vec3)
    normal: Vec3 = eqx.field(converter=_vec3)
    radius: Scalar = eqx.field(converter=float_array)
    color: RGB = eqx.field(converter=_vec3, default=1.0)
    constant: Scalar = eqx.field(converter=float_array, default=0.0)
    linear: Scalar = eqx.field(converter=float_array, default=0.0)
    quadratic: Scalar = eqx.field(converter=float_array, default=1.0)
    samples: int = eqx.field(static=True, default=16)

    def __check_init__(self):
        _check_attenuation("DiscLight", self, "center")
        _check_samples("DiscLight", self.samples)
        _check_nonzero("DiscLight", "normal", self.normal)
        _check_radius("DiscLight", self.radius)

    def rows(self) -> dict:
        e1, e2 = _basis(self.normal / jnp.linalg.norm(self.normal))
        xy = jnp.asarray(concentric_disc(stratified(self.samples)), self.center.dtype)
        offsets = xy[:, :1] * e1 + xy[:, 1:] * e2
        return _points(self, self.center + self.radius * offsets)


class SphereLight(AbstractLight):
    """A uniformly bright sphere of `radius` around `center` (the course's `area_light` with a
    `light_radius`): `samples` points of its surface (a Fibonacci lattice), each a point light of
    colour 4 max(0, n . l) `color` / samples for its outward normal n and the direction l to the
    lit point, so that from every side the sphere looks like an evenly lit disc of total colour
    about `color` (the mean of max(0, cos) over the sphere is 1/4); attenuation as
    `PointLight`'s."""

    center: Vec3 = eqx.field(converter=_vec3)
    radius: Scalar = eqx.field(converter=float_array)
    color: RGB = eqx.field(converter=_vec3, default=1.0)
    constant: Scalar = eqx.field(converter=float_array, default=0.0)
    linear: Scalar = eqx.field(converter=float_array, default=0.0)
    quadratic: Scalar = eqx.field(converter=float_array, default=1.0)
    samples: int = eqx.field(static=True, default=32)

    def __check_init__(self):
        _check_attenuation("SphereLight", self, "center")
        _check_samples("SphereLight", self.samples, square=False)
        _check_radius("SphereLight", self.radius)

    def rows(self) -> dict:
        normals = jnp.asarray(fibonacci_sphere(self.samples), self.center.dtype)
        rows = _points(self, self.center + self.radius * normals)
        rows["emitter"] = normals
        return rows


def _check_radius(owner: str, radius) -> None:
    check_bound(owner, "radius", radius)
