"""The ray buffer between levels (`_buffer.py`): slots filled from both ends, the primary level
in several steps, spare children only in the slots the counted ones leave."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import raytrace_jax as rt
from raytrace_jax import _buffer

T, F = True, False


def test_counted_children_fill_from_the_front_and_spare_ones_from_the_back():
    cap, zero = 4, jnp.int32(0)
    dest, filled, spared = _buffer.slots(
        jnp.array([T, F, T, F]), jnp.array([F, T, F, T]), zero, zero, cap, cap
    )
    np.testing.assert_array_equal(dest, [0, 3, 1, 2])
    assert (int(filled), int(spared)) == (2, 2)
    # a later step of the same level: its counted children take the spare ones' slots, its
    # spare child finds no room (out of range: cap + its index)
    dest, filled, spared = _buffer.slots(
        jnp.array([T, T, F, F]), jnp.array([F, F, T, F]), filled, spared, cap, cap
    )
    np.testing.assert_array_equal(dest, [2, 3, 4 + 2, 4 + 3])
    assert (int(filled), int(spared)) == (4, 2)
    np.testing.assert_array_equal(_buffer.held(0, cap, cap, filled, spared), [T, T, T, T])
    # past cap, counted children are counted (the overflow) but have no slot
    dest, filled, _ = _buffer.slots(jnp.array([T, T]), jnp.array([F, F]), filled, zero, cap, cap)
    np.testing.assert_array_equal(dest, [4, 5])
    assert int(filled) == 6


def test_spare_children_stay_within_the_last_chunk():
    """Spare children take the back slots only within `room` (the buffer's last chunk)."""
    dest, filled, spared = _buffer.slots(
        jnp.array([T, F, F, F]), jnp.array([F, T, T, T]), jnp.int32(0), jnp.int32(0), 6, 2
    )
    np.testing.assert_array_equal(dest, [0, 5, 4, 6 + 3])
    assert (int(filled), int(spared)) == (1, 2)


def test_a_level_is_traced_in_chunks_and_empty_chunks_are_skipped(x64):
    """A 64 x 64 image of two mirrors with a buffer of two chunks of MIN_CHUNK: half the
    primary rays reflect, into level 1's first chunk; its second chunk and level 2 (the wall
    reflects nothing) record no ray. The image is the dense tree's."""
    scene = _two_mirrors()
    camera = rt.Camera((0, 0, 2), look_at=(0, 0, 0), width=64, height=64)
    scene = eqx.tree_at(lambda s: s.camera, scene, camera)
    paths = rt.search(scene, depth=2, capacity=2 * _buffer.MIN_CHUNK / 64**2)
    plan = paths.record.schedule()
    assert (plan.per_level, plan.size) == (2, _buffer.MIN_CHUNK)
    active = np.asarray(paths.record.body.active).sum(axis=1)
    np.testing.assert_array_equal(plan.level, [0, 1, 1, 2, 2])
    np.testing.assert_array_equal(active, [4096, 2048, 0, 0, 0])
    dense = rt.render(scene, depth=2, capacity=math.inf)
    np.testing.assert_allclose(rt.replay(scene, paths), dense, rtol=0, atol=1e-12)


def _two_mirrors():
    """A mirror of k_r = 0 (x < 0) and one of k_r = 0.5 (x > 0) under an emissive wall."""
    wall = rt.Square(rt.Material(emissive=(0.2, 0.5, 0.7)), rt.translate(0, 0, 3) @ rt.scale(50))
    off = rt.Square(rt.Material(diffuse=0.3), rt.translate(-25, 0, 0) @ rt.scale(50))
    on = rt.Square(rt.Material(diffuse=0.3, reflective=0.5), rt.translate(25, 0, 0) @ rt.scale(50))
    camera = rt.Camera((0, 0, 2), look_at=(0, 0, 0), width=2, height=2)
    return rt.Scene(camera, (off, on, wall), (rt.DirectionalLight((0, 0, -1), 1.0),))


def test_spare_children_take_only_the_slots_the_counted_ones_leave(x64):
    """Eight rays, four on each mirror; capacity 0.75 (6 slots): the primary level takes two
    steps. The four counted children all fit, with the image of the dense tree; two of the four
    spare ones fit, so d(sum)/d(k_r) at k_r = 0 sees two reflections of the wall."""
    scene = _two_mirrors()
    x = np.array([-1, -2, 1, 2, -3, -4, 3, 4], float)  # off, off, on, on, off, off, on, on
    origins = np.stack([x, np.zeros(8), np.ones(8)], 1)
    directions = np.tile([0.0, 0.0, -1.0], (8, 1))
    kr = lambda s: s.objects[0].material.reflective

    def total(k, capacity):
        colours = rt.trace_rays(eqx.tree_at(kr, scene, k), origins, directions, depth=1,
                                capacity=capacity)  # fmt: skip
        return jnp.sum(colours), colours

    grads, colours = {}, {}
    for capacity in (0.75, math.inf):
        grads[capacity], colours[capacity] = jax.grad(total, has_aux=True)(jnp.zeros(3), capacity)
    wall = np.array([0.2, 0.5, 0.7])
    np.testing.assert_allclose(grads[math.inf], 4 * wall, rtol=1e-12)  # every spare child
    np.testing.assert_allclose(grads[0.75], 2 * wall, rtol=1e-12)  # the two that fit
    np.testing.assert_allclose(colours[0.75], colours[math.inf], atol=1e-12)
    lit = np.asarray(colours[0.75])
    assert np.all(lit[[2, 3, 6, 7]] > lit[[0, 1, 4, 5]])  # the counted reflections are in
