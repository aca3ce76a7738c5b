"""Every JAX transformation at default options: jit, eqx.filter_jit, vmap (over a stacked Scene
too), grad and their compositions of `render`, `render_batch` and `trace_rays`, with no buffer
overflow and no recompilation per call, on scenes whose traced coefficients spawn children."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import look_down_z
from showcase import showcase_scene

import raytrace_jax as rt
from raytrace_jax import _sizing
from raytrace_jax._programs import render_program

SIZE = (20, 16)


def _glass_scene(width=16, height=16):
    """A glass sphere filling most of the view over a floor: its primary hits spawn two
    children each, so the default buffer (1.0 of the primary rays) is too small."""
    glass = rt.Material(transmissive=0.9, reflective=0.1, specular=0.8, shininess=200, index=1.5)
    floor = rt.Material(diffuse=0.7, ambient=0.7)
    return rt.Scene(
        rt.Camera((0, 0.3, 2.2), look_at=(0, 0, 0), fov=60, width=width, height=height),
        (
            rt.Sphere(glass, center=(0, 0, 0), radius=1),
            rt.Box(floor, center=(0, -1.5, 0), size=(8, 0.2, 8)),
        ),
        (rt.PointLight((3, 4, 3), 1.0, constant=1.0, quadratic=0.01),),
        ambient=0.1,
    )


@pytest.fixture(autouse=True)
def fresh_capacity_memory():
    """Each test starts as a new process would: no capacity remembered from other renders."""
    saved = dict(_sizing.needed_capacity)
    _sizing.needed_capacity.clear()
    yield
    _sizing.needed_capacity.clear()
    _sizing.needed_capacity.update(saved)


def _compiled(scene):
    """`jax.jit(lambda s: rt.render(s))` compiled for `scene`: (program, its temporary bytes)."""
    program = jax.jit(lambda s: rt.render(s)).lower(scene).compile()
    return program, program.memory_analysis().temp_size_in_bytes


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
@pytest.mark.parametrize(
    "make, fits", [(lambda: showcase_scene(*SIZE), True), (_glass_scene, False)]
)
def test_jit_before_an_eager_render_traces_the_eager_program(x64, make, fits):
    """Under jit with no concrete render of the structure yet: no warning, and the eager
    program (the same memory, the same image) where the default buffer holds the scene's rays;
    where it does not (the glass), one clear error until a concrete render has grown it."""
    scene = make()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        before, before_bytes = _compiled(scene)
    if not fits:
        with pytest.raises(Exception, match="overflow under a transformation"):  # jax.jit: wrapped
            before(scene).block_until_ready()
    eager = rt.render(scene)
    after, after_bytes = _compiled(scene)
    np.testing.assert_allclose(after(scene), eager, rtol=0, atol=1e-12)
    np.testing.assert_allclose(eqx.filter_jit(lambda s: rt.render(s))(scene), eager, atol=1e-12)
    assert (after_bytes == before_bytes) == fits
    if fits:
        np.testing.assert_allclose(before(scene), eager, rtol=0, atol=1e-12)


def test_one_compile_for_a_structure_whatever_its_values(x64):
    """The second render of a structure and renders at other values (an eager sweep of the
    index, k_t and a position) run the program the first compiled."""
    scene = showcase_scene(19, 13)  # a size no other test renders: its program is new
    glass = lambda s: s.objects[3]
    changes = [
        (lambda s: glass(s).material.index, 1.2),
        (lambda s: glass(s).material.transmissive, jnp.full(3, 0.3)),
        (lambda s: s.lights[0].position, jnp.array([1.0, 6.0, 2.0])),
    ]
    before = render_program._cache_size()
    images = [rt.render(scene), rt.render(scene)]
    images += [rt.render(eqx.tree_at(where, scene, value)) for where, value in changes]
    assert render_program._cache_size() == before + 1
    np.testing.assert_array_equal(images[0], images[1])
    assert all(np.abs(np.asarray(a) - images[0]).max() > 1e-3 for a in images[2:])


def test_glass_needs_a_retry_and_jit_remembers_it(x64):
    scene = _glass_scene()
    eager = rt.render(scene)
    (needed,) = _sizing.needed_capacity.values()
    assert needed > 1.0  # retried: two children per primary hit
    np.testing.assert_allclose(jax.jit(rt.render)(scene), eager, rtol=0, atol=1e-12)


def test_zero_weight_children_never_overflow(x64):
    """Traced k_r and k_t (here all of the floor's and the diffuse sphere's are 0) spawn children
    of weight 0; they only fill spare slots, so the explicit default capacity holds under jit."""
    scene = showcase_scene(*SIZE)
    image = jax.jit(lambda s: rt.render(s, capacity=1.0))(scene)
    np.testing.assert_allclose(image, rt.render(scene, capacity=1.0), rtol=0, atol=1e-12)


def test_no_recompilation_per_call(x64):
    scene = showcase_scene(*SIZE)
    rt.render(scene)
    render = jax.jit(lambda s: rt.render(s))
    brighter = eqx.tree_at(lambda s: s.lights[0].color, scene, scene.lights[0].color * 1.5)
    a, b = render(scene), render(brighter)
    assert render._cache_size() == 1
    assert np.abs(np.asarray(b) - np.asarray(a)).max() > 0.01


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_vmap_over_a_stacked_scene_and_render_batch(x64):
    scenes = [
        eqx.tree_at(lambda s: s.objects[2].material.reflective, showcase_scene(*SIZE), k)
        for k in (jnp.full(3, 0.2), jnp.full(3, 0.9))
    ]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *scenes)
    one_by_one = [rt.render(scene, depth=2) for scene in scenes]  # sizes the buffer
    mapped = jax.vmap(lambda s: rt.render(s, depth=2))(stacked)
    batch = rt.render_batch(stacked, depth=2)
    for image, expected in zip(mapped, one_by_one):
        np.testing.assert_allclose(image, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch, mapped, rtol=0, atol=1e-12)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_grad_compositions_agree(x64):
    scene = _glass_scene(10, 10)
    where = lambda s: (s.objects[0].material.transmissive, s.objects[0].material.index)

    def loss(params):
        return jnp.sum(rt.render(eqx.tree_at(where, scene, params), depth=2) ** 2)

    params = where(scene)
    eager = jax.grad(loss)(params)
    jitted = jax.jit(jax.grad(loss))(params)
    outer = jax.grad(jax.jit(loss))(params)
    for g in (jitted, outer):
        for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(g)):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    assert np.all(np.isfinite(eager[0])) and abs(float(eager[1])) > 0


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_vmap_of_grad_and_trace_rays_under_jit(x64):
    scene = _glass_scene(8, 8)
    kt = lambda s: s.objects[0].material.transmissive

    def loss(k):
        return jnp.sum(rt.render(eqx.tree_at(kt, scene, jnp.full(3, k)), depth=2))

    ks = jnp.array([0.5, 0.9])
    one_by_one = jnp.stack([jax.grad(loss)(k) for k in ks])  # eager: sizes the buffer
    mapped = jax.vmap(jax.grad(loss))(ks)
    np.testing.assert_allclose(mapped, one_by_one, rtol=1e-10)
    o = np.array([[0.0, 0.3, 2.2], [0.5, 0.3, 2.2]])
    d = np.array([[0.0, -0.1, -1.0], [0.0, 0.0, -1.0]])
    eager = rt.trace_rays(scene, o, d, depth=2)
    np.testing.assert_allclose(jax.jit(lambda s: rt.trace_rays(s, o, d, depth=2))(scene), eager)


def test_gradient_of_a_zero_coefficient_sees_its_children(x64):
    """d(colour)/d(k_r) at k_r = 0 is the colour the mirror would reflect: the spare children of
    weight 0 are traced where the compacted buffer (here one slot) has room, so the derivative
    is not lost."""
    wall = rt.Square(rt.Material(emissive=(0.2, 0.5, 0.7)), rt.translate(0, 0, 3) @ rt.scale(50))
    mirror = rt.Square(rt.Material(diffuse=0.3), rt.scale(50))  # k_r = 0
    scene = rt.Scene(look_down_z(2, 2), (mirror, wall), (rt.DirectionalLight((0, 0, -1), 1.0),))
    kr = lambda s: s.objects[0].material.reflective
    grad = jax.jit(
        jax.grad(
            lambda k: jnp.sum(
                rt.trace_rays(eqx.tree_at(kr, scene, k), [[0, 0, 1]], [[0, 0, -1]], capacity=1.0)
            )
        )
    )(jnp.zeros(3))
    np.testing.assert_allclose(grad, [0.2, 0.5, 0.7], rtol=1e-12)


def test_empty_scene_renders_the_background(x64):
    scene = rt.Scene(look_down_z(5, 4), (), (rt.PointLight((0, 1, 0), 1.0),), background=0.25)
    for image in (rt.render(scene), jax.jit(rt.render)(scene)):
        np.testing.assert_array_equal(image, np.full((4, 5, 3), 0.25))


def test_absorbing_conventions_with_only_transmissive_meshes(x64):
    """UT 2026 (k_t^length shadow walk) with meshes as the only transmissive objects."""
    glass = rt.Material(transmissive=0.5, diffuse=0.2)
    tri = rt.TriangleMesh([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], [[0, 1, 2]], material=glass)
    floor = rt.Box(rt.Material(diffuse=0.7), center=(0, 0, -2), size=(10, 10, 0.2))
    light = rt.PointLight((0, 0, 3), 1.0, constant=1.0, quadratic=0.0)
    scene = rt.Scene(look_down_z(6, 6), (tri, floor), (light,), conventions=rt.UT2026)
    image = np.asarray(rt.render(scene, depth=2))
    assert np.all(np.isfinite(image)) and image.max() > 0
