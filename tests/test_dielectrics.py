"""Exact Fresnel weights and Beer-Lambert absorption: analytic values, energy, gradients, the
program they compile to, and Mitsuba 3 on a scene where the two models must agree."""

import math
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT
from helpers import jaxpr_scopes, one_ray

import raytrace_jax as rt
from raytrace_jax._math import fresnel_dielectric
from raytrace_jax._programs import trace
from raytrace_jax._scene import Features


def _fresnel_by_angles(theta_i: float, n_i: float, n_t: float) -> float:
    """Fresnel's sine and tangent laws: r_s = -sin(ti - tt) / sin(ti + tt), r_p = tan(ti - tt) /
    tan(ti + tt), an independent form of the reflectance (Born & Wolf 1.5.2)."""
    s = n_i / n_t * math.sin(theta_i)
    if s >= 1:
        return 1.0
    if theta_i == 0:  # the limit of both laws
        return ((n_i - n_t) / (n_i + n_t)) ** 2
    theta_t = math.asin(s)
    r_s = -math.sin(theta_i - theta_t) / math.sin(theta_i + theta_t)
    r_p = math.tan(theta_i - theta_t) / math.tan(theta_i + theta_t)
    return 0.5 * (r_s**2 + r_p**2)


@pytest.mark.parametrize("n_i, n_t", [(1.0, 1.5), (1.5, 1.0), (1.0, 2.4), (1.33, 1.0)])
def test_fresnel_matches_the_sine_and_tangent_laws(x64, n_i, n_t):
    angles = np.radians([1.0, 10.0, 30.0, 45.0, 60.0, 75.0, 89.0])
    ours = fresnel_dielectric(jnp.cos(angles), jnp.full(len(angles), n_i / n_t))
    expected = [_fresnel_by_angles(a, n_i, n_t) for a in angles]
    np.testing.assert_allclose(ours, expected, rtol=1e-12, atol=1e-15)


def test_fresnel_at_normal_incidence_brewster_and_grazing(x64):
    n = 1.5
    normal = fresnel_dielectric(jnp.array(1.0), jnp.array(1 / n))
    np.testing.assert_allclose(normal, ((n - 1) / (n + 1)) ** 2, rtol=1e-14)
    brewster = math.atan(n)  # r_p = 0 there: F = r_s^2 / 2 = cos^2(2 t_i) / 2 at tan t_i = n
    np.testing.assert_allclose(
        fresnel_dielectric(jnp.array(math.cos(brewster)), jnp.array(1 / n)),
        0.5 * math.cos(2 * brewster) ** 2,
        rtol=1e-12,
    )
    assert float(fresnel_dielectric(jnp.array(0.0), jnp.array(1 / n))) == 1.0  # grazing
    assert float(fresnel_dielectric(jnp.array(0.5), jnp.array(n))) == 1.0  # TIR from inside


def test_fresnel_gradient_is_finite_at_the_critical_angle_and_grazing(x64):
    n = 1.5
    critical = math.cos(math.asin(1 / n))
    cosines = jnp.array([critical - 1e-9, critical, critical + 1e-9, 0.0, 1.0, 1e-12])
    grad = jax.vmap(jax.grad(fresnel_dielectric, argnums=(0, 1)))(cosines, jnp.full(6, n))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grad)


def _slab(fresnel=True, kr=1.0, kt=1.0, index=1.5, absorption=0.0, **conventions):
    material = rt.Material(
        reflective=kr, transmissive=kt, index=index, fresnel=fresnel, absorption=absorption
    )
    slab = rt.Box(material, rt.scale(100.0, 1.0, 100.0))  # y in [-0.5, 0.5]
    cam = rt.Camera((0, 5, 0), viewdir=(0, -1, 0), updir=(0, 0, -1), width=4, height=4)
    return rt.Scene(cam, (slab,), (), background=1.0, conventions=rt.Conventions(**conventions))


@pytest.mark.parametrize("degrees", [0.0, 35.0, 70.0])
def test_fresnel_slab_conserves_energy(x64, degrees):
    """Every branch followed: R + T over all bounces is 1 for a lossless slab, the eta^2 of
    entering undone on leaving (the background is uniform)."""
    t = math.radians(degrees)
    d = (math.sin(t), -math.cos(t), 0.0)
    colour = one_ray(_slab(), (-2 * d[0], 2.0, 0.0), d, depth=24)
    np.testing.assert_allclose(colour, 1.0, rtol=1e-9)
    once = one_ray(_slab(), (-2 * d[0], 2.0, 0.0), d, depth=1)  # the first reflection only
    np.testing.assert_allclose(once, _fresnel_by_angles(t, 1.0, 1.5), rtol=1e-12)


def test_radiance_scaling_across_the_interface(x64):
    """From inside the glass straight up through the top face: (1 - F) (n_glass / n_air)^2 of the
    background, or (1 - F) with the scaling off."""
    f = ((1.5 - 1) / (1.5 + 1)) ** 2
    up = (0.0, 1.0, 0.0)
    scaled = one_ray(_slab(kr=0.0), (0.0, 0.0, 0.0), up, depth=1)
    unscaled = one_ray(_slab(kr=0.0, radiance_scaling=False), (0.0, 0.0, 0.0), up, depth=1)
    np.testing.assert_allclose(scaled, (1 - f) * 1.5**2, rtol=1e-12)
    np.testing.assert_allclose(unscaled, 1 - f, rtol=1e-12)


def test_fresnel_reflectance_gradient_in_the_index(x64):
    """A Fresnel coat (k_r = 1, nothing transmitted) seen head-on: F = ((n - 1) / (n + 1))^2,
    dF/dn = 4 (n - 1) / (n + 1)^3."""
    n = 1.7
    o, d = np.array([[0.0, 2.0, 0.0]]), np.array([[0.0, -1.0, 0.0]])

    def seen(index):
        scene = eqx.tree_at(lambda s: s.objects[0].material.index, _slab(kt=0.0), index)
        return rt.trace_rays(scene, o, d, depth=1)[0, 0]

    value, grad = jax.value_and_grad(seen)(jnp.asarray(n))
    np.testing.assert_allclose(value, ((n - 1) / (n + 1)) ** 2, rtol=1e-12)
    np.testing.assert_allclose(grad, 4 * (n - 1) / (n + 1) ** 3, rtol=1e-10)


@pytest.mark.parametrize("transmission", ["surface", "absorb"])
def test_beer_lambert_through_a_slab(x64, transmission):
    """Straight down through the unit-thick slab: exp(-sigma) of the background, times k_t (at
    the surface, or as k_t^length under the UT 2026 rule, the same for length 1 here: so a
    second length checks the rule), and d/d(sigma) = -length x that."""
    sigma = jnp.array([0.2, 0.7, 1.5])
    o, d = np.array([[0.0, 2.0, 0.0]]), np.array([[0.0, -1.0, 0.0]])
    conventions = dict(transmission=transmission)

    def seen(sigma, thickness):
        slab = rt.Box(
            rt.Material(transmissive=0.8, index=1.3, absorption=sigma),
            rt.scale(100.0, thickness, 100.0),
        )
        cam = rt.Camera((0, 5, 0), viewdir=(0, -1, 0), updir=(0, 0, -1), width=4, height=4)
        scene = rt.Scene(
            cam, (slab,), (), background=1.0, conventions=rt.Conventions(**conventions)
        )
        return rt.trace_rays(scene, o, d, depth=2)[0]

    for thickness in (1.0, 2.5):
        kt = 0.8**thickness if transmission == "absorb" else 0.8**2
        expected = kt * np.exp(-np.asarray(sigma) * thickness)
        np.testing.assert_allclose(seen(sigma, thickness), expected, rtol=1e-12)
        jac = jax.jacfwd(seen)(sigma, thickness)
        np.testing.assert_allclose(np.diag(jac), -thickness * expected, rtol=1e-10)


def test_program_has_fresnel_and_absorption_only_where_used():
    ball = lambda **m: rt.Sphere(rt.Material(diffuse=0.5, **m), center=(0, 0, 0), radius=1)
    cam = rt.Camera((0, 0, 5), width=4, height=4)
    o, d, pix = cam.primary_rays()

    def names(*objects):
        scene = rt.Scene(cam, objects, (rt.PointLight((2, 3, 4), 1.0),))
        options = dict(features=Features.of(scene), depth=2, capacity=1.0, threshold=0.0)
        fn = lambda s: trace(s, o, d, pix, None, 16, **options)
        return jaxpr_scopes(jax.make_jaxpr(fn)(scene).jaxpr)

    glass = dict(transmissive=0.9, reflective=0.1, index=1.5)
    plain = names(ball(**glass))
    assert "refraction" in plain and not plain & {"fresnel", "absorption"}
    assert "fresnel" in names(ball(**glass, fresnel=True))
    assert "absorption" in names(ball(**glass, absorption=0.3))
    # a Fresnel flag or an absorption on something that neither reflects nor refracts: nothing
    assert not names(ball(fresnel=True, absorption=0.3)) & {"fresnel", "absorption", "refraction"}


def test_fresnel_and_absorption_refuse_bad_values():
    with pytest.raises(ValueError, match="Material.absorption must be finite and >= 0"):
        rt.Material(absorption=-0.1)
    with pytest.raises(ValueError, match="Material.fresnel must be True or False"):
        rt.Material(fresnel=1)
    with pytest.raises(ValueError, match="radiance_scaling"):
        rt.Conventions(radiance_scaling="yes")


@pytest.mark.slow
def test_fresnel_glass_matches_mitsuba():
    """Our image of the benchmark's scene against Mitsuba 3 (its own dielectric BSDF) within twice
    Mitsuba's noise; the lecture's constant weights are far outside it."""
    pytest.importorskip("mitsuba")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from fresnel_vs_mitsuba import compare

    result = compare(size=24, spp=256, our_spp=16)
    assert result["fresnel"]["ratio_to_noise"] < 2.0, result["fresnel"]
    assert result["constant_weights"]["ratio_to_noise"] > 10.0, result["constant_weights"]


def test_the_material_table_has_every_float_field_of_material():
    """`_shading.Materials` (the traced table) lists `Material`'s float fields, in order."""
    from raytrace_jax._materials import FLOAT_FIELDS
    from raytrace_jax._shading import Materials

    assert Materials._fields == FLOAT_FIELDS
