"""Stacking many objects' arrays in a program (`_stacking.py`) and what a render pays per object."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import equations, look_down_z

import raytrace_jax as rt
from raytrace_jax._programs import render_image, trace_options
from raytrace_jax._scene import Features
from raytrace_jax._stacking import FAN_IN, stack


@pytest.mark.parametrize("count", [1, FAN_IN, FAN_IN + 1, 1000])
@pytest.mark.parametrize("shape", [(), (3,), (4, 4)])
def test_stack_equals_jnp_stack_eagerly_and_under_jit(count, shape):
    rng = np.random.default_rng(count)
    xs = [jnp.asarray(rng.normal(size=shape), jnp.float32) for _ in range(count)]
    expected = np.stack([np.asarray(x) for x in xs])
    np.testing.assert_array_equal(stack(xs), expected)
    np.testing.assert_array_equal(jax.jit(stack)(xs), expected)


def test_stack_has_no_operation_per_array_and_no_wide_concatenation():
    xs = [jnp.full((3,), float(i)) for i in range(1000)]
    eqns = list(equations(jax.make_jaxpr(stack)(xs).jaxpr))
    concatenations = [e for e in eqns if e.primitive.name == "concatenate"]
    assert max(len(e.invars) for e in concatenations) <= FAN_IN
    assert len(eqns) < 1000 / FAN_IN * 2 + 10, len(eqns)  # 32 + 1 concatenations, barriers


def test_host_values_stack_into_one_constant():
    values = [1.0] * 100 + [np.float32(2.0)]
    assert not jax.make_jaxpr(lambda: stack(values))().jaxpr.eqns
    np.testing.assert_array_equal(jax.jit(lambda: stack(values))(), [1.0] * 100 + [2.0])


def test_gradients_and_vmap_pass_through_the_barriers():
    xs = [jnp.full((3,), float(i)) for i in range(100)]
    w = jnp.arange(300.0).reshape(100, 3)
    grads = jax.jit(jax.grad(lambda xs: jnp.sum(w * stack(xs) ** 2)))(xs)
    np.testing.assert_allclose(jnp.stack(grads), 2 * w * jnp.stack(xs))
    batched = jax.vmap(lambda a: stack([a * i for i in range(100)]))(jnp.ones((5, 3)))
    np.testing.assert_array_equal(
        batched, np.broadcast_to(np.arange(100.0)[None, :, None], (5, 100, 3))
    )


def _spheres(count: int) -> rt.Scene:
    material = lambda i: rt.Material(diffuse=(0.5, 0.1 * (i % 7), 0.2), shininess=10.0 + i)
    objects = tuple(
        rt.Sphere(material(i), center=(i % 20 * 0.1, i // 20 * 0.1, 0.0), radius=0.04)
        for i in range(count)
    )
    return rt.Scene(look_down_z(8, 8), objects, (rt.PointLight((0.0, 0.0, 4.0)),))


def test_a_render_program_joins_at_most_fan_in_arrays_at_once_and_adds_little_per_object():
    # XLA:CPU's compile grows faster than linearly in the operands of one concatenation: the
    # objects' transforms and materials must be stacked in a tree (before, one stack of 300).
    def program(n):
        scene = _spheres(n)
        options = trace_options(Features.of(scene), rt.RenderOptions(depth=2, capacity=1.0))
        return list(equations(jax.make_jaxpr(lambda s: render_image(s, options, 1))(scene).jaxpr))

    small, large = program(100), program(300)  # both above the light buffers' threshold
    joins = [e for e in large if e.primitive.name in ("concatenate", "stack")]
    assert max(len(e.invars) for e in joins) <= FAN_IN
    # 10 leaves per sphere; the trees' nodes and barriers add about 10 / 32 per sphere
    assert (len(large) - len(small)) / 200 <= 0.5, (len(small), len(large))
