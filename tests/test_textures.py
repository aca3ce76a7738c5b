"""Texture maps: the bilinear lookup, each primitive's uv (a ramp texture shows uv itself), the
gradient in the texels, `.ray` maps read from files the tests write, and the program."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import jaxpr_scopes

import raytrace_jax as rt
from raytrace_jax._programs import trace
from raytrace_jax._scene import Features

RAMP = 9  # texels per side of the ramp textures


def _ramp(axis: int) -> rt.Texture:
    """A texture whose bilinear value at uv is uv[axis], in every channel (linear in the texel
    index, which bilinear interpolation reproduces exactly)."""
    u = np.linspace(0.0, 1.0, RAMP)
    texels = (
        np.broadcast_to(u[None, :], (RAMP, RAMP))
        if axis == 0
        else np.broadcast_to(u[::-1, None], (RAMP, RAMP))
    )
    return rt.Texture(np.repeat(texels[..., None], 3, axis=-1))


def test_lookup_is_bilinear_between_texel_centres(x64):
    texels = np.arange(2 * 3 * 1, dtype=float).reshape(2, 3, 1)  # rows top to bottom
    t = rt.Texture(texels)
    uv = jnp.array([[0.0, 1.0], [1.0, 1.0], [0.0, 0.0], [0.5, 0.5], [0.25, 0.0], [-1.0, 2.0]])
    expected = [0.0, 2.0, 3.0, (1.0 + 4.0) / 2, 3.5, 0.0]  # uv (0, 1): the top-left centre
    np.testing.assert_allclose(t.lookup(uv)[:, 0], expected, rtol=1e-14)
    # d(value)/d(texels) are the bilinear weights, summing to 1
    grad = jax.grad(lambda x: rt.Texture(x).lookup(jnp.array([[0.3, 0.6]]))[0, 0])(
        jnp.asarray(texels)
    )
    np.testing.assert_allclose(np.sum(grad), 1.0, rtol=1e-14)
    assert np.count_nonzero(grad) == 4


def test_scalar_fields_take_the_luminance(x64):
    t = rt.Texture(np.full((2, 2, 3), [0.2, 0.4, 0.6]))
    np.testing.assert_allclose(
        t.value(jnp.zeros((1, 2)), rgb=False), 0.299 * 0.2 + 0.587 * 0.4 + 0.114 * 0.6
    )


def _seen(obj, origins, directions):
    cam = rt.Camera((0, 0, 5), width=4, height=4)
    scene = rt.Scene(cam, (obj,), ())
    return np.asarray(rt.trace_rays(scene, origins, directions, depth=0))[:, 0]


def _down_z(xy, z0=5.0):
    xy = np.asarray(xy, float)
    return np.column_stack([xy, np.full(len(xy), z0)]), np.tile([0.0, 0.0, -1.0], (len(xy), 1))


@pytest.mark.parametrize("axis", [0, 1])
def test_square_uv_is_the_formats(x64, axis):
    xy = [[-0.4, -0.3], [0.0, 0.0], [0.45, 0.2], [0.1, -0.49]]
    seen = _seen(rt.Square(rt.Material(emissive=_ramp(axis))), *_down_z(xy))
    np.testing.assert_allclose(seen, np.asarray(xy)[:, axis] + 0.5, rtol=1e-12)


def test_sphere_uv_is_longitude_and_latitude(x64):
    xy = np.array([[0.3, 0.2], [-0.5, 0.1], [-0.2, -0.6], [0.05, 0.7]])
    p = np.column_stack([xy, np.sqrt(1 - np.sum(xy**2, axis=1))])  # where the rays hit
    u = 0.5 + np.arctan2(p[:, 1], p[:, 0]) / (2 * np.pi)
    v = 0.5 + np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])) / np.pi
    for axis, expected in ((0, u), (1, v)):
        seen = _seen(rt.Sphere(rt.Material(emissive=_ramp(axis))), *_down_z(xy))
        np.testing.assert_allclose(seen, expected, rtol=1e-12)


def test_box_uv_is_the_skeletons_face_chart(x64):
    """The +z face (axis 2, others x < y): (0.5 + x, 0.5 + y); the -x face seen along +x:
    (0.5 - y, 0.5 + z)."""
    xy = [[-0.3, 0.2], [0.1, -0.4]]
    box = lambda axis: rt.Box(rt.Material(emissive=_ramp(axis)))
    for axis in (0, 1):
        np.testing.assert_allclose(
            _seen(box(axis), *_down_z(xy)), np.asarray(xy)[:, axis] + 0.5, rtol=1e-12
        )
    yz = np.array([[0.2, 0.1], [-0.3, 0.4]])
    origins = np.column_stack([np.full(2, -5.0), yz])
    directions = np.tile([1.0, 0.0, 0.0], (2, 1))
    np.testing.assert_allclose(_seen(box(0), origins, directions), 0.5 - yz[:, 0], rtol=1e-12)
    np.testing.assert_allclose(_seen(box(1), origins, directions), 0.5 + yz[:, 1], rtol=1e-12)


def test_cylinder_and_cone_uv_run_around_and_along_the_axis(x64):
    """Seen from +y towards the axis: the side point (0, r(z), z) has u = 1/2 + 1/4 and v = z / h."""
    zs = np.array([0.2, 0.5, 0.8])
    origins = np.column_stack([np.zeros(3), np.full(3, 5.0), zs])
    directions = np.tile([0.0, -1.0, 0.0], (3, 1))
    for kind, height in ((rt.Cylinder, 1.0), (rt.Cone, 2.0)):
        obj = lambda axis: (
            rt.Cylinder(rt.Material(emissive=_ramp(axis)))
            if kind is rt.Cylinder
            else rt.Cone(
                rt.Material(emissive=_ramp(axis)), height=2.0, bottom_radius=1.0, top_radius=0.5
            )
        )
        np.testing.assert_allclose(_seen(obj(0), origins, directions), 0.75, rtol=1e-12)
        np.testing.assert_allclose(_seen(obj(1), origins, directions), zs / height, rtol=1e-12)


def test_mesh_uv_is_blended_from_its_vertices(x64):
    vertices = [[-1, -1, 0], [1, -1, 0], [0, 1, 0]]
    uv = [[0.1, 0.2], [0.9, 0.3], [0.5, 0.8]]
    xy = np.array([[0.0, 0.0], [0.3, -0.5]])
    for axis in (0, 1):
        mesh = rt.TriangleMesh(
            vertices, [[0, 1, 2]], material=rt.Material(emissive=_ramp(axis)), uv=uv
        )
        # barycentrics of (x, y) in the triangle, by solving the 2x2 system
        a, b, c = np.asarray(vertices, float)[:, :2]
        lam = np.linalg.solve(np.column_stack([b - a, c - a]), (xy - a).T).T
        bary = np.column_stack([1 - lam.sum(1), lam])
        expected = bary @ np.asarray(uv)[:, axis]
        np.testing.assert_allclose(_seen(mesh, *_down_z(xy)), expected, rtol=1e-12)


def test_texels_get_exact_gradients_for_fitting(x64):
    """A diffuse map under a light: d(image sum)/d(texels) from AD equals central differences
    (the image is linear in the texels)."""
    rng = np.random.default_rng(0)
    texels = jnp.asarray(rng.uniform(0.2, 0.8, (4, 4, 3)))
    floor = rt.Square(rt.Material(diffuse=rt.Texture(texels)), rt.scale(2.0))
    cam = rt.Camera((0, 0, 3), width=8, height=8)
    scene = rt.Scene(cam, (floor,), (rt.PointLight((0.3, 0.2, 2.0), 3.0),))
    loss = lambda x: jnp.sum(
        rt.render(eqx.tree_at(lambda s: s.objects[0].material.diffuse.texels, scene, x), depth=0)
        ** 2
    )
    grad = jax.grad(loss)(texels)
    for index in [(0, 0, 0), (1, 2, 1), (3, 3, 2)]:
        e = jnp.zeros_like(texels).at[index].set(1e-6)
        fd = (loss(texels + e) - loss(texels - e)) / 2e-6
        np.testing.assert_allclose(grad[index], fd, rtol=1e-7, atol=1e-12)
    assert np.all(np.abs(np.asarray(grad)) > 0)  # every texel is seen


def test_program_has_texture_code_only_where_a_field_is_mapped():
    cam = rt.Camera((0, 0, 5), width=4, height=4)
    o, d, pix = cam.primary_rays()

    def names(material):
        scene = rt.Scene(cam, (rt.Sphere(material),), (rt.PointLight((2, 3, 4), 1.0),))
        options = dict(features=Features.of(scene), depth=0, capacity=1.0, threshold=0.0)
        fn = lambda s: trace(s, o, d, pix, None, 16, **options)
        return jaxpr_scopes(jax.make_jaxpr(fn)(scene).jaxpr)

    assert "texture" not in names(rt.Material(diffuse=0.5))
    assert "texture" in names(rt.Material(diffuse=_ramp(0)))


RAY = """SBT-raytracer 1.0
camera {{ position = (0, 0, 3); viewdir = (0, 0, -1); }}
directional_light {{ direction = (0, 0, -1); color = (1, 1, 1); }}
square {{ material = {{ {field} }} }}
"""


def _write_texture(path, value):
    rt.write_image(path, np.broadcast_to(np.asarray(value, np.float32), (4, 4, 3)), encoding="raw")


def test_ray_file_maps_are_read_relative_to_the_scene(tmp_path):
    _write_texture(tmp_path / "grey.png", 0.6)
    (tmp_path / "scene.ray").write_text(
        RAY.format(field='diffuse = map("grey.png"); shininess = "grey.png"; specular = 0.1;')
    )
    scene = rt.load_scene(tmp_path / "scene.ray", width=8)
    material = scene.objects[0].material
    assert isinstance(material.diffuse, rt.Texture) and isinstance(material.shininess, rt.Texture)
    np.testing.assert_allclose(material.diffuse.texels, 0.6, atol=1 / 255)  # raw 8-bit
    np.testing.assert_allclose(material.shininess.texels, 0.6 * 128, atol=128 / 255)
    image = np.asarray(rt.render(scene, depth=0))
    assert np.all(np.isfinite(image)) and image.max() > 0


@pytest.mark.parametrize(
    "field, message",
    [
        (
            'diffuse = map("missing.png");',
            r'scene.ray:4:\d+: material diffuse = map\("missing.png"\): texture file .*missing.png not found',
        ),
        ('diffuse = map("bad.png");', r"scene.ray:4:\d+: material diffuse = map\(\"bad.png\"\): "),
        ('diffuse = map("grey.png";', r"scene.ray:4:\d+: expected '\)' to close map"),
    ],
)
def test_bad_maps_name_the_file_and_line(tmp_path, field, message):
    _write_texture(tmp_path / "grey.png", 0.5)
    (tmp_path / "bad.png").write_text("not an image")
    (tmp_path / "scene.ray").write_text(RAY.format(field=field))
    with pytest.raises(rt.SceneError, match=message):
        rt.load_scene(tmp_path / "scene.ray", width=8)


def test_bad_textures_are_refused():
    with pytest.raises(ValueError, match=r"Texture.texels must have shape"):
        rt.Texture(np.zeros((4, 4, 2)))
    with pytest.raises(ValueError, match="Texture.texels must be finite"):
        rt.Texture(np.full((2, 2, 3), np.nan))
    with pytest.raises(ValueError, match=r"TriangleMesh.uv must have shape \(3, 2\)"):
        rt.TriangleMesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], uv=[[0, 0]])


def test_math_guard_for_uv_at_the_poles(x64):
    """The sphere's u is atan2(y, x): at a pole (x = y = 0) its gradient stays finite."""
    sphere = rt.Sphere(rt.Material(emissive=_ramp(0)))
    cam = rt.Camera((0, 0, 5), width=4, height=4)

    def seen(c):
        scene = rt.Scene(
            cam, (eqx.tree_at(lambda s: s.transform, sphere, sphere.transform.at[0, 3].set(c)),), ()
        )
        return rt.trace_rays(
            scene, np.array([[0.0, 0.0, 5.0]]), np.array([[0.0, 0.0, -1.0]]), depth=0
        )[0, 0]

    value, grad = jax.value_and_grad(seen)(0.0)
    assert np.isfinite(value) and np.isfinite(grad)
    assert math.isfinite(float(seen(1e-9)))


def test_fit_recovers_a_texture_by_its_field_name():
    """`rt.fit(..., ["objects[0].emissive"])` fits a mapped field's texels (bounded in [0, 1])."""
    true = np.array([[0.2, 0.7], [0.9, 0.4]])
    square = lambda t: rt.Square(rt.Material(emissive=rt.Texture(t)), rt.scale(2.0))
    cam = rt.Camera((0, 0, 1.2), fov=60, width=8, height=8)
    target = rt.render(rt.Scene(cam, (square(true),), ()), depth=0)
    start = rt.Scene(cam, (square(np.full((2, 2), 0.5)),), ())
    result = rt.fit(start, target, ["objects[0].emissive"], depth=0)
    assert result.converged, result.message
    np.testing.assert_allclose(result.values["objects[0].emissive"][..., 0], true, atol=1e-4)
