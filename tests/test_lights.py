"""Spot lights and area lights: analytic values on a lit floor, the penumbra against the visible
fraction of a light behind an edge, gradients, the program they compile to, bad input."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import jaxpr_scopes

import raytrace_jax as rt
from raytrace_jax._lights import fibonacci_sphere
from raytrace_jax._programs import trace
from raytrace_jax._scene import Features

KD = 0.8


def _floor_scene(*lights, occluder=None):
    """A floor (y = 0, k_d = 0.8, normal +y) lit by `lights`; optionally an occluder."""
    floor = rt.Square(rt.Material(diffuse=KD), rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(400))
    objects = (floor,) if occluder is None else (floor, occluder)
    cam = rt.Camera((0, 30, 0.1), look_at=(0, 0, 0), width=4, height=4)
    return rt.Scene(cam, objects, lights)


def _floor_values(scene, xs, z=0.0):
    """What rays straight down see at the floor points (x, 0, z)."""
    origins = np.stack([xs, np.full_like(xs, 1.0), np.full_like(xs, z)], axis=-1)
    directions = np.tile([0.0, -1.0, 0.0], (len(xs), 1))
    return np.asarray(rt.trace_rays(scene, origins, directions, depth=0))[:, 0]


def _lambert(light_position, point, color=1.0):
    """k_d cos / d^2 of a point light (quadratic attenuation 1) at a floor point."""
    to = np.asarray(light_position) - point
    d = np.linalg.norm(to)
    return KD * color * max(0.0, to[1] / d) / max(1.0, d * d)


def test_spot_light_cone_smoothstep_and_exponent(x64):
    """Inside the inner cone cos^e, between inner and outer the smoothstep, outside 0."""
    height, angle, blend, e = 4.0, 40.0, 0.5, 3.0
    spot = rt.SpotLight((0, height, 0), (0, -1, 0), angle=angle, blend=blend, exponent=e)
    degrees = np.array([0.0, 10.0, 25.0, 30.0, 35.0, 39.9, 40.1, 60.0])
    xs = height * np.tan(np.radians(degrees))
    seen = _floor_values(_floor_scene(spot), xs)
    inner, outer = math.cos(math.radians(angle * (1 - blend))), math.cos(math.radians(angle))
    for x, a, value in zip(xs, degrees, seen):
        c = math.cos(math.radians(a))
        t = min(1.0, max(0.0, (c - outer) / (inner - outer)))
        expected = _lambert((0, height, 0), np.array([x, 0, 0])) * c**e * t * t * (3 - 2 * t)
        np.testing.assert_allclose(value, expected, rtol=1e-10, atol=1e-15)
    assert seen[5] > 0 and seen[6] == 0 and seen[7] == 0  # 39.9, 40.1 and 60 degrees


def test_a_spot_lights_cutoff_window_falls_to_zero_at_the_cutoff(x64):
    """Attenuation times max(0, 1 - d / cutoff)^2 (COMP4411-Team/Trace's `cutoff_distance`)."""
    spot = rt.SpotLight((0, 4, 0), (0, -1, 0), angle=80.0, constant=1.0, quadratic=0.0, cutoff=6.0)
    xs = np.array([0.0, 2.0, 4.0, 4.4, 5.0])
    seen = _floor_values(_floor_scene(spot), xs)
    for x, value in zip(xs, seen):
        d = math.hypot(x, 4.0)
        expected = KD * max(0.0, 4.0 / d) * max(0.0, 1.0 - d / 6.0) ** 2
        np.testing.assert_allclose(value, expected, rtol=1e-10, atol=1e-15)
    assert seen[-2] > 0 and seen[-1] == 0  # d = 5.94 and 6.40


def test_hard_spot_edge_is_a_step(x64):
    spot = rt.SpotLight((0, 4, 0), (0, -1, 0), angle=30.0, exponent=2.0)  # blend 0
    xs = 4 * np.tan(np.radians([29.9, 30.1]))
    inside, outside = _floor_values(_floor_scene(spot), xs)
    c = math.cos(math.radians(29.9))
    np.testing.assert_allclose(inside, _lambert((0, 4, 0), np.array([xs[0], 0, 0])) * c**2)
    assert outside == 0


@pytest.mark.parametrize(
    "light",
    [
        rt.RectLight((-5e-4, 6, -5e-4), (1e-3, 0, 0), (0, 0, 1e-3), 2.0),
        rt.DiscLight((0, 6, 0), (0, -1, 0), 1e-3, 2.0),
        rt.SphereLight((0, 6, 0), 1e-3, 2.0, samples=128),
    ],
    ids=["rect", "disc", "sphere"],
)
def test_small_area_light_is_its_point_light(x64, light):
    xs = np.array([0.0, 1.5, 4.0])
    point = _floor_values(_floor_scene(rt.PointLight((0, 6, 0), 2.0)), xs)
    # a sphere light's sum of 4 max(0, cos) / samples is 1 to 0.4% at 128 samples (Fibonacci)
    rtol = 5e-3 if isinstance(light, rt.SphereLight) else 1e-6
    np.testing.assert_allclose(_floor_values(_floor_scene(light), xs), point, rtol=rtol)


def test_sphere_light_total_is_its_colour_from_every_side():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(500, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    totals = 4 * np.maximum(fibonacci_sphere(32) @ w.T, 0).mean(axis=0)
    assert np.all(np.abs(totals - 1) < 0.035)  # the default 32 samples


@pytest.mark.parametrize("k", [4, 8])
def test_penumbra_is_the_visible_fraction_of_the_light(x64, k):
    """A square light of width W at height H over a half-plane occluder (x < 0) at height h: a
    floor point at x sees the light points with x_l >= x (1 - H / h), the fraction
    clip((W / 2 - x (1 - H / h)) / W, 0, 1). The k x k midpoint samples quantise it to within
    1 / (2k) (and the shading differs between samples by < 0.3%)."""
    big_h, h, w = 20.0, 10.0, 1.0
    light = rt.RectLight((-w / 2, big_h, -w / 2), (w, 0, 0), (0, 0, w), 400.0, samples=k * k)
    occluder = rt.Square(
        rt.Material(),
        rt.translate(-50, h, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(100),
    )
    xs = np.linspace(-0.8, 0.8, 33)
    lit = _floor_values(_floor_scene(light), xs)
    shadowed = _floor_values(_floor_scene(light, occluder=occluder), xs)
    fraction = np.clip((w / 2 - xs * (1 - big_h / h)) / w, 0, 1)
    assert np.all(np.abs(shadowed / lit - fraction) <= 1 / (2 * k) + 3e-3)
    assert shadowed[0] == 0 and shadowed[-1] == lit[-1]  # umbra and full light at the ends
    assert 0 < shadowed[16] < lit[16]  # under the edge: the penumbra


def test_area_light_gradients_in_size_and_position_match_finite_differences(x64):
    """Unoccluded, the image is smooth in the light's geometry: AD equals central differences."""
    xs = np.array([0.3, 2.0])
    rect = rt.RectLight((-0.5, 3, -0.5), (1.0, 0, 0), (0, 0, 1.0), 5.0)
    disc = rt.DiscLight((0.2, 3, 0), (0.1, -1, 0), 0.7, 5.0)
    sphere = rt.SphereLight((0.2, 3, 0.1), 0.7, 5.0)
    cases = [(rect, lambda l: l.u), (disc, lambda l: l.radius), (sphere, lambda l: l.center)]
    for light, where in cases:
        seen = lambda x: jnp.sum(
            rt.trace_rays(
                _floor_scene(eqx.tree_at(where, light, x)),
                np.stack([xs, np.ones(2), np.zeros(2)], -1),
                np.tile([0.0, -1.0, 0.0], (2, 1)),
                depth=0,
            )
        )
        x0 = jnp.asarray(where(light))
        grad = np.asarray(jax.grad(seen)(x0)).reshape(-1)
        flat = np.asarray(x0).reshape(-1)
        for i in range(flat.size):
            step = np.zeros_like(flat)
            step[i] = 1e-6
            fd = (
                seen((flat + step).reshape(x0.shape)) - seen((flat - step).reshape(x0.shape))
            ) / 2e-6
            np.testing.assert_allclose(grad[i], fd, rtol=1e-6, atol=1e-9)


def test_program_has_spot_and_emitter_code_only_where_used():
    ball = rt.Sphere(rt.Material(diffuse=0.5), center=(0, 0, 0), radius=1)
    cam = rt.Camera((0, 0, 5), width=4, height=4)
    o, d, pix = cam.primary_rays()

    def names(*lights):
        scene = rt.Scene(cam, (ball,), lights)
        options = dict(features=Features.of(scene), depth=0, capacity=1.0, threshold=0.0)
        fn = lambda s: trace(s, o, d, pix, None, 16, **options)
        return jaxpr_scopes(jax.make_jaxpr(fn)(scene).jaxpr)

    point = rt.PointLight((2, 3, 4), 1.0)
    plain = names(
        point, rt.RectLight((0, 3, 0), (1, 0, 0), (0, 0, 1)), rt.DiscLight((0, 3, 0), (0, -1, 0), 1)
    )
    assert "shadow_rays" in plain and not plain & {"spot", "emitter"}
    assert "spot" in names(point, rt.SpotLight((0, 3, 0), (0, -1, 0)))
    assert "emitter" in names(point, rt.SphereLight((0, 3, 0), 0.5))


@pytest.mark.parametrize(
    "make, message",
    [
        (
            lambda: rt.SpotLight((0, 1, 0), (0, -1, 0), angle=0.0),
            r"SpotLight.angle must be finite and in \(0, 180\]",
        ),
        (
            lambda: rt.SpotLight((0, 1, 0), (0, -1, 0), blend=1.5),
            r"SpotLight.blend must be finite and in \[0, 1\]",
        ),
        (lambda: rt.SpotLight((0, 1, 0), (0, 0, 0)), "SpotLight.direction must be a non-zero"),
        (
            lambda: rt.SpotLight((0, 1, 0), (0, -1, 0), exponent=float("nan")),
            "exponent must be finite",
        ),
        (lambda: rt.RectLight((0, 1, 0), (1, 0, 0), (0, 0, 1), samples=10), "perfect square"),
        (
            lambda: rt.DiscLight((0, 1, 0), (0, -1, 0), -1.0),
            "DiscLight.radius must be finite and >= 0",
        ),
        (lambda: rt.SphereLight((0, 1, 0), 1.0, samples=0), "integer >= 1"),
        (lambda: rt.SphereLight((0, 1, 0), 1.0, constant=0, quadratic=0), "not all 0"),
    ],
)
def test_bad_lights_are_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()


SPOT_RAY = """SBT-raytracer 1.0
camera {{ position = (0, 3, 6); look_at = (0, 0, 0); }}
{light}
square {{ material = {{ diffuse = (0.8, 0.8, 0.8); }} }}
"""


@pytest.mark.parametrize(
    "block, kind, fields",
    [
        (
            "spot_light { position = (0, 4, 0); direction = (0, -1, 0); size = 70; blend = 0.4;"
            " color = (1, 1, 1); }",
            rt.SpotLight,
            dict(angle=35.0, blend=0.4, exponent=0.0),
        ),
        (
            "spot_light { position = (0, 4, 0); colour = (1, 1, 1); direction = (0, 0, -1);"
            " coneangle = 60; focus_constraint = 6; constant_attenuation_coeff = 0.25; }",
            rt.SpotLight,
            dict(angle=60.0, blend=0.0, exponent=6.0, constant=0.25),
        ),
        (
            "spot_light { position = (0, 4, 0); direction = (0, -1, 0); angle = 20;"
            " color = (1, 1, 1); }",
            rt.SpotLight,
            dict(angle=20.0, blend=0.0, exponent=0.0, cutoff=math.inf),
        ),
        (
            "spot_light { position = (0, 4, 0); target = (0, 0, 1); cone_angle = 40;"
            " penumbra = 10; cutoff_distance = 8; color = (1, 1, 1); }",
            rt.SpotLight,
            dict(
                direction=(0, -4, 1),
                angle=40.0,
                blend=0.75,
                cutoff=8.0,
                constant=1.0,
                linear=0.0,
                quadratic=0.0,
            ),
        ),
        (
            "area_light { position = (0, 0, -4); u = (-1, 0, 0); v = (0, 1, 0);"
            " color = (1, 1, 1); }",
            rt.RectLight,
            dict(corner=(0, 0, -4), u=(-1, 0, 0), v=(0, 1, 0)),
        ),
        (
            "area_light { position = (0, 3, 2); colour = (1, 1, 1); light_radius = 1.5; }",
            rt.SphereLight,
            dict(center=(0, 3, 2), radius=1.5),
        ),
    ],
    ids=[
        "spot-size-blend",
        "spot-coneangle",
        "spot-angle",
        "spot-cone-angle-cutoff",
        "area-rect",
        "area-sphere",
    ],
)
def test_ray_file_light_dialects(block, kind, fields):
    scene = rt.parse_scene(SPOT_RAY.format(light=block))
    (light,) = scene.lights
    assert type(light) is kind
    for name, value in fields.items():
        np.testing.assert_allclose(getattr(light, name), value)


@pytest.mark.parametrize(
    "block, message",
    [
        (
            "spot_light { position = (0, 4, 0); color = (1, 1, 1); size = 30; }",
            "needs a 'direction'",
        ),
        (
            "spot_light { position = (0,4,0); direction = (0,-1,0); color = (1,1,1); size = 30;"
            " coneangle = 20; }",
            "not both",
        ),
        (
            "spot_light { position = (0,4,0); target = (0,0,0); color = (1,1,1);"
            " cone_angle = 20; penumbra = 30; }",
            "penumbra 30 must be in \\[0, cone_angle 20\\]",
        ),
        (
            "spot_light { position = (0,4,0); direction = (0,-1,0); color = (1,1,1); }",
            "needs a cone: 'size' or 'coneangle' or 'angle' or 'cone_angle'",
        ),
        (
            "spot_light { position = (0,4,0); direction = (0,-1,0); color = (1,1,1); blend = 1; }",
            "needs a 'size' \\(with 'blend'\\)",
        ),
        (
            "spot_light { position = (0,4,0); target = (0,0,0); color = (1,1,1); cone_angle = 0; }",
            "cone_angle must be > 0",
        ),
        (
            "area_light { position = (0, 4, 0); color = (1, 1, 1); u = (1, 0, 0); }",
            "needs 'u' and 'v'",
        ),
        (
            "area_light { position = (0, 4, 0); color = (1, 1, 1); light_radius = -1; }",
            "radius must be finite and >= 0",
        ),
        (
            "spot_light { position = (0, 4, 0); color = (1, 1, 1); cone = 3; }",
            "unknown keyword 'cone'",
        ),
    ],
)
def test_bad_light_blocks_name_the_line(block, message):
    with pytest.raises(rt.SceneError, match=f"<string>:3:.*{message}"):
        rt.parse_scene(SPOT_RAY.format(light=block))


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("blend", "1.5", "spot_light: SpotLight.blend must be"),
        ("size", "400", "spot_light: SpotLight.angle must be"),  # the key the field came from
        ("constant_attenuation_coeff", "-1", "spot_light: SpotLight.constant must be"),
    ],
)
def test_a_bad_light_value_is_reported_at_its_line(key, value, message):
    fields = {"size": "30", "color": "(1, 1, 1)", "blend": "0.5"} | {key: value}
    lines = [f" {k} = {v};" for k, v in fields.items()]
    block = "spot_light {\n position = (0, 4, 0);\n direction = (0, -1, 0);\n" + "\n".join(lines)
    line = 6 + list(fields).index(key)
    with pytest.raises(rt.SceneError, match=rf"<string>:{line}:2: {message}"):
        rt.parse_scene(SPOT_RAY.format(light=block + "\n}"))
