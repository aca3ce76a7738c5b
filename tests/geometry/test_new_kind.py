"""A primitive kind added outside the package: a final subclass of `rt.AbstractShape` defined here
renders, shadows and differentiates like the built-in kinds, without any change to the package."""

import re
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt
from raytrace_jax._programs import render_program
from raytrace_jax._scene import Features


# --8<-- [start:disc]
class Disc(rt.AbstractShape):
    """The disc of `radius` about the origin in the plane z = 0, facing +z."""

    material: rt.Material
    transform: jax.Array
    radius: jax.Array

    def __init__(self, radius=1.0, material=None, transform=None):
        self.material = rt.Material() if material is None else material
        self.transform = jnp.eye(4) if transform is None else jnp.asarray(transform, float)
        self.radius = jnp.asarray(radius, float)

    def params(self):
        return (self.radius,)

    def reach(self):
        return self.radius

    @staticmethod
    def candidates(params, o, d):
        (radius,) = params
        flat = d[2] == 0
        t = -o[2] / jnp.where(flat, 1.0, d[2])
        x, y = o[0] + t * d[0], o[1] + t * d[1]
        hit = ~flat & (x * x + y * y <= radius * radius)
        return jnp.where(hit, t, jnp.inf)[None], jnp.array([[0.0, 0.0, 1.0]], o.dtype)


# --8<-- [end:disc]


# an upright capped cylinder off the axis of a camera and a point light above it: both see only
# its top cap (they are within its radius), and its shadow on the floor is the cap's shadow
PLACEMENT = rt.translate(0.3, -0.2, 0.0) @ rt.scale(1.2)
MATERIAL = rt.Material(diffuse=(0.8, 0.5, 0.2), specular=0.3, shininess=20.0, ambient=0.1)


def _scene(top):
    floor = rt.Square(rt.Material(diffuse=0.6), rt.translate(0.0, 0.0, -1.0) @ rt.scale(12.0))
    camera = rt.Camera((0.1, 0.0, 6.0), look_at=(0.0, 0.0, 0.0), width=40, height=30)
    light = rt.PointLight((0.0, 0.1, 5.0), 1.0)
    return rt.Scene(camera, (floor, top), (light,), ambient=0.2)


def _cylinder(material=MATERIAL):
    return _scene(rt.Cylinder(material, PLACEMENT))


def _disc(material=MATERIAL):
    return _scene(Disc(1.0, material, PLACEMENT @ rt.translate(0.0, 0.0, 1.0)))


def test_a_kind_defined_outside_the_package_renders_as_the_shape_it_stands_for(x64):
    disc = np.asarray(rt.render(_disc(), depth=2))
    np.testing.assert_allclose(disc, np.asarray(rt.render(_cylinder(), depth=2)), atol=1e-9)
    np.testing.assert_allclose(np.asarray(jax.jit(rt.render)(_disc())), disc, atol=1e-12)
    brightness = disc.sum(-1)
    assert brightness[15, 20] > 0.1 and brightness[0, 0] > 0  # the cap and the floor are lit
    assert (brightness == 0).sum() >= 4  # the floor just beyond the cap lies in its shadow


@pytest.mark.slow  # 18-25 s on 2 cores: the default run stays under 8 minutes
def test_a_kind_defined_outside_the_package_has_the_gradients_of_the_shape_it_stands_for(x64):
    def object_gradient(scene):  # of the top object's leaves (the others' branches pruned)
        def loss(top):
            return jnp.sum(rt.render(eqx.tree_at(lambda s: s.objects[1], scene, top), depth=2) ** 2)

        return jax.grad(loss)(scene.objects[1])

    disc, cylinder = object_gradient(_disc()), object_gradient(_cylinder())
    assert np.all(np.asarray(disc.material.diffuse) > 0)
    np.testing.assert_allclose(disc.material.diffuse, cylinder.material.diffuse, rtol=1e-9)
    # moving the disc moves the cap: the hit points, their normals' light directions and the
    # shadow rays to the floor, through the kind's kernel and the hit's recompute
    moved_disc, moved_cylinder = disc.transform[:3, 3], cylinder.transform[:3, 3]
    assert np.abs(np.asarray(moved_disc)).max() > 1e-3
    np.testing.assert_allclose(moved_disc, moved_cylinder, rtol=1e-7, atol=1e-12)
    # the radius only moves the disc's outline (the image changes with it), and plain AD has no
    # boundary term (the kind defines no `margin` for gradients="edges"): its gradient is 0
    wider = eqx.tree_at(lambda s: s.objects[1].radius, _disc(), 1.2 * _disc().objects[1].radius)
    assert not np.allclose(np.asarray(rt.render(wider, depth=2)), rt.render(_disc(), depth=2))
    assert float(disc.radius) == 0.0


def test_kinds_of_one_name_or_two_corner_blending_kinds_are_refused():
    other_disc = type("Disc", (Disc,), {"__module__": "elsewhere"})
    objects = (Disc(1.0), other_disc(1.0))
    with pytest.raises(ValueError, match="two primitive kinds are named Disc"):
        rt.Scene(_scene(Disc()).camera, objects, ())
    blending = type("Blending", (Disc,), {"blends_corners": True})
    with pytest.raises(ValueError, match="at most one kind may blend corner values"):
        mesh = rt.TriangleMesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        rt.Scene(_scene(Disc()).camera, (mesh, blending(1.0)), ())


def test_values_of_a_new_kind_set_with_tree_at_keep_one_program(x64):
    """The kind's own value (its radius) and its material's, set with `eqx.tree_at`, change
    the image and compile nothing new."""
    a = _disc()
    assert Disc in Features.of(a).kinds
    first = np.asarray(rt.render(a))
    programs = render_program._cache_size()
    b = eqx.tree_at(lambda s: s.objects[1].material.diffuse, a, jnp.array([0.1, 0.2, 0.3]))
    c = eqx.tree_at(lambda s: s.objects[1].radius, a, 0.8 * a.objects[1].radius)
    for moved in (b, c):
        assert not np.allclose(np.asarray(rt.render(moved)), first)
    assert render_program._cache_size() == programs


def test_the_how_to_page_runs_as_written():
    page = Path(__file__).resolve().parents[2] / "docs" / "howto" / "new-shape.md"
    disc = Path(__file__).read_text().split("# --8<-- [start:disc]")[1].split("# --8<-- [end")[0]
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), re.S)
    ns = {}
    for block in blocks:
        exec(block.replace('--8<-- "tests/geometry/test_new_kind.py:disc"', disc), ns)
    image = np.asarray(ns["image"])
    assert image.shape == (64, 64, 3) and image[32, 32].sum() > 0 and image[0, 0].sum() == 0
    assert np.all(np.asarray(ns["grad"].objects[0].material.diffuse) > 0)
