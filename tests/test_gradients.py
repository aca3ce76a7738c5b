"""Gradients of images: attached through refraction, usable by optimistix, and the limits."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_fit_examples_recover_what_they_fit():
    """examples/fit_mirror.py (two k_r and a light colour) and fit_multiview.py (a material
    from three views), small."""
    from fit_mirror import TRUE, main

    result = main(size=16, depth=1)
    assert result.converged, result.message
    for value, true in zip(result.values.values(), (TRUE["kr"][0], TRUE["kr"][1], TRUE["color"])):
        assert abs(value - true).max() < 1e-3
    from fit_multiview import TRUE, main

    result = main(size=12)
    assert result.converged, result.message
    assert abs(result.values["objects[0].material.diffuse"] - TRUE["diffuse"]).max() < 1e-3
    assert abs(result.values["objects[0].material.specular"] - TRUE["specular"]).max() < 1e-3


def test_gradient_through_refraction_moves_the_landing_point(x64):
    """d(colour)/d(index) along a ray through a glass sphere onto a lit floor is not zero and
    matches finite differences: the refracted ray's landing point moves with the index."""
    floor = rt.Box(rt.Material(diffuse=0.8), center=(0, -2, 0), size=(40, 0.2, 40))
    glass = rt.Sphere(rt.Material(transmissive=1.0, index=1.5), center=(0, 0, 0), radius=1.0)
    light = rt.PointLight((0.0, 3.0, 0.0), 1.0, constant=1.0, quadratic=0.05)
    scene = rt.Scene(rt.Camera((0, 0, 5), width=2, height=2), (floor, glass), (light,))
    rays = (np.array([[0.3, 1.4, 5.0]]), np.array([[0.0, -0.2, -1.0]]))  # lands on the floor
    (check,) = rt.check_gradients(
        scene, lambda s: (s.objects[1].material.index,), rays=rays, depth=3, rtol=1e-5
    )
    assert abs(check.ad) > 1e-3 and check.passed and not check.step_dependent, str(check)
    assert check.parameter == ".objects[1].material.index"
    # central differences converge as h^2 towards AD: each tenth of the step, ~1/100 the error
    assert all(b < a / 30 for a, b in zip(check.errors, check.errors[1:-1])), str(check)


def test_partition_selects_parameters(x64):
    """The equinox way: differentiate only a chosen part of the scene."""
    glass = rt.Sphere(
        rt.Material(transmissive=0.9, reflective=0.1, index=1.5), center=(0, 0, 0), radius=1.0
    )
    wall = rt.Square(rt.Material(diffuse=0.7, emissive=0.1), rt.translate(0, 0, -3) @ rt.scale(9))
    scene = rt.Scene(
        rt.Camera((0, 0, 4), width=6, height=6),
        (glass, wall),
        (rt.DirectionalLight((0, 0, -1), 1.0),),
    )
    spec = jax.tree.map(lambda _: False, scene)
    spec = eqx.tree_at(
        lambda s: (s.objects[0].material.index, s.lights[0].color), spec, (True, True)
    )
    params, static = eqx.partition(scene, spec)
    grads = jax.grad(lambda p: jnp.sum(rt.render(eqx.combine(p, static), depth=3)))(params)
    assert np.isfinite(float(grads.objects[0].material.index))
    assert np.all(np.asarray(grads.lights[0].color) > 0)
    assert grads.objects[1].material.diffuse is None  # not selected, not differentiated


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_gradient_through_overlapping_absorbing_media(x64):
    """UT 2026 semantics (k_t^length along rays, shadow rays walked from hit to hit) through an
    overlapping box and sphere, as in sphere_box.ray: AD of k_t and index matches finite
    differences along a ray that crosses both and lands on a lit wall."""
    box = rt.Box(
        rt.Material(diffuse=(0.8, 0.8, 0.3), transmissive=0.5, index=1.3),
        rt.rotate((1, 1, 1), 1.5),
    )
    ball = rt.Sphere(
        rt.Material(diffuse=(0.5, 0.5, 0.9), transmissive=0.9, index=1.8), radius=0.7071
    )
    wall = rt.Box(rt.Material(diffuse=0.7), center=(0, 0, -3), size=(20, 20, 0.2))
    light = rt.DirectionalLight((0.1, 0.0, -1.0), 1.0)
    scene = rt.Scene(
        rt.Camera((0, 0, 5), width=2, height=2), (box, ball, wall), (light,), conventions=rt.UT2026
    )
    rays = (np.array([[0.15, 0.1, 5.0]]), np.array([[0.0, 0.0, -1.0]]))
    checks = rt.check_gradients(
        scene,
        lambda s: (
            s.objects[0].material.transmissive,
            s.objects[1].material.transmissive,
            s.objects[1].material.index,
        ),
        rays=rays,
        depth=4,
        rtol=1e-5,
    )
    for check in checks:
        assert np.isfinite(check.ad) and check.passed, str(check)
    assert all(abs(c.ad) > 1e-4 for c in checks[:6]), [str(c) for c in checks]


def test_check_reports_every_step_and_flags_edges(x64):
    """Moving a point light moves a shadow edge across pixels: the finite differences then depend
    on the step and the check fails, where the best of the steps could have agreed by chance.
    The light's colour moves no edge: every step agrees."""
    floor = rt.Box(rt.Material(diffuse=0.8), center=(0, -1.1, 0), size=(10, 0.2, 10))
    ball = rt.Sphere(rt.Material(diffuse=0.5), center=(0, 0, 0), radius=0.6)
    light = rt.PointLight((1.0, 3.0, 0.5), 1.0, constant=1.0, quadratic=0.0)
    cam = rt.Camera((0, 1.5, 4), look_at=(0, -0.5, 0), width=12, height=12)
    scene = rt.Scene(cam, (floor, ball), (light,))
    steps = (1e-1, 1e-2, 1e-3)
    moved = rt.check_gradients(scene, lambda s: (s.lights[0].position,), steps=steps, depth=0)
    assert [c.parameter for c in moved] == [f".lights[0].position[{i}]" for i in range(3)]
    assert all(len(c.fds) == 3 for c in moved)
    assert any(c.step_dependent and not c.passed for c in moved), "\n".join(map(str, moved))
    tinted = rt.check_gradients(scene, lambda s: (s.lights[0].color,), steps=steps, depth=0)
    assert all(c.passed and not c.step_dependent for c in tinted), "\n".join(map(str, tinted))


@pytest.mark.parametrize("option", [{"fd_spp": 64}, {"fd_sampling": "rotated"}])
def test_check_gradients_refuses_integral_options_for_plain_ad(x64, option):
    """fd_spp and fd_sampling place the samples of the pixel integral that edge gradients are
    checked against; with plain AD they would change nothing, so they are an error, not
    ignored."""
    scene = rt.Scene(
        rt.Camera((0, 0, 3), width=2, height=2),
        (rt.Sphere(rt.Material(diffuse=0.5), radius=1.0),),
        (rt.PointLight((0, 2, 2), 1.0),),
    )
    with pytest.raises(ValueError, match="gradients='edges'"):
        rt.check_gradients(scene, lambda s: (s.lights[0].color,), depth=0, **option)


def _refracting_ray_scene():
    floor = rt.Box(rt.Material(diffuse=0.8), center=(0, -2, 0), size=(40, 0.2, 40))
    glass = rt.Sphere(rt.Material(transmissive=1.0, index=1.5), center=(0, 0, 0), radius=1.0)
    light = rt.PointLight((0.0, 3.0, 0.0), 1.0, constant=1.0, quadratic=0.05)
    scene = rt.Scene(rt.Camera((0, 0, 5), width=2, height=2), (floor, glass), (light,))
    return scene, (np.array([[0.3, 1.4, 5.0]]), np.array([[0.0, -0.2, -1.0]]))


@jax.custom_jvp
def _sum_with_a_wrong_derivative(image):
    return jnp.sum(image)


@_sum_with_a_wrong_derivative.defjvp
def _wrong(primals, tangents):
    return jnp.sum(primals[0]), 1.001 * jnp.sum(tangents[0])  # 0.1% off


def test_check_gradients_passes_an_error_that_falls_as_h2_and_fails_one_that_stays(x64):
    """A large step's difference is off by c h^2 from a right derivative: the check extrapolates
    pairs of steps (Richardson) instead of failing it; a derivative 0.1% off stays 0.1% off as
    the step shrinks, and fails without being taken for an edge. A single leaf is a `where`."""
    scene, rays = _refracting_ray_scene()
    where = lambda s: s.objects[1].material.index
    steps = (3e-2, 3e-3, 3e-4)
    (right,) = rt.check_gradients(scene, where, rays=rays, depth=3, steps=steps)
    assert right.errors[0] > right.rtol, str(right)  # the plain rule failed this one
    assert right.errors[0] / right.errors[1] > 50, str(right)  # ~ (h1 / h2)^2 = 100
    assert right.passed and not right.step_dependent, str(right)
    assert right.parameter == ".objects[1].material.index"
    (wrong,) = rt.check_gradients(
        scene, where, rays=rays, depth=3, steps=steps, loss=_sum_with_a_wrong_derivative
    )
    assert not wrong.passed and not wrong.step_dependent, str(wrong)
    assert abs(wrong.error - 1e-3) < 2e-4, str(wrong)
    with pytest.raises(ValueError, match="steps must be distinct and > 0"):
        rt.check_gradients(scene, where, rays=rays, steps=(1e-3, 1e-3))
