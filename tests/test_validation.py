"""Bad input is refused when the scene is built, naming the object and field."""

import math

import numpy as np
import pytest

import raytrace_jax as rt


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: rt.Sphere(center=(0, 0, 0), radius=-1.0), "Sphere.radius"),
        (lambda: rt.Sphere(center=(0, 0, 0), radius=0.0), "Sphere.radius"),
        (lambda: rt.Box(center=(0, 0, 0), size=(1, 0, 1)), "Box.size"),
        (lambda: rt.Material(diffuse=(0.1, math.nan, 0.2)), "Material.diffuse"),
        (lambda: rt.Material(reflective=math.inf), "Material.reflective"),
        (lambda: rt.Material(index=0.0), "Material.index"),
        (lambda: rt.Material(index=-1.5), "Material.index"),
        (lambda: rt.Sphere(transform=np.diag([1.0, 0.0, 1.0, 1.0])), "singular"),
        (lambda: rt.Box(transform=np.full((4, 4), np.nan)), "Box.transform"),
        (lambda: rt.Cone(height=-1.0), "Cone.height"),
        (lambda: rt.Cone(bottom_radius=-0.5), "Cone.bottom_radius"),
        (lambda: rt.Cone(normal="skeleton"), "Cone.normal"),
        (
            lambda: rt.TriangleMesh(
                np.eye(3), [[0, 1, 2]], vertex_materials=rt.Material.stack([rt.Material()] * 2)
            ),
            "vertex_materials",
        ),
        (lambda: rt.PointLight((0, 0, 0), 1.0, constant=0, linear=0, quadratic=0), "attenuation"),
        (lambda: rt.PointLight((0, math.nan, 0)), "PointLight.position"),
        (lambda: rt.DirectionalLight((0, 0, 0)), "non-zero"),
        (lambda: rt.TriangleMesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]]), "out of range"),
        (lambda: rt.TriangleMesh(np.zeros((0, 3)), [[0, 1, 2]]), "vertices"),
    ],
)
def test_bad_input_raises_at_construction(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_bad_scene_members():
    cam = rt.Camera((0, 0, 0), width=4, height=4)
    with pytest.raises(ValueError, match="objects\\[1\\]"):
        rt.Scene(cam, (rt.Sphere(), "sphere"), ())
    with pytest.raises(ValueError, match="lights\\[0\\]"):
        rt.Scene(cam, (), (rt.Sphere(),))
    with pytest.raises(ValueError, match="Scene.ambient"):
        rt.Scene(cam, (), (), ambient=math.nan)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(depth=-1), "depth"),
        (dict(depth=1.5), "depth"),
        (dict(capacity=0.0), "capacity"),
        (dict(threshold=-1.0), "threshold"),
    ],
)
def test_bad_render_options(kwargs, message):
    scene = rt.Scene(
        rt.Camera((0, 0, 0), width=4, height=4), (rt.Sphere(center=(0, 0, -3), radius=1.0),), ()
    )
    with pytest.raises(ValueError, match=message):
        rt.render(scene, **kwargs)
