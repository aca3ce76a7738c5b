"""Triangle meshes: file loading through trimesh, the BVH against brute force and trimesh."""

import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from helpers import one_ray

import raytrace_jax as rt
from raytrace_jax._intersect import (
    ShadowModel,
    _crossing_items,
    build_groups,
    closest,
    intersect,
    scene_bvh,
    transmittance,
)
from raytrace_jax.geometry import _bvh
from raytrace_jax.geometry._mesh import barycentric_hit

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from triangle_tests import ball_misses, bumpy_screen  # noqa: E402  (the benchmark's scenes)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".off", ".glb"])
def test_load_mesh_formats(tmp_path, suffix):
    source = trimesh.creation.icosphere(subdivisions=1)
    path = tmp_path / f"ball{suffix}"
    source.export(path)
    mesh = rt.load_mesh(path, smooth=True)
    assert mesh.faces.shape == (len(source.faces), 3)
    v = np.asarray(mesh.vertices)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)  # on the sphere
    n = np.asarray(mesh.normals)
    assert np.all(np.sum(n * v, axis=1) > 0.8)  # unit outward normals
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)


def test_a_box_without_normals_stays_flat(tmp_path):
    """A mesh file without normals is flat-shaded by default (not smoothed into a rounded tube);
    `smooth=True` smooths across every edge; a crease angle keeps the box's 90-degree edges."""
    path = tmp_path / "box.stl"
    trimesh.creation.box().export(path)
    assert rt.load_mesh(path).normals is None  # flat: each triangle's own normal
    smooth = np.asarray(rt.load_mesh(path, smooth=True).normals)
    assert np.all(np.abs(smooth).max(axis=1) < 0.99)  # corners: a blend of three faces
    creased = rt.load_mesh(path, smooth=0.5)
    n = np.asarray(creased.normals)
    np.testing.assert_allclose(np.sort(np.abs(n), axis=1)[:, :2], 0.0, atol=1e-6)  # face normals
    ball = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=2).export(ball)
    v = np.asarray(rt.load_mesh(ball, smooth=0.5).vertices)
    assert len(v) < 3 * 320  # gentle edges: vertices shared, not split per face


def test_file_normals_are_kept(tmp_path):
    path = tmp_path / "tilted.obj"
    path.write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0.6 0.8\nvn 0 0.6 0.8\nvn 0 0.6 0.8\nf 1//1 2//2 3//3\n"
    )
    np.testing.assert_allclose(rt.load_mesh(path).normals, [[0, 0.6, 0.8]] * 3, atol=1e-6)
    assert rt.load_mesh(path, smooth=False).normals is None


def test_load_mesh_errors(tmp_path):
    with pytest.raises(rt.SceneError, match="not found"):
        rt.load_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "bad.ply"
    bad.write_text("ply\nformat nonsense\n")
    with pytest.raises(rt.SceneError, match="bad.ply"):
        rt.load_mesh(bad)


def _random_rays(n, seed=0):
    rng = np.random.default_rng(seed)
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.normal(size=(n, 3)) * 0.6 - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def test_bvh_hits_match_brute_force_and_trimesh(x64):
    ball = trimesh.creation.icosphere(subdivisions=3)
    mesh = rt.TriangleMesh(ball.vertices, ball.faces)
    o, d = _random_rays(300)
    assert scene_bvh((mesh,)) is not None
    fast_groups = build_groups((mesh,), (rt.TriangleMesh,), accelerate=True)
    assert fast_groups[0].bvh is not None
    fast = intersect(fast_groups, jnp.asarray(o), jnp.asarray(d), 0.0)
    slow_groups = build_groups((mesh,), (rt.TriangleMesh,), accelerate=False)
    slow = intersect(slow_groups, jnp.asarray(o), jnp.asarray(d), 0.0)
    np.testing.assert_array_equal(fast.mask, slow.mask)
    np.testing.assert_array_equal(fast.t, slow.t)
    np.testing.assert_array_equal(fast.normal, slow.normal)
    locations, index_ray, index_tri = ball.ray.intersects_location(o, d, multiple_hits=False)
    hit = np.asarray(fast.mask)
    assert hit.sum() == len(index_ray) and 0.3 < hit.mean() < 1
    t_trimesh = np.linalg.norm(locations - o[index_ray], axis=1)
    np.testing.assert_allclose(np.asarray(fast.t)[index_ray], t_trimesh, rtol=1e-5)
    # the same triangle: our world normal is the face normal trimesh stores for it
    np.testing.assert_allclose(
        np.asarray(fast.normal)[index_ray], ball.face_normals[index_tri], atol=1e-6
    )
    # rays that are not live meet nothing (in the BVH they enter no node); the others the same
    live = np.arange(300) % 3 > 0
    found = closest(fast_groups, jnp.asarray(o), jnp.asarray(d), 0.0, live=jnp.asarray(live))
    np.testing.assert_array_equal(found[0], hit & live)
    np.testing.assert_array_equal(np.asarray(found[2])[live], np.asarray(
        closest(fast_groups, jnp.asarray(o), jnp.asarray(d), 0.0)[2])[live])  # fmt: skip


@pytest.mark.parametrize(
    "chunk, packet, leaf_stack, inner_stack",
    [
        (16384, 8, 8, 3),
        (16384, 1, 8, 3),
        (16, 8, 8, 3),
        (16, 3, 8, 3),
        (7, 8, 8, 3),
        (1, 8, 0, 3),
        (16, 8, 8, 0),
        (2, 1, 8, 0),
        (1, 8, 8, 0),
    ],
)
def test_bvh_hits_in_chunks_and_narrow_steps(
    x64, monkeypatch, chunk, packet, leaf_stack, inner_stack
):
    """300 random rays (packets of them share few nodes) in one chunk of packets of 8 or of 1,
    in chunks of 16 (two packets of 8, the last chunk padded with copies of the last ray; or
    five packets of 3, 15 rays), of 7 (one packet; a step tests at most 3 leaves), of 1 with
    room for 4 pending leaves only, and of 16, 2 and 1 with room for the roots and one path
    down the tree only (every inner pop is the one that goes when none fits; without the path's
    room, chunks of 2 and 1 overran the leaves' stack and missed hits), hit what testing every
    triangle hits."""
    monkeypatch.setattr(_bvh, "LEAF_STACK", leaf_stack)
    monkeypatch.setattr(_bvh, "INNER_STACK", inner_stack)
    monkeypatch.setattr(_bvh, "CHUNK", chunk)
    monkeypatch.setattr(_bvh, "PACKET", packet)
    ball = trimesh.creation.icosphere(subdivisions=3)
    mesh = rt.TriangleMesh(ball.vertices, ball.faces)
    o, d = (jnp.asarray(x) for x in _random_rays(300, seed=1))
    fast = intersect(build_groups((mesh,), (rt.TriangleMesh,), accelerate=True), o, d, 0.0)
    slow = intersect(build_groups((mesh,), (rt.TriangleMesh,), accelerate=False), o, d, 0.0)
    assert 0.3 < np.mean(slow.mask) < 1
    np.testing.assert_array_equal(fast.mask, slow.mask)
    np.testing.assert_array_equal(fast.t, slow.t)
    np.testing.assert_array_equal(fast.normal, slow.normal)


@pytest.mark.slow  # 11-14 s on 2 cores; the BVH's hits against brute force stay in the default
def test_accelerated_render_equals_brute_force():
    ball = trimesh.creation.icosphere(subdivisions=2)
    mesh = rt.TriangleMesh(
        ball.vertices, ball.faces, material=rt.Material(diffuse=0.8, reflective=0.3)
    )
    floor = rt.Box(rt.Material(diffuse=0.5), center=(0, -1.5, 0), size=(6, 0.2, 6))
    cam = rt.Camera((0, 1, 4), look_at=(0, 0, 0), width=24, height=24)
    scene = rt.Scene(cam, (mesh, floor), (rt.PointLight((2, 3, 2), 1.0),), ambient=0.1)
    a = rt.render(scene, depth=2)
    b = rt.render(scene, depth=2, accelerate=False)
    # the same hits (asserted above); the two programs fuse the shading differently, so float32
    # values may differ in the last few ulps (2.5e-6 in one pixel)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=5e-6, atol=1e-9)


def test_degenerate_and_sliver_triangles_never_hit_wrongly():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1e-7, 1, 0]], float)
    mesh = rt.TriangleMesh(v, [[0, 1, 2], [0, 3, 4]])  # collinear; a sliver of width 1e-7
    o = jnp.array([[0.5, 0.0, 1.0], [0.5e-7, 0.5, 1.0], [0.5, 0.5, 1.0]])
    d = jnp.array([[0.0, 0.0, -1.0]] * 3)
    hit = intersect(build_groups((mesh,), (rt.TriangleMesh,), accelerate=False), o, d, 0.0)
    np.testing.assert_array_equal(np.asarray(hit.mask), [False, True, False])
    assert jax.numpy.all(jnp.isfinite(hit.normal))


@pytest.mark.parametrize("accelerate", [False, True])
def test_every_mesh_crossed_attenuates_the_shadow(x64, accelerate):
    # two transmissive sheets (meshes of 2 or 200 triangles) above a floor lit from +z: the
    # shadow ray crosses both, so the floor gets k_t1 * k_t2 (not only the nearer sheet's k_t)
    def sheet(z, kt, n):
        """A 4 x 4 square at height z, cut into n triangles."""
        xs = np.linspace(-2, 2, n // 2 + 1)
        m = len(xs)
        verts = np.array([(x, y, z) for y in (-2.0, 2.0) for x in xs])
        faces = [(i, i + 1, m + i + 1) for i in range(m - 1)]
        faces += [(i, m + i + 1, m + i) for i in range(m - 1)]
        return rt.TriangleMesh(verts, faces, material=rt.Material(transmissive=kt))

    n = 200 if accelerate else 2
    floor = rt.Box(rt.Material(diffuse=1.0), center=(0, 0, -0.5), size=(10, 10, 1))
    light = rt.DirectionalLight((0, 0, -1), 1.0)
    cam = rt.Camera((0, 0, 5), look_at=(0, 0, 0), width=4, height=4)
    scene = rt.Scene(cam, (sheet(1.0, 0.5, n), sheet(2.0, 0.25, n), floor), (light,))
    assert (scene_bvh(scene.objects) is not None) == accelerate
    colour = one_ray(scene, (0.3, 0.2, 0.5), (0.0, 0.0, -1.0), depth=0)
    np.testing.assert_allclose(colour, 0.5 * 0.25, rtol=1e-12)


def _ball_scene(subdivisions=3, size=24):
    ball = trimesh.creation.icosphere(subdivisions=subdivisions)
    mesh = rt.TriangleMesh(ball.vertices, ball.faces, material=rt.Material(diffuse=0.6))
    floor = rt.Box(rt.Material(diffuse=0.7), center=(0, -1.5, 0), size=(8, 0.2, 8))
    light = rt.PointLight((2, 3, 3), 1.0, constant=1.0, quadratic=0.0)
    cam = rt.Camera((0, 0.5, 4), look_at=(0, 0, 0), width=size, height=size)
    return rt.Scene(cam, (mesh, floor), (light,))


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_jitted_mesh_render_keeps_the_bvh(x64):
    """With the scene (or only its vertices) as a jit argument the BVH is refitted inside the
    program (its layout was built with the mesh), not dropped: the program traverses it, the
    image equals the eager one, and with the vertices traced the steady jitted render is not
    slower than the eager one by more than noise (dropping the BVH made it 20x slower at 20,480
    triangles)."""
    import time

    from helpers import jaxpr_scopes

    scene = _ball_scene(subdivisions=4)  # 5,120 triangles
    eager = jax.block_until_ready(rt.render(scene, depth=1))  # sizes the ray buffer
    render = jax.jit(lambda s: rt.render(s, depth=1))
    assert "bvh" in jaxpr_scopes(jax.make_jaxpr(render)(scene).jaxpr)
    jitted = jax.block_until_ready(render(scene))
    np.testing.assert_allclose(jitted, eager, rtol=0, atol=1e-12)

    def steady(f):
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            times.append(time.perf_counter() - t0)
        return sorted(times)[1]

    # the same program as the eager one needs the materials concrete: traced, they may be
    # reflective, and the jitted render traces a reflection level the eager one knows is empty
    # (2x at 128x128, stop 32); only the vertices traced, the BVH is still refitted inside
    vertices = scene.objects[0].vertices
    moved = jax.jit(
        lambda v: rt.render(eqx.tree_at(lambda s: s.objects[0].vertices, scene, v), depth=1)
    )
    assert "bvh" in jaxpr_scopes(jax.make_jaxpr(moved)(vertices).jaxpr)
    ratio = steady(lambda: moved(vertices)) / steady(lambda: rt.render(scene, depth=1))
    assert ratio < 3.0, ratio


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_gradient_through_a_refitted_bvh_equals_brute_force(x64):
    """Fitting geometry: moved vertices are traced, the BVH layout is kept and refitted; the
    gradient with respect to the vertices equals the one that tests every triangle."""
    scene = _ball_scene(subdivisions=2, size=12)  # 320 triangles: above the BVH threshold
    verts = lambda s: s.objects[0].vertices

    def loss(v, accelerate):
        moved = eqx.tree_at(verts, scene, v * 1.05)
        return jnp.sum(rt.render(moved, depth=0, accelerate=accelerate) ** 2)

    v = verts(scene)
    slow = jax.grad(loss)(v, False)
    eager = jax.grad(loss)(v, True)  # also sizes the ray buffer for the jitted call
    fast = jax.jit(jax.grad(loss), static_argnums=1)(v, True)
    np.testing.assert_allclose(eager, fast, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=1e-12)
    assert np.abs(np.asarray(fast)).max() > 0


def _glass_cube_scene(as_mesh: bool, subdivisions: int = 0) -> rt.Scene:
    """A glass box on an opaque floor under UT 2026 conventions (k_t^length inside, shadow rays
    walked from hit to hit), as an analytic `Box` or as the 12 triangles of the same box (each
    face split in 4 `subdivisions` times)."""
    glass = rt.Material(diffuse=(0.2, 0.3, 0.2), transmissive=(0.6, 0.7, 0.8), index=1.4)
    place = rt.translate(0.1, 0.2, 0.0) @ rt.rotate((0, 1, 0), 0.5)
    if as_mesh:
        box = trimesh.creation.box(extents=(1.2, 1.0, 0.8))  # wound outwards
        for _ in range(subdivisions):
            box = box.subdivide()
        cube = rt.TriangleMesh(box.vertices, box.faces, material=glass, transform=place)
    else:
        cube = rt.Box(glass, place @ rt.scale(1.2, 1.0, 0.8))
    floor = rt.Box(rt.Material(diffuse=0.7, ambient=0.2), center=(0, -0.5, 0), size=(8, 0.2, 8))
    cam = rt.Camera((2.2, 2.0, 3.5), look_at=(0, 0.2, 0), fov=40, width=20, height=16)
    lights = (
        rt.PointLight((0.5, 3.0, 0.4), 1.0, constant=0.25, linear=0.003, quadratic=5e-5),
        rt.DirectionalLight((-0.3, -1.0, -0.2), 0.5),
    )
    return rt.Scene(cam, (cube, floor), lights, ambient=0.2, conventions=rt.UT2026)


def _cube_render(scene):
    return rt.render(scene, depth=2, capacity=1.0)


@pytest.mark.slow  # 16 s on 2 cores: the default run stays under 8 minutes
def test_a_glass_mesh_shadows_as_the_same_analytic_solid_under_ut2026(x64):
    """Shadow rays are walked through a mesh's triangles crossing by crossing, entering or
    leaving by each triangle's normal: the glass box of triangles casts the k_t^length shadow of
    the analytic box (its floor and its inside lit through it)."""
    mesh, solid = _glass_cube_scene(True), _glass_cube_scene(False)
    np.testing.assert_allclose(_cube_render(mesh), _cube_render(solid), atol=1e-12)
    # 768 triangles: the crossings are searched in the mesh's BVH
    mesh = _glass_cube_scene(True, subdivisions=3)
    assert scene_bvh(mesh.objects) is not None
    np.testing.assert_allclose(_cube_render(mesh), _cube_render(solid), atol=1e-12)


@pytest.mark.parametrize("subdivisions", [0, 3])
def test_a_ray_through_a_shared_edge_crosses_once(x64, subdivisions):
    """UT 2026 shadow rays down through a glass cube of triangles (12, or 768 with a BVH): one
    through a face's inside and ones along the diagonals of its faces (one of them the edge two
    triangles share, met twice at one distance) are each attenuated by k_t^1, the cube's depth:
    the second hit on the edge does not count."""
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    for _ in range(subdivisions):
        cube = cube.subdivide()
    mesh = rt.TriangleMesh(cube.vertices, cube.faces)
    groups = build_groups((mesh,), (rt.TriangleMesh,), accelerate=subdivisions > 0)
    x = 0.5 ** (subdivisions + 1)  # on a diagonal of the faces, whatever their size
    o = jnp.array([[0.1, 0.13, 2.0], [x, x, 2.0], [x, -x, 2.0], [-x, x, 2.0]])
    d = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), o.shape)
    kt = jnp.array([[0.5, 0.25, 0.8]])
    walked = ShadowModel(absorb=True)
    through = transmittance(groups, kt, (o, d, jnp.full(4, jnp.inf)), 1e-8, walked)
    np.testing.assert_allclose(through, jnp.broadcast_to(kt, (4, 3)), rtol=1e-12)


@pytest.mark.parametrize("accelerate", [False, True])
@pytest.mark.parametrize("through", ["edges", "corners"])
def test_rays_through_a_meshs_edges_and_corners_never_see_through_it(through, accelerate):
    """Watertight intersection (float32): every camera ray crosses the bumpy screen along an
    edge or through a corner, up to the rounding of the rays and the corners, and each sees it;
    none sees the background between the faces (Moller-Trumbore's own inside test let 9% of the
    rays through its edges and 25% through its corners)."""
    camera = rt.Camera((0.2, -0.1, 4.0), viewdir=(0.1, 0.05, -1.0), width=24, height=16, fov=50.0)
    screen = bumpy_screen(camera, {"edges": 0.0, "corners": 0.5}[through])
    scene = rt.Scene(camera=camera, objects=(screen,), lights=(), ambient=1.0)
    image = np.asarray(rt.render(scene, depth=1, accelerate=accelerate))
    o, d, _ = camera.primary_rays()
    seen = np.asarray(rt.trace_rays(scene, o, d, depth=1, accelerate=accelerate))
    assert np.all(image == 1.0) and np.all(seen == 1.0)


def test_rays_from_inside_a_closed_mesh_at_its_edges_and_corners_all_meet_it():
    """From points inside a rotated icosphere of 1,280 faces (with its BVH), rays at each
    corner and at points along each edge (float32) all meet it: the BVH's boxes, which such a
    ray grazes, cull none of the faces it crosses (`benchmarks/triangle_tests.py`'s count)."""
    missed, cast, through_bvh = ball_misses()
    assert through_bvh and cast == 12804 and missed == 0


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("accelerate", [False, True])
def test_the_crossings_search_finds_every_triangle_a_segment_meets(accelerate, dtype):
    """The shadow walk's search (one BVH traversal, or a fold over the triangles) finds the
    triangles each segment meets, as testing every triangle does: the count (any above the
    slots standing for more) and, where it fits, the same triangles; segments end short of the
    far sphere or at infinity."""
    with jax.enable_x64(dtype == "float64"):
        _crossings_match_every_triangle(accelerate, jnp.dtype(dtype))


def _crossings_match_every_triangle(accelerate, dtype):
    ball = trimesh.creation.icosphere(subdivisions=2)  # 320 triangles each: a BVH of 640
    v = np.concatenate([ball.vertices, ball.vertices + [1.5, 0.2, 0.0]])
    f = np.concatenate([ball.faces, ball.faces + len(ball.vertices)])
    (group,) = build_groups((rt.TriangleMesh(v, f),), (rt.TriangleMesh,), accelerate)
    assert (group.bvh is not None) == accelerate
    rng = np.random.default_rng(3)
    o = rng.uniform(-3.0, 3.0, (4096, 3)) * [1.0, 0.3, 0.3] - [2.0, 0.0, 0.0]
    d = rng.normal(size=(4096, 3)) * [0.1, 0.3, 0.3] + [1.0, 0.0, 0.0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tmax = np.where(rng.uniform(size=4096) < 0.5, np.inf, rng.uniform(1.0, 6.0, 4096))
    o, d, tmax = (jnp.asarray(x, dtype) for x in (o, d, tmax))
    slots, tmin = 3, 1e-4
    count, item = _crossing_items(group, o, d, tmin, tmax, slots)
    t = jax.vmap(lambda tri: jax.vmap(barycentric_hit, (None, 0, 0))(tri, o, d)[0])(
        jnp.asarray(v[f], dtype)
    ).T  # (rays, triangles)
    met = np.asarray((t > tmin) & (t < tmax[:, None]))
    expected = met.sum(axis=1)
    assert np.all(expected <= 4) and np.sum(expected == 4) > 100  # both spheres crossed
    count, item = np.asarray(count), np.asarray(item)
    np.testing.assert_array_equal(np.minimum(count, slots + 1), np.minimum(expected, slots + 1))
    for r in np.flatnonzero((expected > 0) & (expected <= slots)):
        assert sorted(item[r, : count[r]]) == list(np.flatnonzero(met[r]))


@pytest.mark.parametrize("subdivisions", [0, 2])
def test_a_shadow_ray_through_more_crossings_than_it_walks_is_blocked(subdivisions):
    """UT 2026 shadow rays down through glass cubes of triangles stacked along z: three cubes
    are six crossings, each cube attenuating by k_t^1 (its depth); a fourth is two more
    crossings than `MESH_CROSSINGS`, and the ray is taken as blocked."""
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    for _ in range(subdivisions):
        cube = cube.subdivide()
    cubes = [rt.TriangleMesh(cube.vertices + [0.0, 0.0, 2.0 * k], cube.faces) for k in range(4)]
    kt = jnp.array([[0.5, 0.25, 0.8]] * 4)
    o = jnp.array([[0.1, 0.13, 10.0]])
    d = jnp.array([[0.0, 0.0, -1.0]])
    for stacked, expected in ((3, kt[0] ** 3), (4, jnp.zeros(3))):
        groups = build_groups(tuple(cubes[:stacked]), (rt.TriangleMesh,), subdivisions > 0)
        rays = (o, d, jnp.full(1, jnp.inf))
        through = transmittance(groups, kt[:stacked], rays, 1e-6, ShadowModel(absorb=True))
        np.testing.assert_allclose(through[0], expected, rtol=1e-5, atol=1e-7)


@pytest.mark.slow  # two gradient programs: 25 s of compiling on 2 cores
def test_a_glass_mesh_has_the_same_analytic_solids_derivatives_under_ut2026(x64):
    kt = lambda s: s.objects[0].material.transmissive
    loss = lambda s: jnp.sum(_cube_render(s) ** 2)
    grad = lambda s: jax.grad(lambda k: loss(eqx.tree_at(kt, s, k)))(kt(s))
    mesh, solid = _glass_cube_scene(True), _glass_cube_scene(False)
    np.testing.assert_allclose(grad(mesh), grad(solid), rtol=1e-9)


def _unordered(rows):
    """Neighbourhoods (F, 13) up to the order of each face's neighbours (of its vertices)."""
    rows = np.asarray(rows)
    return np.concatenate([rows[:, :1], np.sort(rows[:, 1:4]), np.sort(rows[:, 4:])], axis=1)


def test_a_faces_neighbourhood_is_it_the_faces_across_its_edges_and_across_theirs():
    """Row f of `neighbourhoods`: f, the three faces that share an edge with it, then the faces
    that share an edge with those; a face without neighbours stands in for them. A scene's
    triangle group numbers each mesh's neighbourhoods after the meshes before it."""
    from raytrace_jax.geometry._mesh import neighbourhoods

    ball = trimesh.creation.icosphere(subdivisions=1)
    rows = neighbourhoods(np.asarray(ball.faces))
    assert rows.shape == (80, 13) and rows[:, 0].tolist() == list(range(80))
    shared = lambda a, b: len(set(ball.faces[a]) & set(ball.faces[b]))
    for f, row in enumerate(rows):
        assert len(set(row[1:4])) == 3 and all(shared(f, g) == 2 for g in row[1:4])
        np.testing.assert_array_equal(row[4:].reshape(3, 3), rows[row[1:4], 1:4])
    assert neighbourhoods(np.array([[0, 1, 2]])).tolist() == [[0] * 13]
    square = neighbourhoods(np.array([[0, 1, 2], [0, 2, 3]]))
    assert square[0, :4].tolist() == [0, 1, 0, 0] and square[1, :4].tolist() == [1, 0, 1, 1]
    # the pairs are trimesh's: on the ball, and with a fin on one edge (three faces: none)
    from raytrace_jax.geometry._mesh import _face_pairs

    finned = np.concatenate([ball.faces, [[*ball.faces[0][:2], 42]]])
    for faces in (ball.faces, finned):
        pairs = lambda p: sorted(map(tuple, np.sort(p, axis=1).tolist()))
        ours, theirs = _face_pairs(np.asarray(faces)), trimesh.graph.face_adjacency(faces)
        assert pairs(ours) == pairs(theirs)
    one = rt.TriangleMesh(ball.vertices, ball.faces)
    (group,) = build_groups((one, one), (rt.TriangleMesh,), accelerate=False)
    np.testing.assert_array_equal(
        _unordered(group.neighbourhoods), _unordered(np.concatenate([rows, rows + 80]))
    )


def test_a_meshs_outline_is_its_neighbourhoods_and_a_facets_edge_its_own():
    """A flat square of two triangles: the margin of either triangle is > 0 on a line through
    the other (the outline is the square's) and 0 on the square's border; its face edge is its
    own outline, < 0 there. A triangle crossed behind the ray's origin counts for none."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    mesh = rt.TriangleMesh(v, [[0, 1, 2], [0, 2, 3]])
    (group,) = build_groups((mesh,), (rt.TriangleMesh,), accelerate=False)
    own = jax.tree.map(lambda x: x[0], group.params)
    ring = jax.tree.map(lambda x: x[0], group.outline_params(jnp.asarray([0])))
    down = jnp.asarray([0.0, 0.0, -1.0])
    at = lambda x, y, z=1.0: jnp.asarray([x, y, z])
    margin = lambda o: float(rt.TriangleMesh.margin(ring, o, down))
    face_edge = lambda o: float(rt.TriangleMesh.face_edge(own, o, down, -1, -2))
    assert margin(at(-0.5, 0.5)) > 0 and face_edge(at(-0.5, 0.5)) < 0  # inside triangle 1
    assert margin(at(0.5, -0.5)) > 0 and face_edge(at(0.5, -0.5)) > 0  # inside triangle 0
    assert margin(at(-1.2, 0.5)) < 0 and margin(at(0.2, 1.3)) < 0  # beyond the square
    assert abs(margin(at(-1.0, 0.5))) < 1e-7 and abs(face_edge(at(0.3, 0.3))) < 1e-7
    assert margin(at(0.5, -0.5, -1.0)) < 0  # the square behind the origin


def test_faces_meet_where_their_corners_do_and_new_faces_need_a_new_mesh():
    """A mesh whose faces repeat their corners (an STL's layout) has the neighbourhoods of the
    same mesh with shared vertices; faces set later with `eqx.tree_at` are refused at render."""
    from raytrace_jax.geometry._mesh import neighbourhoods

    ball = trimesh.creation.icosphere(subdivisions=1)
    loose = rt.TriangleMesh(ball.vertices[ball.faces].reshape(-1, 3), np.arange(240).reshape(80, 3))
    np.testing.assert_array_equal(
        _unordered(loose.neighbourhoods), _unordered(neighbourhoods(ball.faces))
    )
    fewer = eqx.tree_at(lambda m: m.faces, loose, loose.faces[:40])
    with pytest.raises(ValueError, match="neighbourhoods has 80 rows for 40 faces"):
        build_groups((fewer,), (rt.TriangleMesh,), accelerate=False)
