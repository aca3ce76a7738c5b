"""Dispersion: the spectral weights, a Cauchy index without dispersion renders as the plain
index, Snell's law per wavelength through a slab onto a ramp, gradients in a and b."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import jaxpr_scopes
from test_textures import _ramp

import raytrace_jax as rt
from raytrace_jax._dispersion import spectrum
from raytrace_jax._programs import TraceOptions, render_image
from raytrace_jax._scene import Features


def test_spectral_weights_are_the_colour_matching_functions_normalised():
    nm, w = spectrum(16)
    np.testing.assert_allclose(nm, 380 + 12.5 + 25 * np.arange(16))
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, rtol=1e-12)
    # red peaks at the long, blue at the short wavelengths, green in between (near 555 nm)
    peaks = nm[np.argmax(w, axis=0)]
    assert peaks[2] < peaks[1] < peaks[0] and 500 < peaks[1] < 600


def _slab_onto_ramp(index, ray_degrees=40.0):
    """A ray at `ray_degrees` through a unit-thick slab (y in [-0.5, 0.5]) onto an emissive
    square below it (z = -y plane at y = -2) whose colour is a ramp in x."""
    slab = rt.Box(rt.Material(transmissive=1.0, index=index), rt.scale(100.0, 1.0, 100.0))
    screen = rt.Square(
        rt.Material(emissive=_ramp(0)),
        rt.translate(0, -2.0, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(8.0),
    )
    cam = rt.Camera((0, 5, 0), viewdir=(0, -1, 0), updir=(0, 0, -1), width=4, height=4)
    t = math.radians(ray_degrees)
    d = np.array([[math.sin(t), -math.cos(t), 0.0]])
    o = np.array([[-0.5 * math.tan(t), 1.0, 0.0]])  # enters the top face (y = 0.5) at x = 0
    # a tiny ray offset: the offset origins would move where the ray lands by ~eps
    return rt.Scene(cam, (slab, screen), (), conventions=rt.Conventions(ray_epsilon=1e-10)), o, d


def _x_on_screen(n, t):
    """Snell: inside at asin(sin t / n); from x = 0 on the top face, the ray reaches y = -2 at
    this x (1 unit of slab, then 1.5 of air)."""
    inside = math.asin(math.sin(t) / n)
    return math.tan(inside) + 1.5 * math.tan(t)


def test_cauchy_without_dispersion_is_the_plain_index(x64):
    scene, o, d = _slab_onto_ramp(rt.Cauchy(1.5, 0.0))
    plain, _, _ = _slab_onto_ramp(1.5)
    # render_image mixes the wavelength renders, whose weights sum to 1 per channel
    options = TraceOptions(Features.of(plain), 3, 1.0, 0.0)
    mixed = render_image(scene, options, 1)[0]
    np.testing.assert_allclose(mixed, render_image(plain, options, 1)[0], rtol=1e-12, atol=1e-15)


def test_each_wavelength_refracts_by_its_own_index(x64):
    a, b, t = 1.45, 0.012, math.radians(40.0)
    cauchy = rt.Cauchy(a, b)
    scene, o, d = _slab_onto_ramp(cauchy)
    nm, w = spectrum(8)
    # the screen spans x in [-4, 4]: the ramp's value at x is (x + 4) / 8
    seen_k = np.array([(_x_on_screen(a + b / (l / 1000) ** 2, t) + 4) / 8 for l in nm])
    expected = seen_k @ w  # (3,) per channel
    options = TraceOptions(Features.of(scene), 3, 1.0, 0.0)
    from raytrace_jax._dispersion import spectral
    from raytrace_jax._programs import trace

    def one(s):
        return trace(s, o, d, jnp.arange(1), None, 1, **options._asdict())

    colour = spectral(one, scene, 8)[0][0]
    np.testing.assert_allclose(colour, expected, rtol=1e-9)
    assert np.ptp(seen_k) > 1e-3  # the wavelengths land apart


@pytest.mark.slow  # 10 to 14 s on 2 cores: the default run stays under 8 minutes
def test_gradients_in_a_and_b_match_finite_differences(x64):
    scene, _, _ = _slab_onto_ramp(rt.Cauchy(1.45, 0.012))
    cam = rt.Camera((-1.2, 3, 0), look_at=(0.3, -2, 0), width=6, height=6)
    scene = eqx.tree_at(lambda s: s.camera, scene, cam)
    get = lambda s: (s.objects[0].material.index.a, s.objects[0].material.index.b)
    loss = lambda ab: jnp.sum(rt.render(eqx.tree_at(get, scene, ab), depth=2, wavelengths=3) ** 2)
    a, b = get(scene)
    grad = jax.grad(loss)((a, b))
    for k, step in enumerate(((1e-6, 0.0), (0.0, 1e-6))):
        up = loss((a + step[0], b + step[1]))
        down = loss((a - step[0], b - step[1]))
        np.testing.assert_allclose(grad[k], (up - down) / 2e-6, rtol=1e-5)
        assert abs(float(grad[k])) > 0


def test_dispersion_is_compiled_only_for_a_cauchy_index():
    plain, _, _ = _slab_onto_ramp(1.5)
    glass, _, _ = _slab_onto_ramp(rt.Cauchy(1.5, 0.01))
    options = TraceOptions(Features.of(plain), 2, 1.0, 0.0)
    names = lambda s: jaxpr_scopes(
        jax.make_jaxpr(lambda s: render_image(s, options, 1)[0])(s).jaxpr
    )
    assert "dispersion" not in names(plain)
    assert "dispersion" in names(glass)


def test_dispersion_refuses_what_it_cannot_do():
    with pytest.raises(ValueError, match="Cauchy index must be > 0"):
        rt.Cauchy(-1.0, 0.01)
    glass, _, _ = _slab_onto_ramp(rt.Cauchy(1.5, 0.01))
    with pytest.raises(ValueError, match="wavelengths must be an integer >= 1"):
        rt.render(glass, wavelengths=0)
    with pytest.raises(ValueError, match="search: a dispersive scene"):
        rt.search(glass)
    with pytest.raises(ValueError, match="does not handle dispersion"):
        rt.render(glass, gradients="edges")
