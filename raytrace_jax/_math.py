"""NaN-safe vector maths: the only place where guarded square roots, divisions and normalisations live.

Vectors are arrays whose last axis has size 3. Every product over that axis is written out
component-wise: on XLA:CPU a reduction over a size-3 axis does not fuse and is much slower
(`benchmarks/kernels.py` measures it on whole renders).

Guards follow the double-`where` rule: the risky operation only ever sees a harmless input on the lanes
that are not used, so the unused branch has a finite gradient (equinox's debugging documentation).
"""

import jax
import jax.numpy as jnp

from ._custom_types import Array


def _broadcast_tangents(along_a, along_b):
    """A function of (a, b), written with component slices, given a JVP written with broadcasting
    and sums over small axes instead: `along_a(da, b)` and `along_b(a, db)`, its derivatives along
    each argument. The same derivative, but its transpose (the backward pass) broadcasts and
    multiplies, where a slice's transpose is a pad, which XLA:CPU runs unfused.

    f is jitted inside: a `custom_jvp` traces its function again at every call, and a jitted
    one's trace is kept by argument types."""

    def wrap(f):
        f = jax.custom_jvp(jax.jit(f))

        def jvp(primals, tangents):
            (a, b), (da, db) = primals, tangents
            out = f(a, b)
            zero = jax.custom_derivatives.SymbolicZero
            parts = [along_a(da, b)] if not isinstance(da, zero) else []
            parts += [along_b(a, db)] if not isinstance(db, zero) else []
            tangent = sum(parts[1:], parts[0]).astype(out.dtype) if parts else jnp.zeros_like(out)
            return out, tangent

        f.defjvp(jvp, symbolic_zeros=True)
        return f

    return wrap


def _dot_sum(a, b):
    return jnp.sum(a * b, axis=-1)


@_broadcast_tangents(_dot_sum, _dot_sum)
def dot(a: Array, b: Array) -> Array:
    """Dot product over the last axis: (..., 3), (..., 3) -> (...)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _homogeneous(v, w: float):
    return jnp.concatenate([v, jnp.full((*v.shape[:-1], 1), w, v.dtype)], axis=-1)


# m (..., 4, 4) applied to a point or a vector as a broadcast product and a sum over a whole row
# of m: the transpose along m is an outer product (no pad of a 3x3 block into the 4x4 matrix)
def _affine_sum(m, p):
    return jnp.sum(m * _homogeneous(p, 1.0)[..., None, :], axis=-1)[..., :3]


def _linear_sum(m, v):
    return jnp.sum(m * _homogeneous(v, 0.0)[..., None, :], axis=-1)[..., :3]


def _transposed_sum(m, v):  # the transpose of m's linear part applied to v
    return jnp.sum(m * _homogeneous(v, 0.0)[..., :, None], axis=-2)[..., :3]


def cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis: (..., 3), (..., 3) -> (..., 3)."""
    return jnp.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def safe_sqrt(x: Array) -> Array:
    """sqrt(x) for x > 0, else 0; the gradient is finite everywhere (0 where x <= 0)."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def safe_div(
    a: Array, b: Array, fallback: float | Array = 0.0, tiny: float | None = None, ok=None
) -> Array:
    """a / b where b != 0 (|b| > `tiny` if given: a divisor that small would overflow the
    quotient; or where `ok`, a mask the caller knows b != 0 under), else `fallback` (an inf
    fallback only ever passes through `where`)."""
    if ok is None:
        ok = b != 0 if tiny is None else jnp.abs(b) > tiny
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), fallback)


def parallel_tolerance(dtype) -> float:
    """The |divisor| at or below which a distance along a ray is taken as none (the ray as
    parallel to the plane, or to the quadric's asymptote): eps^2 of the dtype. Above it, the
    gradient of a / b, -a / b^2, stays finite for |a| up to 1e10 in float32; at it, the distance
    would be at least |a| / eps^2 (7e13 |a| in float32)."""
    return float(jnp.finfo(dtype).eps) ** 2


def distance_div(a: Array, b: Array, fallback: float | Array = jnp.inf) -> Array:
    """A distance a / b along a ray, `fallback` where |b| <= `parallel_tolerance`: a divisor
    that small gives a gradient that overflows, which times the zero cotangent of a candidate
    not taken would be NaN."""
    return safe_div(a, b, fallback, tiny=parallel_tolerance(jnp.result_type(b)))


def norm(v: Array) -> Array:
    """Euclidean length over the last axis, with a zero (not NaN) gradient at v = 0."""
    return safe_sqrt(dot(v, v))


def safe_normalize(v: Array) -> Array:
    """v / |v|, or the zero vector for |v| = 0 (finite gradient there)."""
    n2 = dot(v, v)
    positive = n2 > 0
    inv = jnp.where(positive, 1.0 / jnp.sqrt(jnp.where(positive, n2, 1.0)), 0.0)
    return v * inv[..., None]


def safe_atan2(y: Array, x: Array) -> Array:
    """atan2(y, x) in (-pi, pi], 0 at the origin with a finite (zero) gradient there."""
    origin = (x == 0) & (y == 0)
    return jnp.where(origin, 0.0, jnp.arctan2(jnp.where(origin, 0.0, y), jnp.where(origin, 1.0, x)))


def safe_pow(base: Array, exponent: Array) -> Array:
    """base**exponent for base >= 0 with C's pow(0, 0) = 1 and finite gradients in both arguments."""
    positive = base > 0
    value = jnp.exp(exponent * jnp.log(jnp.where(positive, base, 1.0)))
    return jnp.where(positive, value, jnp.where(exponent == 0, 1.0, 0.0))


def face_forward(n: Array, d: Array) -> Array:
    """The normal n turned to the side a ray of direction d comes from (dot(result, d) <= 0)."""
    return jnp.where((dot(n, d) > 0)[..., None], -n, n)


def reflect(d: Array, n: Array) -> Array:
    """Mirror direction of d about the unit normal n: d - 2 (d.n) n."""
    return d - 2.0 * dot(d, n)[..., None] * n


def snell_discriminant(d: Array, n: Array, eta: Array) -> Array:
    """cos_t^2 = 1 - eta^2 (1 - cos_i^2) for a unit direction d at the unit normal n facing the
    ray: <= 0 at total internal reflection (the TIR boundary is its zero set)."""
    cos_i = -dot(d, n)
    return 1.0 - eta**2 * (1.0 - cos_i**2)


def refract(d: Array, n: Array, eta: Array) -> tuple[Array, Array]:
    """Snell refraction of the unit direction d at the unit normal n facing the ray (d.n <= 0).

    `eta` is n_incident / n_transmitted. Returns `(direction, ok)`; `ok` is False at total internal
    reflection (and exactly at the critical angle), where the direction is a finite placeholder.
    Formula: t = eta d + (eta cos_i - cos_t) n, cos_t = sqrt(1 - eta^2 (1 - cos_i^2)) (pbrt-v4 10.1.3).
    """
    cos_i = -dot(d, n)
    k = snell_discriminant(d, n, eta)
    ok = k > 0
    cos_t = safe_sqrt(k)
    t = eta[..., None] * d + (eta * cos_i - cos_t)[..., None] * n
    return jnp.where(ok[..., None], t, d), ok


def fresnel_dielectric(cos_i: Array, eta: Array) -> Array:
    """Unpolarised Fresnel reflectance of a dielectric interface: F = (r_s^2 + r_p^2) / 2 with
    r_s = (eta cos_i - cos_t) / (eta cos_i + cos_t) and r_p = (cos_i - eta cos_t) /
    (cos_i + eta cos_t), cos_t = sqrt(1 - eta^2 (1 - cos_i^2)) (pbrt-v4 9.5, `FrDielectric`),
    for the cosine of incidence cos_i in [0, 1] and eta = n_incident / n_transmitted; F = 1 at
    total internal reflection (and exactly at the critical angle, as `refract` has it)."""
    sin2_t = eta**2 * (1.0 - cos_i**2)
    tir = sin2_t >= 1.0
    cos_t = safe_sqrt(1.0 - sin2_t)  # > 0 wherever F is not 1
    r_s = safe_div(eta * cos_i - cos_t, eta * cos_i + cos_t)
    r_p = safe_div(cos_i - eta * cos_t, cos_i + eta * cos_t)
    return jnp.where(tir, 1.0, 0.5 * (r_s**2 + r_p**2))


@_broadcast_tangents(_affine_sum, _linear_sum)
def transform_point(m: Array, p: Array) -> Array:
    """Affine 4x4 matrix m (..., 4, 4) applied to points p (..., 3), written out component-wise."""
    return jnp.stack(
        [
            m[..., i, 0] * p[..., 0]
            + m[..., i, 1] * p[..., 1]
            + m[..., i, 2] * p[..., 2]
            + m[..., i, 3]
            for i in range(3)
        ],
        axis=-1,
    )


@_broadcast_tangents(_linear_sum, _linear_sum)
def transform_vector(m: Array, v: Array) -> Array:
    """The linear part of m (..., 4, 4) applied to vectors v (..., 3)."""
    return jnp.stack(
        [
            m[..., i, 0] * v[..., 0] + m[..., i, 1] * v[..., 1] + m[..., i, 2] * v[..., 2]
            for i in range(3)
        ],
        axis=-1,
    )


@_broadcast_tangents(_transposed_sum, _transposed_sum)
def transform_normal(m_inv: Array, n: Array) -> Array:
    """Normal n (..., 3) mapped by the inverse transpose of m, given m's inverse (..., 4, 4)."""
    return jnp.stack(
        [
            m_inv[..., 0, i] * n[..., 0]
            + m_inv[..., 1, i] * n[..., 1]
            + m_inv[..., 2, i] * n[..., 2]
            for i in range(3)
        ],
        axis=-1,
    )
