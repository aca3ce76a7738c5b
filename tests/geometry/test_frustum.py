"""Cylinders and cones: the side normal, how open (uncapped) ones cast shadows, and the capped
solid's interval along a line (its rims closed to rays)."""

import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import one_ray

import raytrace_jax as rt

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from solid_rims import rim_misses  # noqa: E402  (the benchmark's rays)


@pytest.mark.parametrize("normal, z_factor", [("gradient", 1.0), ("sbt", 2.0)])
def test_cone_side_normal(x64, normal, z_factor):
    # r(z) = 1 - z / 2: the ray along -x at height z meets the side at x = r(z), where the surface
    # gradient of x^2 + y^2 - r(z)^2 is (2 r, 0, 2 r k) ~ (1, 0, 0.5) with k = -1/2.
    cone = rt.Cone(height=2.0, bottom_radius=1.0, top_radius=0.0, normal=normal)
    z = 0.6
    t, n = rt.Cone.candidates(cone.params(), np.array([3.0, 0.0, z]), np.array([-1.0, 0.0, 0.0]))
    j = int(np.argmin(np.where(np.asarray(t) > 0, t, np.inf)))
    np.testing.assert_allclose(float(t[j]), 3.0 - (1.0 - z / 2), rtol=1e-12)
    expected = np.array([1.0, 0.0, 0.5 * z_factor])
    np.testing.assert_allclose(
        np.asarray(n[j]) / np.linalg.norm(n[j]), expected / np.linalg.norm(expected), rtol=1e-12
    )


def _tube_scene(conventions, light_towards):
    """An uncapped tube x^2 + y^2 = 1, z in [0, 4] (diffuse 0.5) and a floor square at x = -3
    facing +x, lit by a directional light travelling along `light_towards`."""
    tube = rt.Cylinder(rt.Material(diffuse=0.5), rt.scale(1.0, 1.0, 4.0), capped=False)
    floor = rt.Square(
        rt.Material(diffuse=0.25),
        rt.translate(-3.0, 0.0, 2.0) @ rt.rotate((0, 1, 0), np.pi / 2) @ rt.scale(10.0),
    )
    light = rt.DirectionalLight(light_towards, 1.0)
    cam = rt.Camera((0, 0, 10), look_at=(0, 0, 0), width=4, height=4)
    return rt.Scene(cam, (tube, floor), (light,), conventions=conventions)


@pytest.mark.parametrize("conventions", [rt.LECTURE, rt.UT2026], ids=["lecture", "ut2026"])
def test_open_tube_shadows(x64, conventions):
    ut = conventions is rt.UT2026
    # light from +x (travelling along -x): the inner wall at x = -1, seen from the axis, faces it
    # through the wall at x = +1
    scene = _tube_scene(conventions, (-1.0, 0.0, 0.0))
    inner = one_ray(scene, (0.0, 0.0, 2.0), (-1.0, 0.0, 0.0), depth=0)
    np.testing.assert_allclose(inner, 0.5 if ut else 0.0, atol=1e-12)
    # the floor behind the tube: its shadow ray crosses both walls
    floor = one_ray(scene, (-2.0, 0.0, 2.0), (-1.0, 0.0, 0.0), depth=0)
    np.testing.assert_allclose(floor, 0.25 if ut else 0.0, atol=1e-12)
    # the outer wall at x = +1 faces the light in both conventions
    outer = one_ray(scene, (3.0, 0.0, 2.0), (-1.0, 0.0, 0.0), depth=0)
    np.testing.assert_allclose(outer, 0.5, atol=1e-12)
    if ut:  # (the lecture's one-sided diffuse is 0 here whatever the shadow)
        # light from -x: the same inner point has the light behind its normal; two-sided diffuse
        # would light it, but the shadow ray starts inside the tube and is absorbed
        scene = _tube_scene(conventions, (1.0, 0.0, 0.0))
        inner = one_ray(scene, (0.0, 0.0, 2.0), (-1.0, 0.0, 0.0), depth=0)
        np.testing.assert_allclose(inner, 0.0, atol=1e-12)


SOLIDS = {
    "cylinder": lambda capped: rt.Cylinder(capped=capped),
    "cone": lambda capped: rt.Cone(height=1.5, bottom_radius=1.0, top_radius=0.4, capped=capped),
    "cone_to_a_point": lambda capped: rt.Cone(
        height=1.0, bottom_radius=0.0, top_radius=0.8, capped=capped
    ),
}


def _sizes(kind):
    """(height, bottom radius, top radius) of `SOLIDS[kind]`."""
    return {"cylinder": (1.0, 1.0, 1.0), "cone": (1.5, 1.0, 0.4)}.get(kind, (1.0, 0.0, 0.8))


def _beyond_side(kind, p):
    """r(z) - sqrt(x^2 + y^2) at object-space points p (..., 3): > 0 within the side."""
    h, r0, r1 = _sizes(kind)
    return r0 + (r1 - r0) * p[..., 2] / h - np.hypot(p[..., 0], p[..., 1])


def _in_slab(kind, p):
    return (p[..., 2] >= 0) & (p[..., 2] <= _sizes(kind)[0])


def _inside(kind, p):
    """Whether object-space points p (..., 3) lie in the capped solid, from its definition."""
    return _in_slab(kind, p) & (_beyond_side(kind, p) >= 0)


def _lines_and_samples(kind, capped):
    """400 random unit lines (origins inside and outside, any direction; lines along the axis
    and nearly along it, through both nappes of a cone's double cone, among them), `SOLIDS[kind]`'s
    candidates (t, n) for each, and 24,001 points along each, (400, 24001, 3) at distances s."""
    import jax

    rng = np.random.default_rng(3)
    o = rng.uniform(-2.0, 2.0, (400, 3)) * [1.0, 1.0, 1.2] + [0.0, 0.0, 0.6]
    d = rng.normal(size=(400, 3))
    d[:40, :2] *= 1e-3  # nearly along the axis: A < 0 for the cones
    d[40:44] = [0.0, 0.0, 1.0]  # along it: A = B = 0 for the cylinder
    o[40:44, :2] = [[0.0, 0.0], [0.3, -0.2], [0.9, 0.0], [1.5, 0.0]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    solid = SOLIDS[kind](capped)
    t, n = jax.vmap(type(solid).candidates, in_axes=(None, 0, 0))(solid.params(), o, d)
    s = np.linspace(-6.0, 6.0, 24001)
    points = o[:, None, :] + s[None, :, None] * d[:, None, :]
    return o, d, np.asarray(t), np.asarray(n), s, points


@pytest.mark.parametrize("kind", sorted(SOLIDS))
def test_a_capped_solids_candidates_are_the_ends_of_the_lines_interval_in_it(x64, kind):
    """The two candidates are where each line enters and leaves the solid, as found by testing
    points along it, and the normals there point out of it."""
    o, d, t, n, s, points = _lines_and_samples(kind, True)
    inside = _inside(kind, points)
    step = (s[1] - s[0]) * 1.01
    scored = 0
    for i in range(len(o)):
        ins = s[inside[i]]
        if len(ins) < 3:  # a miss, or a chord shorter than the sampling
            assert not np.isfinite(t[i]).all() or t[i][1] - t[i][0] < 3 * step, (i, t[i])
            continue
        scored += 1
        assert np.all(np.isfinite(t[i])), (i, t[i])
        np.testing.assert_allclose(t[i], [ins[0], ins[-1]], atol=step, err_msg=f"line {i}")
        p = o[i] + t[i][:, None] * d[i]
        out = p + 1e-6 * n[i] / np.linalg.norm(n[i], axis=1, keepdims=True)
        back = p - 1e-6 * n[i] / np.linalg.norm(n[i], axis=1, keepdims=True)
        assert not _inside(kind, out).any() and _inside(kind, back).all(), (i, p, n[i])
    assert scored > 30


@pytest.mark.parametrize("kind", sorted(SOLIDS))
def test_an_open_sides_candidates_are_where_the_line_crosses_it_within_its_height(x64, kind):
    """Uncapped, the finite candidates are where r(z) - sqrt(x^2 + y^2) changes sign between
    neighbouring points along the line that lie within 0 <= z <= height (lines whose crossings
    lie within a few points of each other or of the slab's planes are not scored)."""
    o, d, t, n, s, points = _lines_and_samples(kind, False)
    beyond, in_slab = _beyond_side(kind, points) >= 0, _in_slab(kind, points)
    step = (s[1] - s[0]) * 1.01
    scored = 0
    for i in range(len(o)):
        changes = (beyond[i, 1:] != beyond[i, :-1]) & in_slab[i, 1:] & in_slab[i, :-1]
        crossings = s[1:][changes]
        planes = s[1:][in_slab[i, 1:] != in_slab[i, :-1]]
        near = np.abs(np.subtract.outer(crossings, np.concatenate([crossings, planes])))
        if (np.sort(near, axis=1)[:, 1:2] < 3 * step).any():
            continue  # a graze, or a crossing at a rim
        scored += 1
        found = np.sort(t[i][np.isfinite(t[i])])
        assert len(found) == len(crossings), (i, found, crossings)
        np.testing.assert_allclose(found, crossings, atol=step, err_msg=f"line {i}")
    assert scored > 300


@pytest.mark.parametrize("kind", ["cylinder", "cone"])
def test_rays_aimed_at_a_capped_solids_rims_all_meet_it(kind):
    """A tilted capped cylinder and cone in float32: rays aimed at points of their rims, from the
    axis' midpoint (leaving through the rim) and from without (entering through it), all meet
    the solid: the side or a cap, never neither (`benchmarks/solid_rims.py`'s count; testing
    the side and each cap apart lets rays out through the rims)."""
    assert rim_misses(kind) == (0, 0)


@pytest.mark.parametrize("kind", ["cylinder", "cone"])
def test_lines_along_the_axis_meet_the_caps_however_small_their_tilt(kind):
    """float32: lines tilted off the axis by 0 to 1e-8 (A = d_x^2 + d_y^2 down to 0, the
    discriminant underflowing below 1e-19) enter by the bottom cap at t = 2 and leave by the
    top, with the distance's gradient in the origin and direction finite and exact."""
    import jax
    import jax.numpy as jnp

    solid = SOLIDS[kind](True)
    h = _sizes(kind)[0]
    o = jnp.asarray([0.2, 0.1, -2.0], jnp.float32)
    for tilt in (0.0, 1e-22, 1e-18, 1e-12, 1e-8):
        d = jnp.asarray([tilt, tilt, 1.0], jnp.float32)
        t, n = type(solid).candidates(solid.params(), o, d)
        np.testing.assert_allclose(np.asarray(t), [2.0, 2.0 + h], rtol=1e-6, err_msg=str(tilt))
        np.testing.assert_array_equal(np.asarray(n)[:, 2] / np.abs(np.asarray(n)[:, 2]), [-1, 1])
        dt_do, dt_dd = jax.grad(
            lambda o, d: type(solid).candidates(solid.params(), o, d)[0][0], argnums=(0, 1)
        )(o, d)
        np.testing.assert_allclose(np.asarray(dt_do), [0.0, 0.0, -1.0], atol=1e-6)
        np.testing.assert_allclose(np.asarray(dt_dd), [0.0, 0.0, -2.0], atol=1e-5)
