"""Hard numerical cases: images and gradients stay finite, and match finite differences where the
pixel is smooth in the parameter (float64)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt


def _finite_everything(scene, rays=None, depth=3, gradients="plain"):
    """Image and the gradient of its sum with respect to every float leaf: all finite."""

    def loss(s):
        if rays is None:
            out = rt.render(s, depth=depth, gradients=gradients)
        else:
            out = rt.trace_rays(s, *rays, depth=depth)
        return jnp.sum(out), out

    (value, out), grads = eqx.filter_value_and_grad(loss, has_aux=True)(scene)
    assert np.all(np.isfinite(np.asarray(out)))
    for g in jax.tree.leaves(eqx.filter(grads, eqx.is_inexact_array)):
        assert np.all(np.isfinite(np.asarray(g)))
    return np.asarray(out), grads


def _assert_matches_fd(scene, where, rays, depth=3, tol=1e-5, steps=(1e-4, 1e-5, 1e-6)):
    # every step must agree; h = 1e-3 is left out: its central difference is off by the O(h^2)
    # truncation (5e-5 relative on the index of a glass sphere, falling 100x per 10x step)
    for check in rt.check_gradients(scene, where, rays=rays, depth=depth, rtol=tol, steps=steps):
        assert check.passed or abs(check.ad - check.fd) < 1e-9, str(check)


def _lit_floor(*extra, background=0.0, conventions=rt.LECTURE):
    floor = rt.Square(
        rt.Material(diffuse=(0.8, 0.6, 0.4), ambient=0.2),
        rt.translate(0, -2, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(40),
    )
    light = rt.PointLight((1.0, 4.0, 2.0), 1.0, constant=1.0, quadratic=0.02)
    cam = rt.Camera((0, 0, 5), look_at=(0, -0.5, 0), width=6, height=6)
    return rt.Scene(
        cam, (floor, *extra), (light,), ambient=0.1, background=background, conventions=conventions
    )


def _glass(index, center=(0.0, 0.0, 0.0), radius=1.0, kt=0.9):
    return rt.Sphere(
        rt.Material(transmissive=kt, reflective=0.1, specular=0.5, shininess=50, index=index),
        center=center,
        radius=radius,
    )


def _ray(o, d):
    d = np.asarray(d, float)
    return (np.asarray([o], float), np.asarray([d / np.linalg.norm(d)]))


INDEX = lambda s: s.objects[1].material.index  # noqa: E731
KT = lambda s: s.objects[1].material.transmissive  # noqa: E731


@pytest.mark.slow
@pytest.mark.parametrize("index", [1.0, 0.7, 10.0, 1.0001])
def test_index_extremes_match_finite_differences_slow(x64, index):
    test_index_extremes_match_finite_differences(x64, index)


@pytest.mark.slow  # tests/test_gradients.py checks an index gradient in the default run
@pytest.mark.parametrize("index", [1.5])
def test_index_extremes_match_finite_differences(x64, index):
    scene = _lit_floor(_glass(index))
    rays = _ray((0.05, 0.3, 5.0), (0.0, -0.12, -1.0))  # through the sphere onto the floor
    _finite_everything(scene, rays)
    _assert_matches_fd(scene, lambda s: (INDEX(s), KT(s)), rays)


@pytest.mark.slow
@pytest.mark.parametrize("delta", [-1e-7, 1e-7, 0.0])
def test_critical_angle_finite_and_smooth_in_kt(x64, delta):
    n = 1.5
    theta = math.asin(1 / n) + delta
    slab = rt.Box(rt.Material(transmissive=0.5, index=n), rt.scale(100.0, 1.0, 100.0))
    scene = _lit_floor(slab, background=(0.3, 0.5, 0.7))
    rays = _ray((0.0, 0.0, 0.0), (math.sin(theta), math.cos(theta), 0.0))
    _finite_everything(scene, rays)
    _assert_matches_fd(scene, lambda s: (KT(s),), rays)


@pytest.mark.slow
def test_grazing_and_tangent_rays(x64):
    sphere = rt.Sphere(
        rt.Material(
            diffuse=0.7, specular=0.5, shininess=20, reflective=0.5, transmissive=0.3, index=1.3
        ),
        center=(0, 0, 0),
        radius=1.0,
    )
    scene = _lit_floor(sphere)
    eps = 1e-9
    origins = np.array(
        [[1.0 - eps, 0.0, 5.0], [1.0, 0.0, 5.0], [1.0 + eps, 0.0, 5.0], [0.0, 1.0 - 1e-6, 5.0]]
    )
    dirs = np.tile([0.0, 0.0, -1.0], (4, 1))
    out, _ = _finite_everything(scene, (origins, dirs))
    # the exactly tangent ray (disc = 0) misses the sphere: it sees what it sees without it
    floor_only = rt.trace_rays(_lit_floor(), origins[1:2], dirs[1:2], depth=3)
    np.testing.assert_allclose(out[1], np.asarray(floor_only)[0], rtol=1e-12)


def test_ray_parallel_to_square_misses(x64):
    square = rt.Square(rt.Material(emissive=1.0), rt.scale(2.0))
    scene = _lit_floor(square)
    out, _ = _finite_everything(scene, _ray((-3.0, 0.0, 0.0), (1.0, 0.0, 0.0)))
    np.testing.assert_array_equal(out, 0.0)


PRIMITIVES = {
    "sphere": (rt.Sphere(rt.Material(emissive=1.0)), (0.0, 0.0, 1.0), (0.0, 0.0, 1.0)),
    "box": (rt.Box(rt.Material(emissive=1.0)), (0.0, 0.0, 0.5), (0.0, 0.3, 1.0)),
    "square": (rt.Square(rt.Material(emissive=1.0)), (0.1, 0.1, 0.0), (0.0, 0.2, 1.0)),
    "cylinder": (rt.Cylinder(rt.Material(emissive=1.0)), (1.0, 0.0, 0.5), (1.0, 0.1, 0.0)),
    "cone": (
        rt.Cone(rt.Material(emissive=1.0), bottom_radius=1.0, top_radius=0.5),
        (0.75, 0.0, 0.5),
        (1.0, 0.0, 0.2),
    ),
    "mesh": (
        rt.TriangleMesh(
            [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], material=rt.Material(emissive=1.0)
        ),
        (0.2, 0.2, 0.0),
        (0.0, 0.1, 1.0),
    ),
}


@pytest.mark.parametrize("kind", sorted(PRIMITIVES))
def test_rays_leaving_a_surface_do_not_hit_it(x64, kind):
    shape, origin, direction = PRIMITIVES[kind]
    scene = rt.Scene(rt.Camera((0, 0, 9), width=2, height=2), (shape,), (), background=0.25)
    out, _ = _finite_everything(scene, _ray(origin, direction))
    np.testing.assert_allclose(out, 0.25)  # straight to the background, no self-hit


@pytest.mark.slow
def test_nested_glass_air_bubble_and_camera_inside(x64):
    outer = _glass(1.5, radius=1.2)
    inner = _glass(1.33, radius=0.5)
    bubble = _glass(1.0 / 1.5, center=(0.0, 0.6, 0.0), radius=0.2)  # air inside glass
    scene = _lit_floor(outer, inner, bubble)
    _finite_everything(scene, _ray((0.03, 0.1, 5.0), (0.0, -0.1, -1.0)), depth=6)
    inside = rt.Scene(
        rt.Camera((0.0, 0.0, 0.0), viewdir=(0, -0.3, -1), width=6, height=6),
        scene.objects,
        scene.lights,
        scene.ambient,
    )
    _finite_everything(inside, depth=4)


@pytest.mark.slow
def test_coincident_surfaces_degenerate_triangles_zero_materials(x64):
    a = rt.Square(rt.Material(diffuse=0.5), rt.scale(3.0))
    b = rt.Square(rt.Material(diffuse=0.2, reflective=0.5), rt.scale(3.0))
    sliver = rt.TriangleMesh(
        [[0, 0, 1], [1, 0, 1], [2, 0, 1], [0, 1, 1], [1e-9, 1, 1]], [[0, 1, 2], [0, 3, 4]]
    )
    zero = rt.Sphere(rt.Material(), center=(0.5, 0.5, 0.5), radius=0.3)
    scene = _lit_floor(a, b, sliver, zero)
    _finite_everything(scene, depth=3)


@pytest.mark.parametrize("size", [1e-3, pytest.param(1e4, marks=pytest.mark.slow)])
def test_scene_scale_does_not_change_the_image(size):
    def world(s):
        glass = rt.Sphere(
            rt.Material(transmissive=0.8, reflective=0.2, index=1.4), center=(0, 0, 0), radius=s
        )
        ball = rt.Sphere(
            rt.Material(diffuse=(0.9, 0.3, 0.2), specular=0.4, shininess=30),
            center=(1.2 * s, -0.2 * s, -1.5 * s),
            radius=0.6 * s,
        )
        floor = rt.Box(rt.Material(diffuse=0.6), center=(0, -1.5 * s, 0), size=(10 * s, s, 10 * s))
        light = rt.PointLight((2 * s, 4 * s, 3 * s), 1.0, constant=1.0, quadratic=0.0)
        cam = rt.Camera((0, s, 5 * s), look_at=(0, -0.3 * s, 0), width=24, height=24)
        return rt.Scene(cam, (glass, ball, floor), (light,), ambient=0.1)

    unit = np.asarray(rt.render(world(1.0), depth=4))
    scaled = np.asarray(rt.render(world(size), depth=4))
    assert np.all(np.isfinite(scaled))
    assert np.mean(np.abs(unit - scaled) > 1e-2) < 0.01  # a few edge pixels may flip


@pytest.mark.slow
def test_depth_zero_and_threshold_masked_rays(x64):
    scene = _lit_floor(_glass(1.5))
    _finite_everything(scene, depth=0)

    def loss(s):
        return jnp.sum(rt.render(s, depth=4, threshold=0.5))

    grads = eqx.filter_grad(loss)(scene)
    kt_grad = grads.objects[1].material.transmissive
    assert np.all(np.isfinite(kt_grad))


def test_point_light_at_zero_distance_has_finite_attenuation_gradients():
    """Found by the property test: a point light at distance 0 from a shaded point, with a tiny
    constant term, made 1/(a + b d + c d^2) overflow in the backward pass (0 * inf = nan) though
    the forward clamps it to 1. Here the points at distance 0 are the padding of the ray buffer
    (capacity 2, a reflective floor: depth 1 runs on a padded buffer whose inactive rays sit at
    the origin, where the light is). The attenuation is now
    1/max(1, a + b d + c d^2)."""
    floor = rt.Box(rt.Material(diffuse=0.5, reflective=0.3), center=(0, -1.5, 0), size=(4, 1, 4))
    light = rt.PointLight((0, 0, 0), 1.0, constant=1.1754943508222875e-38, linear=0.0)
    cam = rt.Camera((0, 3, 0.01), look_at=(0, 0, 0), width=3, height=3)
    scene = rt.Scene(cam, (floor,), (light,))

    def loss(lit):
        lit_scene = eqx.tree_at(lambda s: s.lights, scene, (lit,))
        return jnp.sum(rt.render(lit_scene, depth=1, capacity=2.0))

    grads = jax.grad(loss)(light)
    for name in ("constant", "linear", "quadratic", "position"):
        assert np.all(np.isfinite(np.asarray(getattr(grads, name)))), name
    assert float(grads.quadratic) < 0  # the floor is lit through the attenuation


def _hard_images():
    """Scenes whose images (not single rays) hold the hard cases: nested glass with an air
    bubble, the camera inside glass, coincident squares, a degenerate triangle, an all-zero
    material, and glass of index 10 (total internal reflection everywhere near its rim)."""
    outer, inner = _glass(1.5, radius=1.2), _glass(1.33, radius=0.5)
    bubble = _glass(1.0 / 1.5, center=(0.0, 0.6, 0.0), radius=0.2)
    nested = _lit_floor(outer, inner, bubble)
    inside = rt.Scene(
        rt.Camera((0.0, 0.0, 0.0), viewdir=(0, -0.3, -1), width=6, height=6),
        nested.objects,
        nested.lights,
        nested.ambient,
    )
    a = rt.Square(rt.Material(diffuse=0.5), rt.scale(3.0))
    b = rt.Square(rt.Material(diffuse=0.2, reflective=0.5), rt.scale(3.0))
    sliver = rt.TriangleMesh(
        [[0, 0, 1], [1, 0, 1], [2, 0, 1], [0, 1, 1], [1e-9, 1, 1]], [[0, 1, 2], [0, 3, 4]]
    )
    zero = rt.Sphere(rt.Material(), center=(0.5, 0.5, 0.5), radius=0.3)
    return {
        "nested": nested,
        "inside": inside,
        "coincident": _lit_floor(a, b, sliver, zero),
        "index10": _lit_floor(_glass(10.0)),
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nested", "inside", "coincident", "index10"])
def test_hard_images_have_finite_edge_gradients(x64, name):
    """The NaN contract with the boundary term (`gradients="edges"`): image and gradients of
    every float leaf finite."""
    _finite_everything(_hard_images()[name], depth=4, gradients="edges")


def test_safe_div_below_a_tiny_divisor_falls_back_with_finite_gradients():
    """float32: 1e10 / 1e-30 overflows to inf; with `tiny` the quotient is the fallback there, and
    the gradient in both arguments is finite (0), while above `tiny` it is the plain quotient."""
    from raytrace_jax._math import safe_div

    eps = float(jnp.finfo(jnp.float32).eps)
    b = jnp.array([1e-30, 2.0], jnp.float32)
    assert np.isinf(np.asarray(safe_div(1e10, b))[0])  # a nonzero divisor divides without `tiny`
    np.testing.assert_array_equal(safe_div(1e10, b, tiny=eps), [0.0, 5e9])
    grads = jax.grad(lambda a, b: safe_div(a, b, tiny=eps).sum(), argnums=(0, 1))(1e10, b)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    np.testing.assert_allclose(grads[1], [0.0, -2.5e9])


def test_rays_nearly_along_an_axis_or_a_plane_have_finite_gradients():
    """float32: a ray along a cylinder's axis after a rotation (A = d_x^2 + d_y^2 of order
    1e-26), and rays nearly parallel to its caps' planes and to a box's slabs (a component of
    1e-22). A distance divided by so small a divisor has a gradient that overflows, and times
    the zero cotangent of a candidate not taken it is NaN; such a divisor counts as parallel."""
    lit = rt.Material(diffuse=0.6, ambient=0.2)
    scene = _lit_floor(rt.Cylinder(lit), rt.Box(lit, rt.translate(0.0, 0.0, 10.0)))
    o = np.asarray([[0.3, 0.2, -2.0], [-3.0, 0.2, 0.5], [-3.0, 0.1, 10.2]], np.float32)
    d = np.asarray([[1e-13, 1e-13, 1.0], [1.0, 0.0, 1e-22], [1.0, 1e-22, 1e-22]], np.float32)
    out, _ = _finite_everything(scene, (o, d))
    assert np.all(out > 0)  # each meets its shape, lit
