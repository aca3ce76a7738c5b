"""The search and the replay apart: the search's record against brute force, the replay as
straight-line code, and a kept search replayed for new shading values."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from helpers import equations

import raytrace_jax as rt
from raytrace_jax._programs import search_image


def _spheres(width=12):
    cam = rt.Camera((0, 0, 6), look_at=(0, 0, 0), fov=50, width=width, height=width)
    balls = tuple(
        rt.Sphere(rt.Material(diffuse=0.5, reflective=0.3), center=c, radius=r)
        for c, r in [((-1, 0, 0), 1.0), ((0.8, 0.3, -1), 1.2), ((0.2, -0.2, 1.5), 0.4)]
    )
    light = rt.PointLight((2, 3, 4), 1.0, constant=1.0, quadratic=0.0)
    return rt.Scene(cam, balls, (light,), ambient=0.1)


def _sphere_t(o, d, c, r):
    """Nearest t > 0 of the rays o + t d on the sphere |x - c| = r (inf on a miss), in NumPy."""
    oc = o - c
    b = np.sum(oc * d, -1)
    disc = b * b - (np.sum(oc * oc, -1) - r * r)
    root = np.sqrt(np.maximum(disc, 0))
    near, far = -b - root, -b + root
    t = np.where(near > 0, near, np.where(far > 0, far, np.inf))
    return np.where(disc > 0, t, np.inf)


def test_primary_record_equals_brute_force(x64):
    scene = _spheres()
    paths = rt.search(scene, depth=2)
    first = (
        paths.record.head[0]
        if paths.record.head
        else jax.tree.map(lambda x: x[0], paths.record.body)
    )
    o, d, _ = scene.camera.primary_rays()
    o, d = np.asarray(o), np.asarray(d)
    t = np.stack(
        [
            _sphere_t(o, d, np.asarray(b.transform[:3, 3]), float(b.transform[0, 0]))
            for b in scene.objects
        ]
    )
    n = o.shape[0]
    hit = np.isfinite(t.min(0))
    np.testing.assert_array_equal(np.asarray(first.hit)[:n], hit)
    np.testing.assert_array_equal(np.asarray(first.item)[:n][hit], t.argmin(0)[hit])
    assert 0 < hit.sum() < n  # both cases are tested


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_bvh_record_equals_every_triangle_tested(x64):
    blob = trimesh.creation.icosphere(subdivisions=2)  # 320 triangles: the BVH is used
    mesh = rt.TriangleMesh(blob.vertices, blob.faces, material=rt.Material(diffuse=0.5))
    floor = rt.Square(
        rt.Material(reflective=0.5),
        rt.translate(0, -1, 0) @ rt.rotate((1, 0, 0), -1.57) @ rt.scale(6),
    )
    cam = rt.Camera((0, 1, 4), look_at=(0, 0, 0), width=16, height=16)
    scene = rt.Scene(cam, (mesh, floor), (rt.PointLight((2, 3, 4), 1.0),))
    options = rt.search(scene, depth=2).options._replace(capacity=2.0)
    fast = search_image(scene, options, 1)
    slow = search_image(scene, options._replace(accelerate=False), 1)
    for a, b in zip(jax.tree.leaves(fast), jax.tree.leaves(slow)):
        np.testing.assert_array_equal(a, b)


def _primitives(jaxpr) -> set[str]:
    return {eqn.primitive.name for eqn in equations(jaxpr)}


def test_the_replay_is_straight_line_code():
    """No loop, no argmin, no compaction (nonzero's cumsum) in the replay, also with a BVH mesh
    and glass; the search has them. (The replay inverts the transforms: LU's pivoting.)"""
    blob = trimesh.creation.icosphere(subdivisions=2)
    glass = rt.Material(diffuse=0.1, transmissive=0.8, index=1.5, reflective=0.1)
    mesh = rt.TriangleMesh(blob.vertices, blob.faces, material=glass)
    scene = rt.Scene(_spheres(8).camera, (mesh, *_spheres(8).objects), _spheres(8).lights)
    paths = rt.search(scene, depth=3)
    replayed = _primitives(jax.make_jaxpr(lambda s: rt.replay(s, paths))(scene).jaxpr)
    searched = _primitives(jax.make_jaxpr(lambda s: rt.search(s, depth=3).record)(scene).jaxpr)
    loops = {"while", "argmin", "cumsum"}
    assert not replayed & loops, replayed & loops
    assert {"while", "argmin"} <= searched


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_a_kept_search_replays_new_shading_values(x64):
    scene = _spheres()
    paths = rt.search(scene, depth=3)
    changed = eqx.tree_at(
        lambda s: (
            s.objects[0].material.diffuse,
            s.objects[1].material.reflective,
            s.lights[0].color,
        ),
        scene,
        (jnp.array([0.9, 0.2, 0.1]), jnp.full(3, 0.7), jnp.array([0.5, 1.0, 2.0])),
    )
    np.testing.assert_allclose(rt.replay(changed, paths), rt.render(changed, depth=3), atol=1e-12)
    assert np.abs(np.asarray(rt.replay(changed, paths) - rt.replay(scene, paths))).max() > 0.05
    # its gradient equals the gradient through render
    where = lambda s: s.objects[1].material.reflective
    loss = lambda f: lambda k: jnp.sum(f(eqx.tree_at(where, scene, k)) ** 2)
    kept = jax.grad(loss(lambda s: rt.replay(s, paths)))(jnp.full(3, 0.3))
    full = jax.grad(loss(lambda s: rt.render(s, depth=3)))(jnp.full(3, 0.3))
    np.testing.assert_allclose(kept, full, rtol=1e-10)


def test_replay_refuses_a_scene_of_another_structure():
    scene = _spheres()
    paths = rt.search(scene, depth=1)
    other = rt.Scene(scene.camera, scene.objects[:2], scene.lights)
    with pytest.raises(ValueError, match="differs in structure"):
        rt.replay(other, paths)


def test_a_level_says_which_see_through_objects_each_shadow_ray_crosses_in_either_form():
    """`crossed` holds the triangle crossed (-1: none) where a mesh blends its corners, else a
    bool; `Level.crosses` reads both alike (the edge term's blocked ends depend on it)."""
    from raytrace_jax._search import Level

    def level(crossed):
        m = crossed.shape[1]
        flags = jnp.ones(m, bool)
        return Level(
            flags, flags, jnp.zeros(m, jnp.int32), jnp.zeros(m, jnp.int32), None, crossed, None
        )

    items = jnp.asarray([[[-1, 4], [0, -1], [-1, -1]]])  # 1 light, 3 rays, 2 see-through objects
    expected = np.asarray([[[False, True], [True, False], [False, False]]])
    np.testing.assert_array_equal(level(items).crosses(), expected)
    np.testing.assert_array_equal(level(jnp.asarray(expected)).crosses(), expected)
    assert level(jnp.zeros((1, 3, 0), bool)).crosses().shape == (1, 3, 0)
