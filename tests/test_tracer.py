"""The Whitted recursion end to end: shading, shadows, reflection, refraction."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import equations, jaxpr_scopes, look_down_z, one_ray, rmse

import raytrace_jax as rt
from raytrace_jax._intersect import scene_bvh
from raytrace_jax._programs import trace
from raytrace_jax._scene import Features


def test_lambert_pixel_matches_hand_computation(x64):
    kd, color = np.array([0.7, 0.5, 0.3]), np.array([1.0, 0.9, 0.8])
    a, b, c = 0.5, 0.1, 0.02
    light_pos = np.array([3.0, 4.0, 5.0])
    scene = rt.Scene(
        look_down_z(),
        (rt.Sphere(rt.Material(diffuse=kd), center=(0, 0, 0), radius=1.0),),
        (rt.PointLight(light_pos, color, constant=a, linear=b, quadratic=c),),
    )
    image = np.asarray(rt.render(scene, depth=0))
    p, n = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0])
    d = np.linalg.norm(light_pos - p)
    expected = (
        kd * color * max(0.0, n @ (light_pos - p) / d) * min(1.0, 1 / (a + b * d + c * d * d))
    )
    np.testing.assert_allclose(image[16, 16], expected, rtol=1e-6, atol=1e-9)


def _shadow_scene(blocker_kt):
    ground = rt.Square(
        rt.Material(diffuse=0.8, ambient=0.5, emissive=(0.01, 0.02, 0.03)),
        rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(20),
    )
    blocker = rt.Sphere(
        rt.Material(diffuse=0.3, transmissive=blocker_kt), center=(0, 2, 0), radius=0.5
    )
    light = rt.PointLight((0, 5, 0), 1.0, constant=1.0, quadratic=0.0)
    cam = rt.Camera((0, 1, 6), look_at=(0, 0, 0), width=8, height=8)
    return rt.Scene(cam, (ground, blocker), (light,), ambient=0.2)


@pytest.mark.parametrize("kt", [0.0, (0.3, 0.5, 0.7)])
def test_shadow_behind_blocker(x64, kt):
    scene = _shadow_scene(kt)
    # a ray straight down onto the ground point under the blocker, from just above the ground
    colour = one_ray(scene, (0.0, 0.5, 0.0), (0.0, -1.0, 0.0), depth=0)
    base = np.array([0.01, 0.02, 0.03]) + 0.5 * 0.2
    direct = 0.8 * 1.0 * 1.0  # kd * colour * N.L, attenuation min(1, 1/1)
    np.testing.assert_allclose(colour, base + np.asarray(kt) * direct, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    "spans, expected",
    [
        (((1, 3), (2, 4)), 0.5 * 0.25),  # overlapping: each stretch once, for the box left
        (((1, 2), (3, 5)), 0.5 * 0.25**2),  # apart: k_t^(length inside) of each
    ],
)
def test_absorbing_shadow_walks_from_hit_to_hit(x64, spans, expected):
    # UT 2026 (sphere_box.ray): a hit leaving a box attenuates by k_t^(distance since the hit
    # before it), so overlapping boxes along y in [1, 3] and [2, 4] give 0.5^1 * 0.25^1
    floor = rt.Box(rt.Material(diffuse=0.8), center=(0, -0.5, 0), size=(10, 1, 10))
    boxes = tuple(
        rt.Box(rt.Material(transmissive=kt), center=(0, (a + b) / 2, 0), size=(1, b - a, 1))
        for (a, b), kt in zip(spans, (0.5, 0.25))
    )
    light = rt.DirectionalLight((0, -1, 0), 1.0)
    cam = rt.Camera((0, 1, 6), look_at=(0, 0, 0), width=4, height=4)
    scene = rt.Scene(cam, (floor, *boxes), (light,), conventions=rt.UT2026)
    colour = one_ray(scene, (0.0, 0.5, 0.0), (0.0, -1.0, 0.0), depth=0)
    np.testing.assert_allclose(colour, 0.8 * expected, rtol=1e-9)


def test_the_last_hit_before_each_exit_by_pairs_and_by_sorting(x64, monkeypatch):
    """The UT 2026 walk's stretch before an exit ends at the last hit before it (or the start):
    compared all with all for a few objects, sorted for many; both the same, ties (an exit
    that is a hit) and rays that miss everything included."""
    from raytrace_jax import _intersect

    rng = np.random.default_rng(3)
    hits = np.round(rng.uniform(-1, 5, (64, 9)), 1)
    hits[hits < 0] = -np.inf  # no hit
    exits = np.where(rng.uniform(size=(64, 4)) < 0.3, np.inf, hits[:, :4])  # exits are hits
    hits[0], exits[0] = -np.inf, np.inf  # a ray that meets nothing
    cols = [jnp.asarray(hits[:, :5]), jnp.asarray(hits[:, 5:])]
    pairs = _intersect._last_before(cols, jnp.asarray(exits))
    monkeypatch.setattr(_intersect, "ALL_PAIRS", 0)
    sorted_ = _intersect._last_before(cols, jnp.asarray(exits))
    expected = [
        [max([0.0, *(h for h in row if h < e)]) for e in ex] for row, ex in zip(hits, exits)
    ]
    np.testing.assert_array_equal(pairs, expected)
    np.testing.assert_array_equal(sorted_, expected)


def test_opaque_shadow_mode_ignores_transmission(x64):
    scene = _shadow_scene((0.3, 0.5, 0.7))
    opaque = rt.Scene(
        scene.camera,
        scene.objects,
        scene.lights,
        scene.ambient,
        conventions=rt.Conventions(shadows="opaque"),
    )
    colour = one_ray(opaque, (0.0, 0.5, 0.0), (0.0, -1.0, 0.0), depth=0)
    np.testing.assert_allclose(colour, np.array([0.01, 0.02, 0.03]) + 0.1, rtol=1e-9)


def _small_world(extra=()):
    red = rt.Sphere(
        rt.Material(diffuse=(0.8, 0.1, 0.1), specular=0.5, shininess=30),
        center=(0.3, 0.0, -2.0),
        radius=0.7,
    )
    floor = rt.Box(rt.Material(diffuse=0.6, reflective=0.3), center=(0, -1.2, -1), size=(8, 0.2, 8))
    lights = (rt.PointLight((2, 3, 3), 1.0), rt.DirectionalLight((-1, -1, -1), (0.3, 0.3, 0.4)))
    cam = rt.Camera((0, 0.5, 4), look_at=(0, -0.3, -1), fov=40, width=24, height=20)
    return rt.Scene(cam, (red, floor, *extra), lights, ambient=0.1)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_invisible_glass(x64):
    glass = rt.Sphere(rt.Material(transmissive=1.0, index=1.0), center=(-0.2, 0.0, 0.5), radius=0.6)
    with_glass = rt.render(_small_world((glass,)), depth=6)
    without = rt.render(_small_world(), depth=4)  # the glass adds an entering and a leaving level
    assert np.abs(np.asarray(with_glass) - np.asarray(without)).max() < 1e-5


def _slab_scene(index, kt, target_center, target_radius, background=0.0):
    slab = rt.Box(rt.Material(transmissive=kt, index=index), rt.scale(100.0, 1.0, 100.0))
    target = rt.Sphere(rt.Material(emissive=1.0), center=target_center, radius=target_radius)
    cam = rt.Camera((0, 5, 0), viewdir=(0, -1, 0), updir=(0, 0, -1), width=4, height=4)
    return rt.Scene(cam, (slab, target), (), background=background)


def test_slab_lateral_shift_is_snell(x64):
    n, h, ti = 1.5, 1.0, math.radians(40.0)
    tt = math.asin(math.sin(ti) / n)
    shift = h * math.sin(ti - tt) / math.cos(tt)
    d = np.array([math.sin(ti), -math.cos(ti), 0.0])
    origin = np.array([0.0, 0.5, 0.0]) - 2.0 * d  # the ray enters the top face at x = 0
    # 3 units below the bottom face, on the exit ray: the entry point's line moved by `shift`
    # perpendicular to d, i.e. by shift / cos(ti) along x.
    below = 3.0
    exit_x = h * math.tan(tt)
    on_line = np.array([exit_x + below * math.tan(ti), -0.5 - below, 0.0])
    straight = np.array([(h + below) * math.tan(ti), -0.5 - below, 0.0])
    assert abs((straight[0] - on_line[0]) * math.cos(ti) - shift) < 1e-12
    r = 2e-3
    kt = 0.8
    hit = one_ray(_slab_scene(n, kt, on_line, r), origin, d)
    np.testing.assert_allclose(hit, kt * kt, rtol=1e-9)  # k_t at both surfaces
    for wrong in (straight, on_line + [3 * r / math.cos(ti), 0, 0], on_line - [3 * r, 0, 0]):
        assert np.all(one_ray(_slab_scene(n, kt, wrong, r), origin, d) == 0)


@pytest.mark.parametrize(
    "delta, escapes", [(-1e-7, True), (1e-7, False), (-1e-3, True), (1e-3, False)]
)
def test_total_internal_reflection_at_critical_angle(x64, delta, escapes):
    n = 1.5
    theta = math.asin(1 / n) + delta
    slab = rt.Box(rt.Material(transmissive=0.5, index=n), rt.scale(100.0, 1.0, 100.0))
    cam = rt.Camera((0, 5, 0), viewdir=(0, -1, 0), updir=(0, 0, -1), width=4, height=4)
    scene = rt.Scene(cam, (slab,), (), background=1.0)
    # from inside the slab up to its top face (y = 0.5) at `theta` from the normal
    colour = one_ray(scene, (0.0, 0.0, 0.0), (math.sin(theta), math.cos(theta), 0.0), depth=3)
    np.testing.assert_allclose(colour, 0.5 if escapes else 0.0, rtol=1e-12)


def test_mirror_square_shows_mirrored_scene(x64):
    mirror = rt.Square(
        rt.Material(reflective=1.0), rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(200)
    )
    ball = rt.Sphere(
        rt.Material(diffuse=(0.2, 0.6, 0.9), specular=0.5, shininess=20, ambient=0.3),
        center=(0.4, 4.0, -0.3),
        radius=1.0,
    )
    lights = (rt.PointLight((0.5, 1.0, 1.0), 1.0),)
    cam = rt.Camera(
        (0, 2, 0), viewdir=(0.05, -1, 0.1), updir=(0, 0, -1), fov=70, width=32, height=24
    )
    tight = rt.Conventions(ray_epsilon=1e-10)  # the same offsets in both scenes
    scene = rt.Scene(cam, (mirror, ball), lights, ambient=0.1, conventions=tight)
    # Through the mirror (the plane y = 0) the camera sees the mirror image of the world.
    flip = np.diag([1.0, -1.0, 1.0])
    mball = rt.Sphere(ball.material, center=flip @ np.array([0.4, 4.0, -0.3]), radius=1.0)
    mirrored = rt.Scene(
        cam, (mball,), (rt.PointLight((0.5, -1.0, 1.0), 1.0),), ambient=0.1, conventions=tight
    )
    a = np.asarray(rt.render(scene, depth=1))
    b = np.asarray(rt.render(mirrored, depth=0))
    assert b.max() > 0.2 and (b.max(-1) == 0).any()  # the ball and the background are in view
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_showcase_float32_matches_float64():
    from showcase import showcase_scene

    single = np.asarray(rt.render(showcase_scene(64, 64), depth=5))
    with jax.enable_x64(True):
        double = np.asarray(rt.render(showcase_scene(64, 64), depth=5))
    assert double.dtype == np.float64 and single.dtype == np.float32
    assert rmse(single, double) < 1e-4


def _equation_count(jaxpr: jax.extend.core.Jaxpr) -> int:
    """Equations in a jaxpr, counting those of sub-jaxprs (scan, cond, checkpoint, pjit)."""
    return sum(1 for _ in equations(jaxpr))


def test_program_size_does_not_grow_with_depth():
    from showcase import showcase_scene

    scene = showcase_scene(8, 8)
    features = Features.of(scene)
    o, d, pix = scene.camera.primary_rays()

    def count(depth, capacity):
        options = dict(features=features, depth=depth, capacity=capacity, threshold=0.0)
        fn = lambda s: trace(s, o, d, pix, None, 64, **options)
        return _equation_count(jax.make_jaxpr(fn)(scene).jaxpr)

    # compacted levels are one scan body: the program is the same for every depth >= 1, and
    # for every capacity (below 1, the primary level takes several steps of the same body)
    compacted = [count(depth, c) for depth in (1, 5) for c in (1.0, 0.3)]
    assert len(set(compacted)) == 1, compacted
    # the dense, uncompacted tree unrolls one program per level
    dense = np.array([count(depth, math.inf) for depth in range(0, 3)])
    assert np.all(np.diff(dense) > 0.8 * dense[0]), dense


def test_a_scene_built_inside_jit_prunes_as_outside():
    """`jax.jit(lambda kd: render(build(kd)))`: the values given as numbers stay known inside
    the jitted function, so the program has no branch that they rule out (jnp staged them as
    tracers: every object might reflect and transmit, 3x the edge-aware gradient's time)."""

    def build(kd, kt=0.0):
        ball = rt.Sphere(rt.Material(diffuse=kd, transmissive=kt), center=(0, 0, 0), radius=1)
        floor = rt.Square(rt.Material(diffuse=0.5), rt.translate(0, -1, 0))
        cam = rt.Camera((0, 0, 5), width=4, height=4)
        return rt.Scene(cam, (ball, floor), (rt.PointLight((2, 3, 4), 1.0),))

    scopes = lambda f, x: jaxpr_scopes(jax.make_jaxpr(f)(x).jaxpr)
    names = scopes(lambda kd: rt.render(build(kd), depth=3, capacity=1.0), 0.5)
    assert "Sphere" in names and not names & {"reflection", "refraction"}
    names = scopes(lambda kt: rt.render(build(0.5, kt), depth=3, capacity=1.0), 0.0)
    assert "refraction" in names and "reflection" not in names  # k_t traced: kept


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_dense_and_compacted_trees_agree(x64):
    from showcase import showcase_scene

    scene = showcase_scene(24, 24)
    compacted = rt.render(scene, depth=4)
    np.testing.assert_allclose(rt.render(scene, depth=4, capacity=math.inf), compacted, atol=1e-12)
    np.testing.assert_allclose(rt.render(scene, depth=4, capacity=0.3), compacted, atol=1e-12)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_spp_is_deterministic_and_box_filtered(x64):
    scene = _small_world()
    rt.render(scene, depth=1, spp=4)  # sizes the ray buffer: later renders are one program
    four = np.asarray(rt.render(scene, depth=1, spp=4))
    np.testing.assert_array_equal(four, np.asarray(rt.render(scene, depth=1, spp=4)))
    # spp = 4 is the mean of the 2x2 stratified sub-images: render at twice the resolution
    big = rt.Camera(scene.camera.position, look_at=(0, -0.3, -1), fov=40, width=48, height=40)
    fine = np.asarray(rt.render(rt.Scene(big, scene.objects, scene.lights, scene.ambient), depth=1))
    pooled = fine.reshape(20, 2, 24, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(four, pooled, atol=1e-9)


def test_program_models_only_what_the_scene_needs():
    import trimesh

    cam = rt.Camera((0, 0, 5), width=4, height=4)
    ball = rt.Sphere(rt.Material(diffuse=0.5), center=(0, 0, 0), radius=1)
    floor = rt.Square(
        rt.Material(diffuse=0.5), rt.translate(0, -1, 0) @ rt.rotate((1, 0, 0), -1.57)
    )
    light = (rt.PointLight((2, 3, 4), 1.0),)
    kr = lambda s: s.objects[0].material.reflective
    kt = lambda s: s.objects[0].material.transmissive

    def scopes(scene, traced=None):
        o, d, pix = scene.camera.primary_rays()

        def fn(scene, features):
            options = dict(features=features, depth=3, capacity=1.0, threshold=0.0)
            return trace(scene, o, d, pix, None, 16, **options)

        if traced is None:
            return jaxpr_scopes(jax.make_jaxpr(lambda s: fn(s, Features.of(scene)))(scene).jaxpr)

        # a traced leaf (being differentiated) keeps its branch, whatever its value now
        def run(x):
            s = eqx.tree_at(traced, scene, x)
            return fn(s, Features.of(s))

        return jaxpr_scopes(jax.make_jaxpr(run)(traced(scene)).jaxpr)

    plain = rt.Scene(cam, (ball, floor), light)
    names = scopes(plain)
    assert {"Sphere", "Square", "shadow_rays"} <= names
    assert not names & {"reflection", "refraction", "Box", "Cylinder", "Cone", "TriangleMesh"}
    assert "shadow_rays" not in scopes(rt.Scene(cam, (ball, floor), ()))
    mirror = eqx.tree_at(kr, plain, jnp.full(3, 0.5))
    assert "reflection" in scopes(mirror) and "refraction" not in scopes(mirror)
    glass = eqx.tree_at(kt, plain, jnp.full(3, 0.5))
    assert "refraction" in scopes(glass) and "reflection" not in scopes(glass)
    assert "refraction" in scopes(plain, traced=kt)  # k_t = 0 now, but being fitted
    blob = trimesh.creation.icosphere(subdivisions=2)  # 320 triangles: the BVH is used
    mesh = rt.TriangleMesh(blob.vertices, blob.faces, material=rt.Material(diffuse=0.5))
    o, d, pix = cam.primary_rays()
    with_mesh = rt.Scene(cam, (mesh, floor), light)
    options = dict(features=Features.of(with_mesh), depth=1, capacity=1.0, threshold=0.0)
    assert scene_bvh(with_mesh.objects) is not None
    fn = lambda s: trace(s, o, d, pix, None, 16, **options)
    names = jaxpr_scopes(jax.make_jaxpr(fn)(with_mesh).jaxpr)
    assert {"TriangleMesh", "bvh", "Square"} <= names and "Sphere" not in names


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_buffer_overflow_is_counted_retried_and_raised_under_jit(x64):
    from showcase import showcase_scene

    from raytrace_jax._programs import TraceOptions, render_program

    scene = showcase_scene(24, 24)
    features = Features.of(scene)
    dropped = lambda capacity: int(
        render_program(scene, TraceOptions(features, 4, capacity, 0.0), 1, None)[1].dropped
    )
    assert dropped(1.0) == 0  # the default buffer holds the showcase's rays
    assert dropped(0.1) > 0  # the count is reported, not hidden
    full = rt.render(scene, depth=4)
    np.testing.assert_array_equal(rt.render(scene, depth=4, capacity=0.1), full)  # retried
    with pytest.raises(Exception, match="ray buffer overflow"):
        jax.block_until_ready(jax.jit(lambda s: rt.render(s, depth=4, capacity=0.1))(scene))


def test_under_jit_what_is_closed_over_stays_pruned():
    """The documented way to say which coefficients stay zero under `jax.jit`: pass only what
    varies (`eqx.partition`), close over the rest. A jitted mesh render with the whole scene as
    its argument compiles reflection and refraction (traced k_r, k_t may become nonzero); with
    only the vertices traced it models what the eager render does."""
    import trimesh

    blob = trimesh.creation.icosphere(subdivisions=1)
    mesh = rt.TriangleMesh(blob.vertices, blob.faces, material=rt.Material(diffuse=0.5))
    scene = rt.Scene(
        rt.Camera((0, 0, 5), width=4, height=4), (mesh,), (rt.PointLight((2, 3, 4), 1.0),)
    )
    render = lambda s: rt.render(s, depth=3, capacity=1.0)
    whole = jaxpr_scopes(jax.make_jaxpr(render)(scene).jaxpr)
    assert {"reflection", "refraction"} <= whole
    spec = eqx.tree_at(lambda s: s.objects[0].vertices, jax.tree.map(lambda _: False, scene), True)
    varying, fixed = eqx.partition(scene, spec)
    closed = jaxpr_scopes(jax.make_jaxpr(lambda v: render(eqx.combine(v, fixed)))(varying).jaxpr)
    assert "TriangleMesh" in closed and not closed & {"reflection", "refraction"}


def test_every_loop_body_is_traced_once(monkeypatch):
    """A loop body whose output shapes are needed before the loop (to fill the steps it skips)
    is traced once, not once for its shapes and again inside the loop: here the search's step,
    a lattice chunk's signatures, a chunk of crossings and the edge function."""
    import raytrace_jax._edges as edges
    import raytrace_jax._search as search
    import raytrace_jax._signatures as signatures

    calls = {}

    def counted(module, name):
        original = getattr(module, name)

        def wrapper(*args, **kwargs):
            calls[name] = calls.get(name, 0) + 1
            return original(*args, **kwargs)

        monkeypatch.setattr(module, name, wrapper)

    for module, names in (
        (search, ("_buffered", "search_level")),
        (signatures, ("_node",)),
        (edges, ("signatures", "_in_chunks", "_on_segments", "_edge_values")),
    ):
        for name in names:
            counted(module, name)
    jax.clear_caches()  # the programs of an earlier test's trace of this scene are traced anew
    scene = rt.showcase_scene(16, 12)
    index = lambda s: s.objects[0].material.index
    loss = lambda v: rt.render(eqx.tree_at(index, scene, v), depth=2, gradients="edges").mean()
    jax.make_jaxpr(jax.grad(loss))(jnp.asarray(1.5))
    assert calls["search_level"] == calls["_buffered"] > 0, calls
    assert calls["_node"] == calls["signatures"] > 0, calls
    assert calls["_on_segments"] == calls["_in_chunks"] > 0, calls
    # each crossing's two ends, then the edge function h: for its root, slope and term
    assert calls["_edge_values"] <= 1 + 2 * calls["_in_chunks"], calls
