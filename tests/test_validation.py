"""Bad input is refused when the scene is built, naming the object and field."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt
from raytrace_jax import _validate
from raytrace_jax._scene import Features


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


def _glass():
    glass = rt.Sphere(rt.Material(transmissive=0.9, index=1.5), radius=1.0)
    floor = rt.Box(rt.Material(diffuse=0.7), center=(0, -1.5, 0), size=(8, 0.2, 8))
    cam = rt.Camera((0, 0, 5), width=4, height=4)
    return rt.Scene(cam, (floor, glass), (rt.PointLight((0, 3, 3), 1.0),))


@pytest.mark.parametrize(
    "where, value, message",
    [
        (
            lambda s: s.objects[1].material.index,
            -1.0,
            r"Scene\.objects\[1\]\.material\.index must be finite and > 0",
        ),
        (lambda s: s.objects[1].material.index, float("nan"), r"objects\[1\]\.material\.index"),
        (
            lambda s: s.objects[0].material.diffuse,
            jnp.full(3, jnp.inf),
            r"objects\[0\]\.material\.diffuse must be finite",
        ),
        (lambda s: s.lights[0].quadratic, -0.5, r"lights\[0\]\.quadratic must be finite and >= 0"),
        (
            lambda s: s.objects[0].material.diffuse,
            [0.5, 0.5],
            r"objects\[0\]\.material\.diffuse must have shape \(3,\) or \(\), got \(2,\)",
        ),
        (
            lambda s: s.objects[0].transform,
            np.eye(3),
            r"objects\[0\]\.transform must have shape \(4, 4\), got \(3, 3\)",
        ),
        (
            lambda s: s.camera.position,
            jnp.zeros(2),
            r"Scene\.camera\.position must have shape \(3,\)",
        ),
    ],
)
def test_values_set_around_the_constructors_are_refused_by_path(where, value, message):
    scene = eqx.tree_at(
        where, _glass(), np.asarray(value, jnp.result_type(float))
    )  # NumPy: jax_debug_nans
    with pytest.raises(ValueError, match=message):
        rt.render(scene, depth=1)
    with pytest.raises(ValueError, match=message):
        rt.trace_rays(scene, [[0, 0, 5]], [[0, 0, -1]], depth=1)


@pytest.mark.parametrize(
    "value", [0.0, -1.0, float("nan"), 0, np.array(0), np.float64(-2.0), jnp.asarray(0)]
)
def test_plain_numbers_and_ints_set_by_tree_at_are_checked(value):
    scene = eqx.tree_at(lambda s: s.objects[1].material.index, _glass(), value)
    with pytest.raises(
        ValueError, match=r"Scene\.objects\[1\]\.material\.index must be finite and > 0, got"
    ):
        rt.render(scene, depth=1)


@pytest.mark.parametrize(
    "where, value, message",
    [
        (
            lambda s: s.camera.fov,
            180.0,
            r"Scene\.camera\.fov must be finite and in \(0, 180\), got 180",
        ),
        (
            lambda s: s.lights[0].constant,
            -1,
            r"Scene\.lights\[0\]\.constant must be finite and >= 0",
        ),
        (
            lambda s: s.objects[1].material.index,
            "glass",
            r"index must be a number or an array of numbers",
        ),
    ],
)
def test_bounds_and_kinds_of_values_set_by_tree_at(where, value, message):
    camera = rt.Camera((0, 0, 5), fov=45.0, width=4, height=4)
    scene = eqx.tree_at(where, eqx.tree_at(lambda s: s.camera, _glass(), camera), value)
    with pytest.raises(ValueError, match=message):
        rt.render(scene, depth=1)


def test_a_spot_light_cone_set_by_tree_at_is_checked():
    scene = _glass()
    spot = rt.SpotLight((0, 3, 3), direction=(0, -1, -1), angle=30.0)
    scene = eqx.tree_at(lambda s: s.lights, scene, (spot,))
    bad = eqx.tree_at(lambda s: s.lights[0].angle, scene, 200.0)
    with pytest.raises(ValueError, match=r"lights\[0\]\.angle must be finite and in \(0, 180\]"):
        rt.render(bad, depth=1)


@pytest.mark.parametrize("value", [0.5, [0.5, 0.5, 0.5], np.float32(0.5), 1])
def test_scalars_and_lists_set_by_tree_at_render_as_the_constructor_makes_them(value):
    scene = _glass()
    built = eqx.tree_at(
        lambda s: s.objects[1].material,
        scene,
        rt.Material(transmissive=0.9, index=1.5, reflective=value),
    )
    set_ = eqx.tree_at(lambda s: s.objects[1].material.reflective, scene, value)
    np.testing.assert_array_equal(rt.render(set_, depth=2), rt.render(built, depth=2))


@pytest.mark.parametrize("jit", [eqx.filter_jit, jax.jit])
def test_under_jit_a_traced_bad_value_is_named_on_a_line_of_its_own(jit):
    """eqx.filter_jit surfaces the message as an EquinoxRuntimeError; under jax.jit it is the
    last line of the runtime error's callback traceback."""
    scene = _glass()
    rt.render(scene, depth=1)  # sizes the ray buffer
    bad = eqx.tree_at(lambda s: s.objects[1].material.index, scene, jnp.asarray(-1.0))
    with pytest.raises((eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError)) as info:
        jit(lambda s: rt.render(s, depth=1))(bad)
    message = "Scene.objects[1].material.index must be finite and > 0"
    assert any(line.endswith(f"RuntimeError: {message}") for line in str(info.value).splitlines())


def test_traced_bad_values_raise_in_the_program():
    scene = _glass()
    rt.render(scene, depth=1)  # sizes the ray buffer
    index = lambda s: s.objects[1].material.index
    render = jax.jit(lambda k: rt.render(eqx.tree_at(index, scene, k), depth=1))
    assert np.all(np.isfinite(np.asarray(render(jnp.asarray(1.3)))))
    with pytest.raises(Exception, match=r"objects\[1\]\.material\.index must be finite and > 0"):
        jax.block_until_ready(render(jnp.asarray(-1.0)))


def test_traced_bad_values_raise_through_every_entry_point():
    # the checks ride on each entry point's outputs: trace_rays reads no camera, replay and
    # render_batch check the scenes they are given
    scene = _glass()
    index = lambda s: s.objects[1].material.index
    with_index = lambda k: eqx.tree_at(index, scene, k)
    message = r"objects\[1\]\.material\.index must be finite and > 0"
    paths = rt.search(scene, depth=0)
    calls = {
        "trace_rays": lambda k: rt.trace_rays(
            with_index(k), [[0, 0, 5]], [[0, 0, -1]], depth=0, capacity=1.0
        ),
        "search": lambda k: rt.search(with_index(k), depth=0, capacity=1.0).record,
        "replay": lambda k: rt.replay(with_index(k), paths),
        "render_batch": lambda k: rt.render_batch([scene, with_index(k)], depth=0, capacity=1.0),
    }
    for name, call in calls.items():
        jitted = jax.jit(call)
        jax.block_until_ready(jitted(jnp.asarray(1.3)))
        with pytest.raises(Exception, match=message):
            jax.block_until_ready(jitted(jnp.asarray(-1.0)))


def test_the_checks_of_traced_leaves_branch_over_the_outputs_not_the_leaves():
    # a branch carrying every traced leaf (10 per sphere, 500) doubled the compile of many
    # objects; the tracer's branches carry the stacked tables (a few leaves a kind)
    from helpers import equations

    spheres = tuple(
        rt.Sphere(rt.Material(diffuse=0.5), center=(i, 0, 0), radius=0.3) for i in range(50)
    )
    scene = rt.Scene(rt.Camera((0, 0, 9), width=4, height=4), spheres, (rt.PointLight((0, 3, 3)),))
    rt.render(scene, depth=1)
    jaxpr = jax.make_jaxpr(lambda s: rt.render(s, depth=1))(scene).jaxpr
    branches = [e for e in equations(jaxpr) if e.primitive.name == "cond"]
    assert branches and max(len(e.invars) for e in branches) < len(spheres)


def test_objects_that_passed_are_not_checked_again_and_a_changed_one_is(monkeypatch):
    """The objects and lights of a scene checked before (frozen: JAX arrays only) are not walked
    again; one changed around its constructor is a new object, checked and featured anew."""
    scene = _glass()
    checked = []
    check = _validate._check_concrete
    monkeypatch.setattr(
        _validate, "_check_concrete", lambda leaf, *a: checked.append(leaf.path) or check(leaf, *a)
    )
    _validate.checked_scene(scene)
    assert any("objects[1]" in w for w in checked) and any("lights[0]" in w for w in checked)
    checked.clear()
    _validate.checked_scene(scene)
    assert checked and not any("objects" in w or "lights" in w for w in checked)  # the camera's
    bad = eqx.tree_at(lambda s: s.objects[1].material.index, scene, jnp.asarray(-1.0))
    with pytest.raises(ValueError, match=r"objects\[1\]\.material\.index must be finite and > 0"):
        _validate.checked_scene(bad)
    assert Features.of(scene).may_reflect == (False, False)
    mirror = eqx.tree_at(lambda s: s.objects[0].material.reflective, scene, jnp.full(3, 0.5))
    assert Features.of(mirror).may_reflect == (True, False)
    assert Features.of(scene).may_reflect == (False, False)


def test_an_image_beyond_what_the_ray_buffers_index_is_refused_before_tracing():
    scene = eqx.tree_at(
        lambda s: s.camera, _glass(), rt.Camera((0, 0, 5), width=20000, height=20000)
    )
    with pytest.raises(ValueError, match=r"20000 x 20000 pixels x 1 spp is 400,000,000 rays"):
        rt.render(scene, depth=1)


def test_numpy_floats_set_by_tree_at_run_the_constructed_scenes_program():
    """A NumPy float64 (as np.linspace gives) becomes the default float dtype, so the scene
    keys the ray buffer remembered for the constructed scene; the objects whose leaves did not
    change keep their identity (what is remembered of them)."""
    from raytrace_jax._tracer import remembered_capacity

    scene = _glass()
    rt.render(scene, depth=1)
    swept = eqx.tree_at(lambda s: s.objects[1].material.index, scene, np.float64(1.6))
    assert remembered_capacity(swept, depth=1) == remembered_capacity(scene, depth=1) is not None
    checked = _validate.checked_scene(swept)[0]
    assert checked.objects[1].material.index.dtype == jnp.result_type(float)
    assert checked.objects[0] is swept.objects[0] and checked.lights[0] is swept.lights[0]


def test_a_point_like_area_light_of_radius_zero_passes_as_its_constructor_lets_it():
    scene = eqx.tree_at(lambda s: s.lights, _glass(), (rt.SphereLight((0, 3, 3), 0.0),))
    _validate.checked_scene(scene)
    with pytest.raises(ValueError, match=r"lights\[0\]\.radius must be finite and >= 0"):
        _validate.checked_scene(eqx.tree_at(lambda s: s.lights[0].radius, scene, -1.0))
