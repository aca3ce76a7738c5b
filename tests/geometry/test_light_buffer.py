"""The light buffer: a search through direction cells about a point, equal to testing every item."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import equations, jaxpr_scopes

import raytrace_jax as rt
from raytrace_jax.geometry import _group, _light_buffer
from raytrace_jax.geometry._light_buffer import candidate, candidates_of, light_buffer


def _listed(lo, hi, point, directions, **kw) -> np.ndarray:
    """Whether each box (k) is among each ray's (n) candidates: (n, k)."""
    buffer = light_buffer(point, lo, hi, **kw)
    first, count, most = candidates_of(buffer, directions, None)
    k, n = lo.shape[0], directions.shape[0]
    slots = jnp.broadcast_to(jnp.arange(int(most)), (n, int(most)))
    items = np.asarray(candidate(buffer, first, count, slots, k))
    listed = np.zeros((n, k + 1), bool)
    np.put_along_axis(listed, items, True, axis=1)
    return listed[:, :k], int(buffer.n_wide)


def _slab(lo, hi, point, directions) -> np.ndarray:
    """Whether the ray point + t d, t >= 0, meets each box (float64 slab test): (n, k)."""
    lo, hi, point, d = (np.asarray(x, np.float64) for x in (lo, hi, point, directions))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0, t1 = (lo[None] - point) * inv[:, None], (hi[None] - point) * inv[:, None]
    near = np.nanmax(np.minimum(t0, t1), axis=-1)
    far = np.nanmin(np.maximum(t0, t1), axis=-1)
    return far >= np.maximum(near, 0.0)


@pytest.mark.parametrize("resolutions", [(64, 16, 4), (8,)])
def test_every_box_a_ray_meets_is_among_its_candidates(resolutions):
    """Boxes of every size about a point (some around it, some across the cube's faces), rays
    aimed at their corners (grazing) and at random: no box a ray meets is missing from its
    cell's list, while most boxes are (the buffer prunes)."""
    rng = np.random.default_rng(1)
    k, n = 300, 8000
    centre = rng.uniform(-3, 3, (k, 3))
    half = rng.uniform(0.01, 0.3, (k, 3)) * rng.choice([1, 1, 1, 8], (k, 1))
    lo, hi = jnp.asarray(centre - half), jnp.asarray(centre + half)
    point = jnp.asarray([0.3, -0.2, 0.1])
    corner = centre + half * rng.choice([-1, 1], (k, 3)) * rng.uniform(0.99, 1.0, (k, 1))
    aim = np.concatenate([corner, centre])[rng.integers(0, 2 * k, n // 2)] - np.asarray(point)
    d = np.concatenate([aim, rng.normal(size=(n - n // 2, 3))])
    d = jnp.asarray(d / np.linalg.norm(d, axis=1, keepdims=True))
    listed, wide = _listed(lo, hi, point, d, resolutions=resolutions)
    meets = _slab(lo, hi, point, d)
    assert meets.sum() > 10_000
    assert not np.any(meets & ~listed)
    if resolutions != (8,):
        assert wide < k // 5 and listed.sum() < 0.2 * n * k


def test_the_two_sorts_give_one_buffer(monkeypatch):
    """(cell, item) pairs sorted as one packed key, or (beyond int32) stably by cell: the same
    lists."""
    rng = np.random.default_rng(2)
    centre, half = rng.uniform(-3, 3, (200, 3)), rng.uniform(0.01, 0.5, (200, 3))
    boxes = jnp.asarray(centre - half), jnp.asarray(centre + half)
    packed = light_buffer(jnp.zeros(3), *boxes)
    monkeypatch.setattr(_light_buffer, "PACKED_KEYS", 0)
    stable = light_buffer(jnp.zeros(3), *boxes)
    listed = int(packed.start[-1])  # the pairs after it are unlisted, in no order
    np.testing.assert_array_equal(packed.items[:listed], stable.items[:listed])
    for field in ("start", "wide", "n_wide"):
        np.testing.assert_array_equal(getattr(packed, field), getattr(stable, field))


def test_a_box_around_the_point_is_seen_everywhere_and_a_box_behind_nowhere():
    lo = jnp.asarray([[-1.0, -1.0, -1.0], [2.0, 2.0, 2.0]])
    hi = jnp.asarray([[1.0, 1.0, 1.0], [3.0, 3.0, 3.0]])
    away = jnp.asarray([[-1.0, -1.0, -1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]) / jnp.asarray(
        [[3**0.5], [1.0], [1.0]]
    )
    listed, wide = _listed(lo, hi, jnp.zeros(3), away)
    assert wide == 1 and listed[:, 0].all() and not listed[:, 1].any()


def _many_spheres(count=100, size=24, eye=(0, -5.0, 5.0)) -> rt.Scene:
    """Small spheres (a third mirrors, one of them glass) on a grid over a ground square, a point
    and a directional light."""
    rng = np.random.default_rng(0)
    k = int(np.ceil(np.sqrt(count)))
    objects = [rt.Square(rt.Material(diffuse=0.6, ambient=0.3), rt.scale(12))]
    for i in range(count):
        x, y = ((i % k + 0.5) / k - 0.5) * 4, ((i // k + 0.5) / k - 0.5) * 4
        colour = rng.uniform(0.2, 0.9, 3)
        glass = dict(transmissive=0.7, index=1.4) if i == count // 2 else {}
        material = rt.Material(
            diffuse=colour, specular=0.4, shininess=40, reflective=0.5 * (i % 3 == 0), **glass
        )
        r = 0.4 * 4 / k * (3 if i == 7 else 1)  # one large sphere: listed at a coarser level
        objects.append(rt.Sphere(material, center=(x, y, r), radius=r))
    lights = (
        rt.PointLight((2.0, -3.0, 6.0), (1.0, 1.0, 0.95), quadratic=0.002),
        rt.DirectionalLight((-0.3, 0.4, -1.0), (0.3, 0.3, 0.3)),
    )
    camera = rt.Camera(eye, look_at=(0, 0, 0), updir=(0, 0, 1), fov=45, width=size, height=size)
    return rt.Scene(camera, tuple(objects), lights, ambient=0.1)


def _same_records(scene, depth):
    paths = rt.search(scene, depth=depth)
    every = rt.search(scene, depth=depth, accelerate=False)
    record = paths.record
    hits = [np.asarray(level.hit).sum() for level in record.head]
    hits += [] if record.body is None else list(np.asarray(record.body.hit).sum(axis=-1))
    assert hits[0] > 0 and np.sum(hits[1:]) > 0  # primary and reflected rays hit spheres
    return jax.tree.all(
        jax.tree.map(lambda a, b: bool(jnp.all(a == b)), paths.record, every.record)
    )


def test_the_search_through_light_buffers_equals_testing_every_item(x64):
    """The render's record (every level's hits, the shadow rays' blockers and crossings, for a
    point and a directional light) is that of testing every sphere, in float64; the program
    searches through light buffers, building the eye's and the point light's once for all
    levels, outside the levels' steps (here two for the primary level, one for each other)."""
    scene = _many_spheres(count=_group.LIGHT_BUFFER_MIN_OBJECTS, size=16)
    assert _same_records(scene, depth=2)
    jaxpr = jax.make_jaxpr(lambda s: rt.search(s, depth=2, capacity=0.5).record)(scene).jaxpr
    assert "light_buffer" in jaxpr_scopes(jaxpr)
    # a build sorts one key per (face axis, item, cell of a SPAN x SPAN block)
    pairs = (3 * _group.LIGHT_BUFFER_MIN_OBJECTS * _light_buffer.SPAN**2,)

    def builds(j):
        return sum(
            e.primitive.name == "sort" and e.invars[0].aval.shape == pairs for e in equations(j)
        )

    steps = [e for e in equations(jaxpr) if e.primitive.name == "scan" and e.params["length"] == 4]
    levels = max(steps, key=lambda e: sum(1 for _ in equations(e.params["jaxpr"].jaxpr)))
    assert builds(jaxpr) == 2  # one for the eye, one for the lights
    assert builds(levels.params["jaxpr"].jaxpr) == 0


@pytest.mark.slow  # >= 30 s on 2 cores
def test_a_render_through_light_buffers_equals_testing_every_item(x64):
    """100 spheres, depth 3: the record and the image equal testing every sphere."""
    scene = _many_spheres()
    assert _same_records(scene, depth=3)
    image = rt.render(scene, depth=3)
    np.testing.assert_allclose(image, rt.render(scene, depth=3, accelerate=False), atol=1e-12)


def test_few_objects_compile_no_light_buffer():
    scene = _many_spheres(count=_group.LIGHT_BUFFER_MIN_OBJECTS - 1, size=8)
    jaxpr = jax.make_jaxpr(lambda s: rt.render(s, depth=2, capacity=1.0))(scene).jaxpr
    assert "light_buffer" not in jaxpr_scopes(jaxpr)


@pytest.mark.slow  # >= 30 s on 2 cores
def test_gradients_through_the_light_buffer_search_equal_testing_every_item(x64):
    """The search is integers only: the gradient of a loss with respect to the spheres'
    materials and the light is the same with and without the buffer."""
    scene = _many_spheres(size=12)

    def loss(scene, accelerate):
        return jnp.sum(rt.render(scene, depth=2, accelerate=accelerate) ** 2)

    a = jax.grad(loss)(scene, True)
    b = jax.grad(loss)(scene, False)
    assert jax.tree.all(jax.tree.map(lambda x, y: bool(jnp.allclose(x, y, atol=1e-10)), a, b))


@pytest.mark.slow  # >= 30 s on 2 cores
def test_a_batch_of_views_through_light_buffers_equals_testing_every_item(x64):
    """`render_batch` of views from other eyes (the buffers follow each view's eye)."""
    scenes = [_many_spheres(size=10, eye=e) for e in [(0, -5, 5), (4, 1, 3), (-1, 0.5, 6)]]
    images = rt.render_batch(scenes, depth=2)
    for scene, image in zip(scenes, images):
        np.testing.assert_allclose(image, rt.render(scene, depth=2, accelerate=False), atol=1e-12)


def test_the_build_traces_every_level_axis_and_face_at_once():
    # unrolled per level, axis and sign it was 4,000 equations a build, half the compile of a
    # scene of 100 spheres; as arrays (levels, axes, k, ...) its program is one for any levels
    lo, hi = jnp.zeros((50, 3)) - 0.1, jnp.zeros((50, 3)) + 0.1
    size = lambda resolutions: sum(
        1
        for _ in equations(
            jax.make_jaxpr(lambda p: light_buffer(p, lo, hi, 0.0, resolutions))(jnp.ones(3)).jaxpr
        )
    )
    assert size((64,)) == size((64, 16, 4)) == size((128, 64, 16, 4)) < 600
