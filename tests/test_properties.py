"""Property tests: random scenes (every primitive kind, random transforms, materials with extreme
values, both light kinds, random cameras) give finite images and finite gradients.

The structure is fixed, so one compiled program serves every example; values are random. Set
RAYTRACE_JAX_PROPERTY_EXAMPLES for more than the default 200.
"""

import math
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import raytrace_jax as rt

EXAMPLES = int(os.environ.get("RAYTRACE_JAX_PROPERTY_EXAMPLES", "200"))
unit = st.one_of(st.sampled_from([0.0, 1.0, 1e-7, 1 - 1e-7]), st.floats(0.0, 1.0))
rgb = st.tuples(unit, unit, unit)
index = st.one_of(st.sampled_from([1.0, 1.0001, 0.5, 10.0]), st.floats(0.2, 10.0))
coordinate = st.floats(-3.0, 3.0)
point = st.tuples(coordinate, coordinate, coordinate)
size = st.floats(0.05, 2.5)
angle = st.floats(-math.pi, math.pi)
axis = st.tuples(st.floats(0.1, 1), st.floats(-1, 1), st.floats(-1, 1))


@st.composite
def materials(draw):
    return rt.Material(
        emissive=draw(rgb),
        ambient=draw(rgb),
        diffuse=draw(rgb),
        specular=draw(rgb),
        reflective=draw(rgb),
        transmissive=draw(rgb),
        shininess=draw(st.one_of(st.just(0.0), st.floats(0.0, 500.0))),
        index=draw(index),
    )


@st.composite
def transforms(draw):
    c = draw(point)
    return (
        rt.translate(*c)
        @ rt.rotate(draw(axis), draw(angle))
        @ rt.scale(draw(size), draw(size), draw(size))
    )


@st.composite
def scenes(draw):
    m, t = materials, transforms
    objects = (
        rt.Sphere(draw(m()), draw(t())),
        rt.Box(draw(m()), draw(t())),
        rt.Square(draw(m()), draw(t())),
        rt.Cylinder(draw(m()), draw(t())),
        rt.Cone(
            draw(m()),
            draw(t()),
            height=draw(size),
            bottom_radius=draw(size),
            top_radius=draw(st.floats(0.0, 2.0)),
        ),
        rt.TriangleMesh(
            [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
            [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]],
            material=draw(m()),
            transform=draw(t()),
        ),
    )
    lights = (
        rt.PointLight(
            draw(point),
            draw(rgb),
            constant=draw(st.floats(0.0, 1.0)),
            linear=draw(st.floats(0.0, 1.0)),
            quadratic=draw(st.floats(0.01, 1.0)),
        ),
        rt.DirectionalLight(draw(axis), draw(rgb)),
    )
    eye = draw(st.tuples(st.floats(-6, 6), st.floats(-6, 6), st.floats(4, 8)))
    camera = rt.Camera(
        eye, look_at=draw(point), fov=draw(st.floats(10.0, 120.0)), width=5, height=4
    )
    return rt.Scene(camera, objects, lights, ambient=draw(rgb), background=draw(rgb))


@eqx.filter_jit
def _value_and_grad(scene):
    def loss(s):
        image = rt.render(s, depth=2, capacity=4.0)  # capacity 2^depth: no overflow possible
        return jnp.sum(image), image

    return eqx.filter_value_and_grad(loss, has_aux=True)(scene)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(scenes())
def test_random_scenes_have_finite_images_and_gradients(scene):
    (_, image), grads = _value_and_grad(scene)
    assert np.all(np.isfinite(np.asarray(image)))
    for leaf in jax.tree.leaves(eqx.filter(grads, eqx.is_inexact_array)):
        assert np.all(np.isfinite(np.asarray(leaf)))
