"""Cylinders and cones: the side normal, and how open (uncapped) ones cast shadows."""

import numpy as np
import pytest
from helpers import one_ray

import raytrace_jax as rt


@pytest.mark.parametrize("normal, z_factor", [("gradient", 1.0), ("sbt", 2.0)])
def test_cone_side_normal(x64, normal, z_factor):
    # r(z) = 1 - z / 2: the ray along -x at height z meets the side at x = r(z), where the surface
    # gradient of x^2 + y^2 - r(z)^2 is (2 r, 0, 2 r k) ~ (1, 0, 0.5) with k = -1/2.
    cone = rt.Cone(height=2.0, bottom_radius=1.0, top_radius=0.0, normal=normal)
    z = 0.6
    t, n = rt.Cone.candidates(cone.params(), np.array([3.0, 0.0, z]), np.array([-1.0, 0.0, 0.0]))
    j = int(np.argmin(np.where(np.asarray(t) > 0, t, np.inf)))
    np.testing.assert_allclose(float(t[j]), 3.0 - (1.0 - z / 2), rtol=1e-12)
    expected = np.array([1.0, 0.0, 0.5 * z_factor])
    np.testing.assert_allclose(
        np.asarray(n[j]) / np.linalg.norm(n[j]), expected / np.linalg.norm(expected), rtol=1e-12
    )


def _tube_scene(conventions, light_towards):
    """An uncapped tube x^2 + y^2 = 1, z in [0, 4] (diffuse 0.5) and a floor square at x = -3
    facing +x, lit by a directional light travelling along `light_towards`."""
    tube = rt.Cylinder(rt.Material(diffuse=0.5), rt.scale(1.0, 1.0, 4.0), capped=False)
    floor = rt.Square(
        rt.Material(diffuse=0.25),
        rt.translate(-3.0, 0.0, 2.0) @ rt.rotate((0, 1, 0), np.pi / 2) @ rt.scale(10.0),
    )
    light = rt.DirectionalLight(light_towards, 1.0)
    cam = rt.Camera((0, 0, 10), look_at=(0, 0, 0), width=4, height=4)
    return rt.Scene(cam, (tube, floor), (light,), conventions=conventions)


@pytest.mark.parametrize("conventions", [rt.LECTURE, rt.UT2026], ids=["lecture", "ut2026"])
def test_open_tube_shadows(x64, conventions):
    ut = conventions is rt.UT2026
    # light from +x (travelling along -x): the inner wall at x = -1, seen from the axis, faces it
    # through the wall at x = +1
    scene = _tube_scene(conventions, (-1.0, 0.0, 0.0))
    inner = one_ray(scene, (0.0, 0.0, 2.0), (-1.0, 0.0, 0.0), depth=0)
    np.testing.assert_allclose(inner, 0.5 if ut else 0.0, atol=1e-12)
    # the floor behind the tube: its shadow ray crosses both walls
    floor = one_ray(scene, (-2.0, 0.0, 2.0), (-1.0, 0.0, 0.0), depth=0)
    np.testing.assert_allclose(floor, 0.25 if ut else 0.0, atol=1e-12)
    # the outer wall at x = +1 faces the light in both conventions
    outer = one_ray(scene, (3.0, 0.0, 2.0), (-1.0, 0.0, 0.0), depth=0)
    np.testing.assert_allclose(outer, 0.5, atol=1e-12)
    if ut:  # (the lecture's one-sided diffuse is 0 here whatever the shadow)
        # light from -x: the same inner point has the light behind its normal; two-sided diffuse
        # would light it, but the shadow ray starts inside the tube and is absorbed
        scene = _tube_scene(conventions, (1.0, 0.0, 0.0))
        inner = one_ray(scene, (0.0, 0.0, 2.0), (-1.0, 0.0, 0.0), depth=0)
        np.testing.assert_allclose(inner, 0.0, atol=1e-12)
