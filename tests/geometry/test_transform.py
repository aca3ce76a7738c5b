"""The affine transforms: analytic values, the same matrices known now and traced, gradients,
and no program compiled to build a scene's transforms."""

import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt


def test_rotation_about_z_by_a_quarter_turn_maps_x_to_y(x64):
    m = np.asarray(rt.rotate((0, 0, 2), math.pi / 2))
    np.testing.assert_allclose(m @ [1, 0, 0, 1], [0, 1, 0, 1], atol=1e-15)
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-15)


def test_translate_and_scale_are_the_textbook_matrices():
    t = np.asarray(rt.translate(1, 2, 3) @ rt.scale(2, 3, 4))
    expected = np.array([[2, 0, 0, 1], [0, 3, 0, 2], [0, 0, 4, 3], [0, 0, 0, 1]], np.float32)
    np.testing.assert_array_equal(t, expected)
    assert t.dtype == np.float32 and np.asarray(rt.scale(2)).diagonal().tolist() == [2, 2, 2, 1]


@pytest.mark.parametrize(
    "make", [lambda v: rt.rotate((1, 2, 3), v), lambda v: rt.translate(v, 1, -v), rt.scale]
)
def test_known_now_equals_traced_to_an_ulp(make):
    """Values known now are computed on the host in float64 and rounded once; traced ones in
    JAX's float: the two agree to float32's rounding."""
    known = np.asarray(make(0.7))
    traced = np.asarray(jax.jit(make)(jnp.float32(0.7)))
    np.testing.assert_allclose(known, traced, rtol=0, atol=4 * np.finfo(np.float32).eps)


def test_traced_rotation_has_the_analytic_derivative(x64):
    """d/dtheta of R(theta) e_x about z is (-sin theta, cos theta, 0)."""
    d = jax.jacfwd(lambda a: rt.rotate((0, 0, 1), a)[:3, 0])(0.3)
    np.testing.assert_allclose(d, [-math.sin(0.3), math.cos(0.3), 0], atol=1e-15)


def test_a_zero_axis_is_refused():
    with pytest.raises(ValueError, match="non-zero vector"):
        rt.rotate((0, 0, 0), 1.0)


def test_building_transforms_compiles_no_program():
    """Each eager jnp operation compiles a program the first time a process runs it (about 10
    ms each; a `.ray` file has dozens of transforms, read on every command): counted in a
    fresh process, where no earlier test has compiled them."""
    child = """
import raytrace_jax as rt
from jax import monitoring
compiled = []
monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: compiled.append(name.endswith("backend_compile_duration")))
rt.translate(0.25, -1.5, 3.125) @ rt.rotate((0.3, 1.7, -0.2), 0.61) @ rt.scale(1.1, 2.3, 0.7)
print(sum(compiled))
"""
    out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, check=True)
    assert int(out.stdout.split()[-1]) <= 2  # the two compositions `@`: JAX matmuls
