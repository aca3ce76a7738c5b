"""Batches of scenes (vmap) and sharding over devices: the same images and gradients as one by one.

The suite runs with four host CPU devices (`jax_num_cpu_devices` in conftest.py, the same as
`XLA_FLAGS=--xla_force_host_platform_device_count=4`).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from helpers import equations, jaxpr_scopes
from showcase import showcase_scene

import raytrace_jax as rt
from raytrace_jax.geometry import _group

DEPTH = 3
mirror_kr = lambda s: s.objects[2].material.reflective
eye = lambda s: s.camera.position


def _variants(factors, size=(20, 14)):
    """Showcase scenes with the mirror's k_r scaled and the eye moved: (scenes, base)."""
    base = showcase_scene(*size)
    scenes = [
        eqx.tree_at(
            lambda s: (mirror_kr(s), eye(s)),
            base,
            (mirror_kr(base) * f, eye(base) + jnp.array([f - 0.5, 0.0, 0.0])),
        )
        for f in factors
    ]
    return scenes, base


def test_four_devices_are_visible():
    assert len(jax.devices()) == 4


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_batch_equals_one_render_per_scene(x64):
    scenes, _ = _variants([0.2, 0.6, 1.0])
    batch = rt.render_batch(scenes, depth=DEPTH)
    assert batch.shape == (3, 14, 20, 3)
    for image, scene in zip(batch, scenes):
        np.testing.assert_allclose(image, rt.render(scene, depth=DEPTH), rtol=0, atol=1e-12)
    assert np.ptp(np.asarray(batch), axis=0).max() > 0.05  # the variants really differ


def test_vmap_of_render_equals_render_batch(x64):
    scenes, base = _variants([0.3, 0.9])

    def one(f):  # the buffer is not under test here: an explicit capacity, no sizing render
        scene = eqx.tree_at(mirror_kr, base, mirror_kr(base) * f)
        return rt.render(scene, depth=DEPTH, capacity=1.0)

    mapped = jax.vmap(one)(jnp.array([0.3, 0.9]))
    kr_only = [eqx.tree_at(mirror_kr, base, mirror_kr(base) * f) for f in (0.3, 0.9)]
    batch = rt.render_batch(kr_only, depth=DEPTH, capacity=1.0)
    np.testing.assert_allclose(mapped, batch, atol=1e-12)


@pytest.mark.slow  # 15 s on 2 cores: the default run stays under 8 minutes
def test_vmap_where_one_scene_has_no_reflected_rays_equals_each_scene_alone(x64):
    """A replayed step runs where any scene's chunk holds a ray (an unbatched test keeps it a
    branch under vmap): for a scene whose chunk is empty it must add nothing, to the image or to
    the gradient. Here the mirror's k_r is below the threshold in one scene (no level-1 ray)
    and above it in the other."""
    floor = rt.Square(
        rt.Material(diffuse=0.6),
        rt.translate(0, -1, 0) @ rt.rotate((1, 0, 0), -1.5708) @ rt.scale(6),
    )
    light = rt.PointLight((1.0, 3.0, 2.0), 1.0)
    cam = rt.Camera((0, 0.5, 4), look_at=(0, -0.3, 0), width=12, height=9)

    def image(k_r, diffuse):
        mirror = rt.Sphere(rt.Material(diffuse=diffuse, reflective=k_r), radius=0.8)
        scene = rt.Scene(cam, (floor, mirror), (light,))
        return rt.render(scene, depth=2, threshold=0.05, capacity=1.0)

    k_r, diffuse = jnp.array([0.01, 0.9]), jnp.array([0.5, 0.2])
    loss = lambda k, d: jnp.sum(image(k, d) ** 2)
    mapped = jax.vmap(image)(k_r, diffuse)
    grads = jax.vmap(jax.grad(loss, argnums=(0, 1)))(k_r, diffuse)
    for i in range(2):
        np.testing.assert_allclose(mapped[i], image(k_r[i], diffuse[i]), atol=1e-12)
        alone = jax.grad(loss, argnums=(0, 1))(k_r[i], diffuse[i])
        np.testing.assert_allclose([g[i] for g in grads], alone, rtol=1e-10, atol=1e-12)
    # the first scene traces no reflected ray (its image is that of no mirror); the other does
    np.testing.assert_allclose(mapped[0], image(0.0, diffuse[0]), rtol=0, atol=1e-12)
    assert float(jnp.abs(mapped[1] - image(0.0, diffuse[1])).max()) > 0.01


def test_a_batch_runs_scene_by_scene_and_keeps_its_skipped_steps():
    """render_batch maps its scenes in turn: each buffer step stays a `cond` that skips empty
    chunks, where a vmapped render turns a test that differs by scene into a select running
    both branches (the replay's steps stay branches: they test whether any scene's chunk holds
    a ray)."""
    scenes, base = _variants([0.3, 0.9])
    conds = lambda program: sum(e.primitive.name == "cond" for e in equations(program.jaxpr))
    batch = jax.make_jaxpr(lambda s: rt.render_batch(s, depth=DEPTH, capacity=1.0))(scenes)
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *scenes)
    vmapped = jax.make_jaxpr(jax.vmap(lambda s: rt.render(s, depth=DEPTH, capacity=1.0)))(stacked)
    assert conds(batch) > conds(vmapped)
    # the replay's scan keeps its step's branch under vmap
    scans = [e for e in equations(vmapped.jaxpr) if e.primitive.name == "scan"]
    assert scans and any(conds(e.params["jaxpr"]) for e in scans)


def test_sharded_batch_equals_unsharded(x64):
    scenes, _ = _variants([0.1, 0.4, 0.7, 0.8, 1.0])  # 5 scenes on 4 devices: padded
    sharded = rt.render_batch(scenes, depth=DEPTH, devices=jax.devices())
    np.testing.assert_allclose(sharded, rt.render_batch(scenes, depth=DEPTH), atol=1e-12)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_rows_sharded_render_equals_render(x64):
    scene = showcase_scene(22, 13)  # 13 rows on 4 devices: the last round is padded
    for spp in (1, 4):
        sharded = rt.render(scene, depth=DEPTH, spp=spp, devices=jax.devices())
        np.testing.assert_allclose(sharded, rt.render(scene, depth=DEPTH, spp=spp), atol=1e-12)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_gradient_through_a_sharded_batch_equals_unsharded(x64):
    _, base = _variants([])
    target = rt.render(base, depth=DEPTH)

    def loss(factors, devices):
        scenes = [eqx.tree_at(mirror_kr, base, mirror_kr(base) * f) for f in factors]
        return jnp.sum((rt.render_batch(scenes, depth=DEPTH, devices=devices) - target) ** 2)

    factors = jnp.array([0.3, 0.6, 1.4])
    unsharded = jax.grad(loss)(factors, None)
    sharded = jax.grad(loss)(factors, tuple(jax.devices()))
    np.testing.assert_allclose(sharded, unsharded, rtol=1e-10)
    assert unsharded[0] < 0 < unsharded[2]  # too dull below 1, too bright above


def test_leaves_equal_in_every_scene_are_not_stacked():
    from raytrace_jax._batch import _split

    scenes, base = _variants([0.2, 0.5])
    batched, shared, stacked, _ = _split(scenes)
    assert len(batched) == 2  # the mirror's k_r and the eye
    assert sum(stacked) == 2 and len(shared) == len(jax.tree.leaves(base)) - 2


def test_bad_batches_are_refused():
    scenes, base = _variants([0.5])
    other = rt.Scene(base.camera, base.objects[:-1], base.lights)
    with pytest.raises(ValueError, match=r"scenes\[1\] differs"):
        rt.render_batch([base, other], depth=1)
    with pytest.raises(ValueError, match="non-empty sequence of Scene"):
        rt.render_batch([], depth=1)
    with pytest.raises(ValueError, match="devices"):
        rt.render_batch(scenes, depth=1, devices=[])
    with pytest.raises(ValueError, match="once"):
        rt.render(base, depth=1, devices=[jax.devices()[0]] * 2)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_orbit_example_renders_each_view_as_render_does():
    from orbit_views import contact_sheet, main, orbit

    images = main(views=4, size=12, out=None, depth=2)
    scenes = orbit(showcase_scene(12, 12), 4)
    for image, scene in zip(images, scenes):
        np.testing.assert_allclose(image, rt.render(scene, depth=2), atol=1e-5)
    assert np.abs(images[0] - images[2]).max() > 0.1  # opposite sides look different
    sheet = contact_sheet(images, columns=3)
    assert sheet.shape == (24, 36, 3)
    np.testing.assert_array_equal(sheet[12:, :12], images[3])


def _accelerated(x: float, size: int = 12) -> rt.Scene:
    """A mesh of 320 triangles (through its BVH) moved along x, among 70 small spheres (through
    theirs, with the threshold the BVH tests use), over a mirror-like floor."""
    ball = trimesh.creation.icosphere(subdivisions=2)
    mesh = rt.TriangleMesh(
        ball.vertices, ball.faces, material=rt.Material(diffuse=0.7, reflective=0.2),
        transform=rt.translate(x, 0.0, 0.6) @ rt.scale(0.6),
    )  # fmt: skip
    rng = np.random.default_rng(2)
    spheres = tuple(
        rt.Sphere(rt.Material(diffuse=tuple(rng.uniform(0.2, 0.9, 3))), center=c, radius=0.15)
        for c in rng.uniform((-2, -2, 0.1), (2, 2, 0.5), (70, 3))
    )
    floor = rt.Square(rt.Material(diffuse=0.4, reflective=0.5), rt.scale(8))
    cam = rt.Camera((0, -4, 4), look_at=(0, 0, 0), updir=(0, 0, 1), width=size, height=size)
    light = rt.PointLight((1, -2, 5), 1.0, constant=1.0, quadratic=0.0)
    return rt.Scene(cam, (floor, mesh, *spheres), (light,), ambient=0.1)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_a_batch_through_both_bvhs_equals_testing_every_item(x64, monkeypatch):
    """Under vmap the mesh BVH is refitted to each scene's moved triangles and the spheres' BVH
    is laid out from each scene's transforms: the batch equals rendering each scene testing
    every triangle and sphere."""
    monkeypatch.setattr(_group, "BVH_MIN_OBJECTS", 64)
    scenes = [_accelerated(x) for x in (-1.0, 0.0, 1.2)]
    program = jax.make_jaxpr(lambda s: rt.render_batch(s, depth=1, capacity=2.0))(scenes)
    assert "bvh" in jaxpr_scopes(program.jaxpr)
    batch = rt.render_batch(scenes, depth=1)
    for image, scene in zip(batch, scenes):
        every = rt.render(scene, depth=1, accelerate=False)
        np.testing.assert_allclose(image, every, rtol=0, atol=1e-12)
    assert np.ptp(np.asarray(batch), axis=0).max() > 0.1  # the mesh really moved


@pytest.mark.slow  # 24 s on 2 cores; test_glass_needs_a_retry_and_jit_remembers_it retries a render
def test_a_batch_that_overflows_its_buffer_is_retried_as_one_program(monkeypatch):
    """The batch's counts are its scenes' most: a buffer too small for its scenes is grown, to
    the image a buffer that holds them gives (to float32 rounding), and each is its own render."""
    from raytrace_jax import _sizing

    grown, original = [], _sizing._grown
    monkeypatch.setattr(_sizing, "_grown", lambda *a: grown.append(a) or original(*a))
    scene = showcase_scene(12, 12)
    scenes = [scene, eqx.tree_at(lambda s: s.camera.fov, scene, 40.0)]
    batch = rt.render_batch(scenes, depth=4, capacity=0.1)
    assert grown, "capacity 0.1 did not overflow: the test checks no retry"
    np.testing.assert_allclose(batch, rt.render_batch(scenes, depth=4, capacity=2.0), atol=1e-6)
    # another program: a glass pixel at depth 4 amplifies rounding by a few hundred ulp (its
    # float64 value lies between the two programs' at the tests' LLVM level), so 1e-4
    for scene, image in zip(scenes, batch):
        np.testing.assert_allclose(image, rt.render(scene, depth=4), atol=1e-4)
