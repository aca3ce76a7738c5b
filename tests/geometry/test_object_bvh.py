"""The BVH over many analytic objects: Morton codes, the halving layout, and the search's record
against testing every object."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import jaxpr_scopes

import raytrace_jax as rt
from raytrace_jax._programs import search_image
from raytrace_jax.geometry import _group
from raytrace_jax.geometry._bvh import _morton, box_layout, refit

MANY = 64  # the BVH threshold in these tests (the default, 1,000 objects, compiles for minutes)


def test_morton_codes_interleave_the_cell_bits():
    rng = np.random.default_rng(0)
    points = rng.uniform(-3, 5, (200, 3))
    lo, hi = points.min(0), points.max(0)
    cells = np.clip(((points - lo) / (hi - lo) * 1024).astype(int), 0, 1023)
    expected = [
        sum(((int(c[axis]) >> b) & 1) << (3 * b + 2 - axis) for b in range(10) for axis in range(3))
        for c in cells
    ]
    np.testing.assert_array_equal(np.asarray(_morton(jnp.asarray(points))), expected)


@pytest.mark.parametrize("k", [1, 5, 64, 203])
def test_the_layout_partitions_the_items_and_its_boxes_hold_them(k):
    rng = np.random.default_rng(k)
    centre, half = rng.uniform(-10, 10, (k, 3)), rng.uniform(0.1, 1, (k, 3))
    lo, hi = jnp.asarray(centre - half), jnp.asarray(centre + half)
    layout = box_layout(lo, hi)
    bvh = refit(layout, jnp.stack([lo, hi], axis=1))
    order, start, count = (np.asarray(x) for x in (bvh.order, bvh.start, bvh.count))
    lo, hi = np.asarray(lo), np.asarray(hi)
    np.testing.assert_array_equal(np.sort(order), np.arange(k))  # a permutation
    covered = np.concatenate([order[s : s + c] for s, c in zip(start, count) if c > 0])
    np.testing.assert_array_equal(np.sort(covered), np.arange(k))  # each item in one leaf
    assert count.max() <= layout.leaf_size
    for i in np.flatnonzero(count):
        items = order[start[i] : start[i] + count[i]]
        assert np.all(np.asarray(bvh.lo[i]) <= lo[items])
        assert np.all(np.asarray(bvh.hi[i]) >= hi[items])
    np.testing.assert_array_equal(bvh.lo[0], lo.min(0))
    np.testing.assert_array_equal(bvh.hi[0], hi.max(0))
    assert 2**layout.depth >= k / layout.leaf_size  # halving: a balanced tree


def _crowd(count: int, width: int = 10) -> rt.Scene:
    """`count` small spheres and boxes (alternating) over a mirror-like floor, one light."""
    rng = np.random.default_rng(1)
    objects = [rt.Square(rt.Material(diffuse=0.4, reflective=0.5), rt.scale(8))]
    for i in range(count):
        material = rt.Material(diffuse=tuple(rng.uniform(0.2, 0.9, 3)), reflective=0.3 * (i % 2))
        x, y, z = rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0.1, 0.6)
        if i % 2:
            placed = rt.translate(x, y, z) @ rt.rotate((1, 1, 0), i) @ rt.scale(0.3)
            objects.append(rt.Box(material, placed))
        else:
            objects.append(rt.Sphere(material, center=(x, y, z), radius=0.2))
    cam = rt.Camera((0, -4, 4), look_at=(0, 0, 0), updir=(0, 0, 1), width=width, height=width)
    return rt.Scene(cam, tuple(objects), (rt.PointLight((1, -2, 5), 1.0),), ambient=0.1)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_a_crowd_record_equals_every_object_tested(x64, monkeypatch):
    """Primary, reflected and shadow rays among 2 x 70 objects: the record through the BVH (the
    layout built in the program from the traced transforms, under jit) equals testing every
    object, field by field."""
    monkeypatch.setattr(_group, "BVH_MIN_OBJECTS", MANY)
    scene = _crowd(2 * 70)
    options = rt.search(scene, depth=1).options._replace(capacity=2.0)
    searched = jax.jit(search_image, static_argnums=(1, 2))
    fast = searched(scene, options, 1)
    slow = searched(scene, options._replace(accelerate=False), 1)
    for a, b in zip(jax.tree.leaves(fast), jax.tree.leaves(slow)):
        np.testing.assert_array_equal(a, b)
    first = fast.head[0] if fast.head else jax.tree.map(lambda x: x[0], fast.body)
    hit, blocked = np.asarray(first.hit), np.asarray(first.blocked)
    assert np.asarray(first.group)[hit].min() < np.asarray(first.group)[hit].max()  # kinds
    assert 0 < blocked[0][hit].sum() < hit.sum()  # shadows: both cases


def test_only_groups_of_many_objects_are_searched_through_a_bvh(monkeypatch):
    monkeypatch.setattr(_group, "BVH_MIN_OBJECTS", MANY)
    # the camera's and the point light's rays go through light buffers, not the BVH
    monkeypatch.setattr(_group, "LIGHT_BUFFER_MIN_OBJECTS", 10**9)

    def scopes(scene, **options):
        program = jax.make_jaxpr(lambda s: rt.search(s, depth=0, capacity=1.0, **options).record)
        return jaxpr_scopes(program(scene).jaxpr)

    assert "bvh" in scopes(_crowd(2 * MANY))  # both kinds have enough
    assert "bvh" not in scopes(_crowd(2 * MANY), accelerate=False)
    assert "bvh" not in scopes(_crowd(MANY))  # 32 of each kind: tested one by one
