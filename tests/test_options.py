"""`RenderOptions`: one checked, hashable value that every entry point takes, or its fields as
keywords over it."""

import dataclasses

import jax
import numpy as np
import pytest

import raytrace_jax as rt

OPTIONS = rt.RenderOptions(depth=2, threshold=0.05, capacity=1.0)
FIELDS = dict(depth=2, threshold=0.05, capacity=1.0)


def _scene() -> rt.Scene:
    return rt.showcase_scene(9, 7)


def test_every_entry_point_takes_the_options_or_their_fields():
    scene = _scene()
    image = rt.render(scene, OPTIONS)
    assert float(np.ptp(np.asarray(image))) > 0.05  # not a blank image
    np.testing.assert_array_equal(image, rt.render(scene, **FIELDS))
    # the search and the replay are compiled apart from the render: they fuse differently and
    # round differently (at LLVM's level 0, the tests', a pixel seen through the glass sphere
    # twice differs by 1.6e-5; 0 at the default level)
    np.testing.assert_allclose(rt.replay(scene, rt.search(scene, OPTIONS)), image, atol=3e-5)
    np.testing.assert_array_equal(rt.render_batch([scene, scene], OPTIONS)[1], image)
    origins, directions = np.zeros((3, 3)) + (0, 0, 5.0), np.array([[0, 0, -1.0]] * 3)
    np.testing.assert_array_equal(
        rt.trace_rays(scene, origins, directions, OPTIONS),
        rt.trace_rays(scene, origins, directions, **FIELDS),
    )
    # keywords override the given options
    np.testing.assert_array_equal(
        rt.render(scene, OPTIONS, depth=0), rt.render(scene, threshold=0.05, depth=0)
    )
    assert not np.array_equal(rt.render(scene, OPTIONS, depth=0), image)


@pytest.mark.parametrize(
    "fields, message",
    [
        (dict(depth=-1), "depth must be an integer >= 0"),
        (dict(depth=True), "depth must be an integer >= 0"),
        (dict(spp=2), "spp must be a positive perfect square"),
        (dict(spp=0), "spp must be a positive perfect square"),
        (dict(capacity=0.0), "capacity must be None or > 0"),
        (dict(capacity=float("nan")), "capacity must be None or > 0"),
        (dict(threshold=-0.1), "threshold must be >= 0"),
        (dict(threshold=None), "threshold must be a number, got None"),
        (dict(capacity="1"), "capacity must be a number"),
        (dict(capacity=np.ones(2)), "capacity must be a number"),
        (dict(gradients=rt.EdgeGradients(crowded=None)), "EdgeGradients.crowded must be a number"),
        (dict(accelerate="yes"), "accelerate must be True or False"),
        (dict(devices=[]), "devices must be a non-empty sequence of jax devices"),
        (dict(devices=["cpu"]), "devices must be a non-empty sequence of jax devices"),
        (dict(gradients="exact"), "gradients must be 'plain', 'edges' or an EdgeGradients"),
        (dict(gradients=rt.EdgeGradients(spp=8)), "EdgeGradients.spp must be a perfect square"),
        (dict(wavelengths=0), "wavelengths must be an integer >= 1"),
    ],
)
def test_bad_fields_are_refused_when_made(fields, message):
    with pytest.raises(ValueError, match=message):
        rt.RenderOptions(**fields)
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(rt.RenderOptions(), **fields)


@pytest.mark.parametrize(
    "call",
    [
        lambda s: rt.render(s, dpeth=2),
        lambda s: rt.search(s, dpeth=2),
        lambda s: rt.render_batch([s], dpeth=2),
        lambda s: rt.trace_rays(s, np.zeros((1, 3)), np.ones((1, 3)), dpeth=2),
        lambda s: rt.fit(s, np.zeros((7, 9, 3)), "objects[0].material.diffuse", dpeth=2),
    ],
)
def test_an_unknown_keyword_names_the_fields(call):
    with pytest.raises(
        TypeError, match="'dpeth'; its settings are the fields of RenderOptions: depth, spp"
    ):
        call(_scene())


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda s: rt.search(s, gradients="edges"), "search: gradients='edges' does not apply"),
        (lambda s: rt.render_batch([s], gradients="edges"), "render_batch: gradients="),
        (lambda s: rt.trace_rays(s, np.zeros((1, 3)), np.ones((1, 3)), spp=4), "trace_rays: spp=4"),
        (
            lambda s: rt.fit(
                s, np.zeros((7, 9, 3)), "objects[0].material.diffuse",
                options=rt.RenderOptions(gradients="edges"),
            ),
            "fit: gradients='edges' does not apply: fit chooses the gradient with `gradients=`",
        ),
        (lambda s: rt.render(s, "depth=2"), "render: options must be a RenderOptions, got str"),
    ],
)  # fmt: skip
def test_what_an_entry_point_cannot_honour_is_refused_before_tracing(call, message):
    with pytest.raises((ValueError, TypeError), match=message):
        call(_scene())


def test_options_are_hashable_values_for_a_static_argument():
    devices = jax.devices()[:2]
    a, b = rt.RenderOptions(depth=3, devices=list(devices)), rt.RenderOptions(3, devices=devices)
    assert a == b and hash(a) == hash(b) and a.devices == tuple(devices)
    assert rt.RenderOptions(depth=np.int64(3)) == rt.RenderOptions(depth=3)
    assert rt.RenderOptions(devices=np.array(devices)).devices == tuple(devices)
    # numbers given as arrays become Python numbers: equal, and hashable as a static argument
    as_arrays = rt.RenderOptions(capacity=np.float32(0.5), threshold=jax.numpy.asarray(0.25))
    assert as_arrays == rt.RenderOptions(capacity=0.5, threshold=0.25) and hash(as_arrays)
    spaced = rt.RenderOptions(gradients=rt.EdgeGradients(spp=np.int64(4), capacity=np.float64(1)))
    assert spaced.gradients == rt.EdgeGradients(spp=4, capacity=1.0) and hash(spaced)
    scene, options = _scene(), rt.RenderOptions(depth=2, capacity=1.0)
    eager = rt.render(scene, options)
    jitted = jax.jit(rt.render, static_argnums=1)(scene, options)
    # the jitted program traces every material (another program than the eager one) and rounds
    # differently: by up to 1.6e-5, in one pixel, here at the tests' LLVM level 0
    np.testing.assert_allclose(jitted, eager, rtol=0, atol=1e-4)
    # a pytree of no leaves: as an ordinary argument of a jitted function it is static too
    assert jax.tree.leaves(options) == []
    np.testing.assert_allclose(jax.jit(rt.render)(scene, options), jitted, rtol=0, atol=1e-6)


def test_edges_by_name_is_the_default_edge_settings():
    """`gradients="edges"` is `EdgeGradients()`: equal options (one static argument, one
    compiled program), the same `edges`."""
    named, spelled = (
        rt.RenderOptions(gradients="edges"),
        rt.RenderOptions(gradients=rt.EdgeGradients()),
    )
    assert named == spelled and hash(named) == hash(spelled)
    assert named.edges == rt.EdgeGradients() and rt.RenderOptions().edges is None


def test_a_traced_keyword_setting_says_how_to_pass_it():
    """`jax.jit(rt.render)(scene, depth=3)` traces the keyword: one line saying to pass it as
    `RenderOptions` (static), not a check failing on a tracer."""
    with pytest.raises(ValueError, match=r"render: the setting depth= is traced.*RenderOptions"):
        jax.jit(rt.render)(_scene(), depth=3)
