"""The ray buffer between levels (`_buffer.py`): counted slots filled from the front and the spare
chunk from the back, each step's runs written where the next level reads them, the primary
level in several steps, spare children only within their chunk."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.dtypes import float0

import raytrace_jax as rt
from raytrace_jax import _buffer

T, F = True, False


def _plan(size: int, per_level: int) -> _buffer.Schedule:
    return _buffer.Schedule.of_chunks(size, size, per_level, 1)


def _put(plan, steps):
    """The two levels' buffers after level-0 steps of (counted, spare) children, and the
    next level's counts (filled, spared); child i of step k has pixel 10 k + i."""
    like = rt._level.primary(jnp.zeros((4, 3)), jnp.ones((4, 3)), jnp.arange(4), None)
    buffers, filled, spared = _buffer.empty_buffers(like, plan), jnp.int32(0), jnp.int32(0)
    for k, (counted, spare) in enumerate(steps):
        children = like._replace(pixel=10 * k + jnp.arange(len(counted)))
        placed, filled, spared = _buffer.slots(
            jnp.array(counted), jnp.array(spare), filled, spared, plan
        )
        buffers = _buffer.put(buffers, plan, jnp.int32(0), placed, children)
    return buffers, like, int(filled), int(spared)


def _level_one(plan, buffers, like, filled, spared) -> list:
    """The pixels of level 1's held rays, chunk by chunk (-1: a free slot)."""
    primary = _buffer.primary_chunks(like, plan.size)
    chunks = []
    for c in range(plan.per_level + 1):
        pixel = _buffer.step_rays(primary, plan, 1, c, buffers).pixel
        chunks.append(np.where(_buffer.held(plan, c, filled, spared), pixel, -1).tolist())
    return chunks


def test_counted_children_fill_from_the_front_and_spare_ones_their_chunk_from_the_back():
    plan = _buffer.Schedule.of_chunks(4, 4, 1, 1)  # 4 counted slots and a spare chunk of 4
    steps = [([T, F, T, F], [F, T, F, T]), ([T, T, F, F], [F, F, T, F])]
    buffers, like, filled, spared = _put(plan, steps)
    assert (filled, spared) == (4, 3)
    # the next level reads the counted in order, the spare ones from the back down
    assert _level_one(plan, buffers, like, filled, spared) == [[0, 2, 10, 11], [-1, 12, 3, 1]]
    # past the counted slots, counted children are counted (the overflow), not kept
    buffers, like, filled, spared = _put(plan, [*steps, ([T, T, F, F], [F] * 4)])
    assert (filled, spared) == (6, 3)
    assert _level_one(plan, buffers, like, filled, spared) == [[0, 2, 10, 11], [-1, 12, 3, 1]]


def test_spare_children_stay_within_the_spare_chunk():
    plan = _buffer.Schedule.of_chunks(4, 2, 3, 1)  # 6 counted slots and a spare chunk of 2
    buffers, like, filled, spared = _put(plan, [([T, F, F, F], [F, T, T, T])])
    assert (filled, spared) == (1, 2)
    chunks = _level_one(plan, buffers, like, filled, spared)
    assert chunks == [[0, -1], [-1, -1], [-1, -1], [2, 1]]


def _held_tangents(put, plan, levels, spend: bool = False) -> np.ndarray:
    """The origin tangents (chunks, size, 3) of the held rays of the level after `levels` (0 at
    free slots), from buffers whose tangents are 0, after each level's steps (chunk traced,
    counted children, spare children) wrote children whose origins have random tangents with
    `put`, then (`spend`) set the traced chunk's tangents to 0 (`spent`)."""
    m = 2 * plan.size
    like = rt._level.primary(jnp.zeros((m, 3)), jnp.ones((m, 3)), jnp.arange(m), None)
    floating = lambda x: jnp.issubdtype(x.dtype, jnp.floating)
    tangent = lambda x: jnp.zeros_like(x) if floating(x) else np.zeros(x.shape, float0)
    buffers = _buffer.empty_buffers(like, plan)
    d_buffers = jax.tree.map(tangent, buffers)
    for level, steps in enumerate(levels):
        filled, spared, level = jnp.int32(0), jnp.int32(0), jnp.int32(level)
        for k, (chunk, counted, spare) in enumerate(steps):
            d_origin = jax.random.normal(jax.random.key(10 * int(level) + k), (m, 3))
            d_children = jax.tree.map(tangent, like)._replace(origin=d_origin)
            placed, filled, spared = _buffer.slots(
                jnp.array(counted), jnp.array(spare), filled, spared, plan
            )
            write = lambda b, c: put(b, plan, level, placed, c)
            buffers, d_buffers = jax.jvp(write, (buffers, like), (d_buffers, d_children))
            if spend:
                spent = lambda b: _buffer.spent(b, plan, level, jnp.int32(chunk))
                buffers, d_buffers = jax.jvp(spent, (buffers,), (d_buffers,))
    # the buffers' origin tangents, as rays (their other fields' tangents are float0)
    origins = lambda b: b._replace(
        pixel=jnp.zeros(b.origin.shape[:-1], jnp.int32), active=jnp.zeros(b.origin.shape[:-1], bool)
    )
    d_buffers = _buffer.Buffers(*(origins(b) for b in d_buffers))
    primary = _buffer.primary_chunks(like, plan.size)
    chunks = []
    for c in range(plan.per_level + 1):
        d = _buffer.step_rays(primary, plan, len(levels), c, d_buffers).origin
        chunks.append(np.where(_buffer.held(plan, c, filled, spared)[:, None], d, 0))
    return np.stack(chunks)


_kept = lambda *args: _buffer.put_kept(*args, jnp.bool_(True))


def test_the_replays_writes_add_the_tangents_of_the_children_they_keep_only():
    """Two steps whose windows overlap (the second's counted children start where the first's
    end, its spare ones below the first's): `put_kept`, which adds the kept children's
    tangents, leaves every held slot the tangent that `put`'s overwrites give it."""
    plan = _buffer.Schedule.of_chunks(4, 4, 2, 1)  # 8 counted slots and a spare chunk of 4
    steps = [
        (0, [T, F, T, F, F, F, F, T], [F, T, F, T, F, F, T, F]),
        (1, [T, T, F, F, T, F, F, F], [F, F, T, F, F, T, F, F]),
    ]
    written = _held_tangents(_buffer.put, plan, [steps])
    assert np.sum(np.any(written != 0, axis=-1)) == 10  # 6 counted and 4 spare children held
    np.testing.assert_array_equal(_held_tangents(_kept, plan, [steps]), written)


def test_slots_written_again_two_levels_on_hold_only_their_new_childrens_tangents():
    """Three levels: the third writes the side the first wrote. With each traced chunk's
    tangents set to 0 (`spent`), `put_kept`'s additions give the held slots of level 3 the
    tangents of `put`'s overwrites; without, they keep level 1's too."""
    plan = _buffer.Schedule.of_chunks(4, 4, 2, 3)
    none = [F] * 8
    levels = [
        [(0, [T, F, T, F, F, F, F, T], [F, T, F, T, F, F, T, F])],
        [
            (0, [T, T, F, F, T, F, F, F], [F, F, T, F, F, T, F, F]),
            (1, [F, T, T, F, F, F, F, F], none),
            (2, [T, F, F, F, F, F, F, F], [F, F, F, F, F, F, F, T]),  # the spare chunk
        ],
        [
            (0, [F, T, F, T, T, F, F, F], [T, F, F, F, F, F, F, F]),
            (1, [T, T, T, F, F, F, F, F], none),
            (2, none, [F, F, F, T, F, F, F, F]),
        ],
    ]
    written = _held_tangents(_buffer.put, plan, levels)
    assert np.sum(np.any(written != 0, axis=-1)) == 8
    np.testing.assert_array_equal(_held_tangents(_kept, plan, levels, spend=True), written)
    assert np.abs(_held_tangents(_kept, plan, levels) - written).max() > 0.1


def test_a_level_is_traced_in_chunks_and_empty_chunks_are_skipped(x64):
    """A 64 x 64 image of two mirrors with a buffer of two chunks of MIN_CHUNK: half the
    primary rays reflect, into level 1's first chunk; its second chunk, its spare chunk (the
    k_r = 0 mirror is concrete: no spare ray) and level 2 (the wall reflects nothing) record
    no ray. The image is the dense tree's."""
    scene = _two_mirrors()
    camera = rt.Camera((0, 0, 2), look_at=(0, 0, 0), width=64, height=64)
    scene = eqx.tree_at(lambda s: s.camera, scene, camera)
    paths = rt.search(scene, depth=2, capacity=2 * _buffer.MIN_CHUNK / 64**2)
    plan = paths.record.schedule()
    assert (plan.per_level, plan.size) == (2, _buffer.MIN_CHUNK)
    active = np.asarray(paths.record.body.active).sum(axis=1)
    np.testing.assert_array_equal(plan.level, [0, 1, 1, 1, 2, 2, 2])  # and a spare chunk
    np.testing.assert_array_equal(active, [4096, 2048, 0, 0, 0, 0, 0])
    dense = rt.render(scene, depth=2, capacity=math.inf)
    np.testing.assert_allclose(rt.replay(scene, paths), dense, rtol=0, atol=1e-12)


@pytest.mark.slow  # 26 s on 2 cores; test_batch.py::test_vmap_of_render_equals_render_batch vmaps
def test_vmapped_scenes_whose_levels_fill_different_chunks_render_as_each_alone(x64):
    """Under vmap a step runs where any scene's chunk holds a ray: with k_r = 0.5 on one mirror
    level 1 fills one chunk, on both mirrors two. Each scene's image and gradient are its own."""
    base = eqx.tree_at(
        lambda s: s.camera,
        _two_mirrors(),
        rt.Camera((0, 0, 2), look_at=(0, 0, 0), width=64, height=64),
    )
    k_r = lambda s: s.objects[0].material.reflective
    capacity = 2 * _buffer.MIN_CHUNK / 64**2

    def image(k):
        return rt.render(eqx.tree_at(k_r, base, jnp.full(3, k)), depth=2, capacity=capacity)

    ks = jnp.array([0.0, 0.5])
    loss = lambda k: jnp.sum(image(k) + image(k) ** 2)  # linear too: the mirrors are in shadow
    mapped, grads = jax.vmap(image)(ks), jax.vmap(jax.grad(loss))(ks)
    for i, k in enumerate(ks):
        dense = rt.render(eqx.tree_at(k_r, base, jnp.full(3, k)), depth=2, capacity=math.inf)
        np.testing.assert_allclose(mapped[i], dense, rtol=0, atol=1e-12)
        np.testing.assert_allclose(grads[i], jax.grad(loss)(k), rtol=1e-10)
    assert float(grads[0]) != 0 and float(jnp.abs(mapped[1] - mapped[0]).max()) > 0.1


def _two_mirrors():
    """A mirror of k_r = 0 (x < 0) and one of k_r = 0.5 (x > 0) under an emissive wall."""
    wall = rt.Square(rt.Material(emissive=(0.2, 0.5, 0.7)), rt.translate(0, 0, 3) @ rt.scale(50))
    off = rt.Square(rt.Material(diffuse=0.3), rt.translate(-25, 0, 0) @ rt.scale(50))
    on = rt.Square(rt.Material(diffuse=0.3, reflective=0.5), rt.translate(25, 0, 0) @ rt.scale(50))
    camera = rt.Camera((0, 0, 2), look_at=(0, 0, 0), width=2, height=2)
    return rt.Scene(camera, (off, on, wall), (rt.DirectionalLight((0, 0, -1), 1.0),))


def test_spare_children_fill_only_their_own_chunk(x64):
    """Eight rays, two on the k_r = 0.5 mirror and six on the k_r = 0 one; capacity 0.25 (two
    counted slots and a spare chunk of two): the primary level takes four steps. The two
    counted children fit, with the image of the dense tree; two of the six spare ones fit, so
    d(sum)/d(k_r) at k_r = 0 sees two reflections of the wall."""
    scene = _two_mirrors()
    x = np.array([-1, -2, 1, 2, -3, -4, -5, -6], float)  # off, off, on, on, then off
    origins = np.stack([x, np.zeros(8), np.ones(8)], 1)
    directions = np.tile([0.0, 0.0, -1.0], (8, 1))
    kr = lambda s: s.objects[0].material.reflective

    def total(k, capacity):
        colours = rt.trace_rays(eqx.tree_at(kr, scene, k), origins, directions, depth=1,
                                capacity=capacity)  # fmt: skip
        return jnp.sum(colours), colours

    grads, colours = {}, {}
    for capacity in (0.25, math.inf):
        grads[capacity], colours[capacity] = jax.grad(total, has_aux=True)(jnp.zeros(3), capacity)
    wall = np.array([0.2, 0.5, 0.7])
    np.testing.assert_allclose(grads[math.inf], 6 * wall, rtol=1e-12)  # every spare child
    np.testing.assert_allclose(grads[0.25], 2 * wall, rtol=1e-12)  # the two that fit
    np.testing.assert_allclose(colours[0.25], colours[math.inf], atol=1e-12)
    lit = np.asarray(colours[0.25])
    assert np.all(lit[[2, 3]] > lit[[0, 1, 4, 5, 6, 7]][:, None])  # the counted reflections are in


@pytest.mark.slow  # two float64 programs of about 12 s each; the default run tests the rules above
def test_tangents_through_chunks_that_share_windows_and_slots_are_the_dense_trees(x64, monkeypatch):
    """Chunks of 32 rays (a 20 x 14 showcase at depth 3): several steps of a level write
    overlapping windows, level 3 reads the slots level 1 read, and the red sphere's traced
    k_r = 0 makes spare children. With respect to the glass's index, the mirror's and the red
    sphere's k_r and the light's position, the gradient of a weighted sum of the image is the
    dense tree's (no buffer), and the forward tangents agree with it (sum(w * jvp(t)) =
    grad . t)."""
    monkeypatch.setattr(_buffer, "MIN_CHUNK", 32)
    jax.clear_caches()  # no program traced with other chunks
    base = rt.showcase_scene(20, 14)
    leaves = lambda s: (
        s.objects[3].material.index,
        s.objects[2].material.reflective,
        s.objects[4].material.reflective,
        s.lights[0].position,
    )
    theta = tuple(jnp.asarray(x, float) for x in leaves(base))
    weights = jax.random.uniform(jax.random.key(0), (14, 20, 3), float)
    image = lambda t, capacity: rt.render(eqx.tree_at(leaves, base, t), depth=3, capacity=capacity)
    loss = lambda t, capacity: jnp.sum(weights * image(t, capacity))

    record = jax.jit(lambda t: rt.search(eqx.tree_at(leaves, base, t), depth=3).record)(theta)
    placed, plan = record.body.next, record.schedule()
    keeping = np.asarray(placed.fronts) > 0
    assert plan.size == 32 and int(record.dropped) == 0
    assert all(np.sum(keeping[plan.level == level]) >= 2 for level in (0, 1))  # shared windows
    assert np.sum(placed.backs) > 0  # spare children kept

    tangent = (jnp.array(0.3), jnp.array([1.0, -0.5, 0.2]), jnp.full(3, 0.7), jnp.ones(3))
    buffered = jax.jit(
        lambda t: (jax.grad(loss)(t, 1.0), jax.jvp(lambda t: image(t, 1.0), (t,), (tangent,))[1])
    )
    grad, forward = buffered(theta)
    dense = jax.jit(jax.grad(loss), static_argnums=1)(theta, math.inf)
    for g, d in zip(grad, dense):
        np.testing.assert_allclose(g, d, rtol=1e-10, atol=1e-12)
    along = sum(jnp.vdot(g, t) for g, t in zip(grad, tangent))
    np.testing.assert_allclose(jnp.sum(weights * forward), along, rtol=1e-10)
    assert float(jnp.abs(dense[2]).min()) > 0.01  # the spare reflections' gradient is in
