"""Edge-aware gradients (`render(..., gradients="edges")`): the boundary term of the pixel
integral's derivative, checked against analytic derivatives of moving edges."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt

N, DIST, FOV, WIDTH, GLOW = 12, 3.0, 40.0, 0.7, 0.8
# pixels per world unit in a plane at distance `d` from the camera
per_unit = lambda d: N / (d * 2 * math.tan(math.radians(FOV / 2)))
# a loss that weighs each pixel by its column: moving an edge right changes it
RAMP = np.broadcast_to((np.arange(N) / N)[None, :, None], (N, N, 3))


def _moving_square(x, z=0.0, others=(), turn=0.0):
    place = rt.translate(x, 0.05, z) @ rt.rotate((0, 0, 1), turn)
    square = rt.Square(rt.Material(emissive=GLOW), place @ rt.scale(WIDTH, WIDTH, 1.0))
    camera = rt.Camera((0, 0, DIST), look_at=(0, 0, 0), width=N, height=N, fov=FOV)
    return rt.Scene(camera, (square, *others), ())


def _ramp_derivative(x, distance):
    """d/dx of sum(RAMP * image) for an emissive square of side WIDTH at `distance`, centred at
    x: its left and right edges sweep columns c_L and c_R at k pixels per unit, over a height
    of WIDTH * k pixels: 3 GLOW (WIDTH k) k (c_R - c_L) / N."""
    k = per_unit(distance)
    c_left = math.floor(N / 2 + (x - WIDTH / 2) * k)
    c_right = math.floor(N / 2 + (x + WIDTH / 2) * k)
    return 3 * GLOW * WIDTH * k * k * (c_right - c_left) / N


def _loss(scene_of, gradients, depth=0):
    return lambda x: jnp.sum(rt.render(scene_of(x), depth=depth, gradients=gradients) * RAMP)


EDGES = rt.EdgeGradients(spp=64)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_a_moving_square_has_the_analytic_derivative(x64):
    """Plain AD sees no change (every sample keeps its colour); the boundary term gives the
    derivative of the pixel integrals, to the lattice's quadrature error (~1/8 px here)."""
    x = jnp.asarray(0.13)
    plain = jax.grad(_loss(_moving_square, "plain"))(x)
    edges = jax.grad(_loss(_moving_square, EDGES))(x)
    truth = _ramp_derivative(0.13, DIST)
    assert float(plain) == 0.0
    assert abs(float(edges) / truth - 1) < 0.02, (float(edges), truth)


def _fov_ramp_loss(fov, x=0.13):
    """sum(RAMP * image) of `_moving_square(x)` as a function of the fov, from the square's
    exact coverage of each pixel: the square spans columns N/2 + (x -+ WIDTH/2) k and rows
    N/2 + (0.05 -+ WIDTH/2) k at k = N / (2 DIST tan(fov / 2)) pixels per unit."""
    k = N / (DIST * 2 * jnp.tan(jnp.deg2rad(fov) / 2))
    c = jnp.arange(N)
    cover = lambda lo, hi: jnp.clip(jnp.minimum(hi, c + 1) - jnp.maximum(lo, c), 0, None)
    cols = cover(N / 2 + (x - WIDTH / 2) * k, N / 2 + (x + WIDTH / 2) * k)
    rows = cover(N / 2 + (0.05 - WIDTH / 2) * k, N / 2 + (0.05 + WIDTH / 2) * k)
    return 3 * GLOW * jnp.sum(cols * c / N) * jnp.sum(rows)


@pytest.mark.parametrize(
    "warp", [EDGES, pytest.param(EDGES._replace(warp=0), marks=pytest.mark.slow)]
)
def test_the_field_of_view_has_the_analytic_derivative(x64, warp):
    """The fov scales the square's image: by the frame's term (the divergence theorem on the
    pixels' values, `_warp.py`) or, with warp=0, by plain AD and the edges, the derivative is
    the exact coverage's (1.04 here) to the quadratures' error; plain AD's is 0."""
    scene = _moving_square(0.13)
    at = lambda fov: eqx.tree_at(lambda s: s.camera.fov, scene, fov)
    loss = lambda g: lambda fov: jnp.sum(rt.render(at(fov), gradients=g) * RAMP)
    fov = jnp.asarray(FOV)
    truth = float(jax.grad(_fov_ramp_loss)(fov))
    assert float(jax.grad(loss("plain"))(fov)) == 0.0
    assert abs(float(jax.grad(loss(warp))(fov)) / truth - 1) < 0.01


@pytest.mark.slow  # 13 s on 2 cores; the field of view's analytic derivative stays in the default
def test_the_frame_term_cancels_on_a_uniform_image(x64):
    """An emissive wall fills the view: no pixel changes with the fov or a turn, and the frame's
    side and area terms cancel in every pixel (the midpoint sums of a linear W are exact)."""
    wall = rt.Square(rt.Material(emissive=GLOW), rt.scale(50.0, 50.0, 1.0))
    scene = rt.Scene(rt.Camera((0, 0, DIST), width=6, height=5, fov=FOV), (wall,), ())
    frame = lambda s: (s.camera.fov, s.camera.viewdir)
    image = lambda fov, view: rt.render(eqx.tree_at(frame, scene, (fov, view)), gradients="edges")
    tangents = (jnp.asarray(1.0), jnp.asarray([0.05, -0.02, 0.0]))
    value, derivative = jax.jvp(image, frame(scene), tangents)
    np.testing.assert_allclose(derivative, 0.0, atol=1e-12)
    np.testing.assert_array_equal(value, rt.render(scene))  # the term's value is 0


@pytest.mark.slow  # 12 s on 2 cores: the default run stays under 8 minutes
def test_the_frame_term_runs_only_where_the_frame_can_move(x64, monkeypatch):
    """Its samples cost 3 warp^2 rays a pixel: a gradient in another leaf (the frame concrete)
    does not trace them; one in the fov does."""
    import raytrace_jax._boundary as boundary

    calls = []
    real = boundary.warp_term_program
    monkeypatch.setattr(boundary, "warp_term_program", lambda *a: calls.append(a) or real(*a))
    cheap = rt.EdgeGradients(spp=4, refine=1)
    x = lambda v: jnp.sum(rt.render(_moving_square(v), gradients=cheap) * RAMP)
    jax.grad(x)(jnp.asarray(0.13))
    assert not calls
    at = lambda fov: eqx.tree_at(lambda s: s.camera.fov, _moving_square(0.13), fov)
    jax.grad(lambda fov: jnp.sum(rt.render(at(fov), gradients=cheap) * RAMP))(jnp.asarray(FOV))
    assert len(calls) == 1


@pytest.mark.slow  # 12-15 s on 2 cores; the field of view's analytic derivative stays
def test_a_turned_camera_sees_the_scene_turned_back(x64):
    """Turning the camera by phi about the vertical through its eye (the frame's term) equals
    turning the square by -phi about the same axis (the edge term of the square's motion): two
    independent estimates of one derivative."""
    eye = jnp.asarray([0.0, 0.0, DIST])
    square = _moving_square(0.13).objects[0]
    about_eye = lambda phi: rt.translate(*eye) @ rt.rotate((0, 1, 0), phi) @ rt.translate(*-eye)

    def turned_camera(phi):
        camera = rt.Camera(
            eye, viewdir=jnp.stack([-jnp.sin(phi), 0.0, -jnp.cos(phi)]), width=N, height=N, fov=FOV
        )
        return rt.Scene(camera, (square,), ())

    def turned_square(phi):
        moved = eqx.tree_at(lambda s: s.transform, square, about_eye(-phi) @ square.transform)
        return rt.Scene(rt.Camera(eye, width=N, height=N, fov=FOV), (moved,), ())

    loss = lambda scene_of: lambda phi: jnp.sum(rt.render(scene_of(phi), gradients=EDGES) * RAMP)
    phi = jnp.asarray(0.0)
    camera, scene = jax.grad(loss(turned_camera))(phi), jax.grad(loss(turned_square))(phi)
    assert abs(float(camera) / float(scene) - 1) < 0.02, (float(camera), float(scene))


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_an_edge_seen_in_a_mirror_moves_as_its_mirror_image(x64):
    """An emissive square out of the camera's view, seen in a plane mirror: its image is the
    square mirrored behind the mirror, so d/dx is that of a square at DIST + 1.5."""
    mirror = rt.Square(rt.Material(reflective=1.0), rt.scale(6.0))
    scene_of = lambda x: _moving_square(x, z=1.5, others=(mirror,))
    x = jnp.asarray(1.0)
    image = rt.render(scene_of(x), depth=1)
    assert float(jnp.max(image)) == pytest.approx(GLOW)  # seen, in the mirror only
    edges = jax.grad(_loss(scene_of, EDGES, depth=1))(x)
    assert abs(float(edges) / _ramp_derivative(1.0, DIST + 1.5) - 1) < 0.03


def _glass_scene(index, x=0.0, kt=0.9, diffuse=0.3):
    glass = rt.Sphere(
        rt.Material(diffuse=0.05, transmissive=kt, index=index),
        center=jnp.stack([jnp.asarray(x), 0.0, 0.5]),
        radius=0.5,
    )
    tiles = tuple(
        rt.Square(
            rt.Material(diffuse=diffuse, ambient=0.2 + 0.6 * ((i + j) % 2)),
            # turned off the lattice's axes: an edge along them moves past a whole column of
            # samples at once, and finite differences of the samples become a staircase
            rt.rotate((0, 0, 1), 0.3) @ rt.translate(-1.5 + i, -1.5 + j, -1.0),
        )
        for i in range(4)
        for j in range(4)
    )
    camera = rt.Camera((0, 0, 3), look_at=(0, 0, 0), width=8, height=8, fov=40.0)
    light = rt.PointLight((2.0, 3.0, 4.0), 1.0)
    return rt.Scene(camera, (glass, *tiles), (light,), ambient=1.0)


@pytest.mark.slow  # ~170 s: the term compiles in ~120 s, the differences render 4M samples
def test_edges_seen_through_a_glass_sphere_follow_its_index(x64):
    """The checkered wall seen through a glass sphere (16x16): its edges crowd towards the rim,
    where the refined lattice takes them. d/d(index) of a ramp-weighed image against central
    differences of 4,096-spp renders: -5.0% measured (-15.5% without refinement); plain AD
    sees almost none of it."""
    camera = rt.Camera((0, 0, 3), look_at=(0, 0, 0), width=16, height=16, fov=40.0)
    at = lambda index: eqx.tree_at(lambda s: s.camera, _glass_scene(index, 0.1), camera)
    ramp = np.broadcast_to((np.arange(16) / 16)[None, :, None], (16, 16, 3))
    loss = lambda g, spp=1: (
        lambda i: jnp.sum(rt.render(at(i), depth=2, spp=spp, gradients=g) * ramp)
    )
    h = 0.005
    truth = (loss("plain", 4096)(1.5 + h) - loss("plain", 4096)(1.5 - h)) / (2 * h)
    edges = jax.grad(loss("edges"))(jnp.asarray(1.5))
    plain = jax.grad(loss("plain"))(jnp.asarray(1.5))
    assert abs(float(edges / truth) - 1) < 0.07, (float(edges), float(truth))
    assert abs(float(plain / truth)) < 0.01


@pytest.mark.slow  # ~130 s, most of it compiling (the signature tree of 17 objects)
def test_the_image_is_the_plain_image_and_shading_gradients_are_plain_ad():
    """The term's value is 0, and a parameter that moves no edge (k_t, diffuse) gets plain AD's
    gradient: its edge functions do not depend on it."""
    index, kt, diffuse = jnp.asarray(1.5), jnp.asarray(0.9), jnp.asarray(0.3)
    render = lambda g, *p: rt.render(_glass_scene(*p), depth=2, gradients=g)
    np.testing.assert_array_equal(render("edges", index), render("plain", index))
    loss = lambda g: lambda kt, d: jnp.sum(render(g, index, 0.0, kt, d) * RAMP[:8, :8])
    plain = jax.grad(loss("plain"), argnums=(0, 1))(kt, diffuse)
    edges = jax.grad(loss("edges"), argnums=(0, 1))(kt, diffuse)
    np.testing.assert_allclose(edges, plain, rtol=1e-6)


@pytest.mark.slow  # ~150 s, most of it compiling (depth 4)
def test_edge_gradients_are_finite_in_hard_cases():
    """Grazing silhouettes, total internal reflection inside a glass box and edges seen
    through it: every gradient finite (float32)."""
    box = rt.Box(rt.Material(transmissive=0.9, index=2.4), rt.rotate((1, 1, 0), 0.7))
    camera = rt.Camera((0, 0, 3), width=10, height=10)
    light = rt.PointLight((1.0, 2.0, 3.0), 1.0)

    def loss(index, x):
        moved = rt.Sphere(rt.Material(diffuse=0.7), center=jnp.stack([x, 0.0, -2.0]), radius=1.0)
        box_ = rt.Box(rt.Material(transmissive=0.9, index=index), box.transform)
        scene = rt.Scene(camera, (box_, moved), (light,))
        return jnp.sum(rt.render(scene, depth=4, gradients="edges") ** 2)

    grads = jax.grad(loss, argnums=(0, 1))(jnp.asarray(2.4), jnp.asarray(0.3))
    assert all(np.isfinite(float(g)) for g in grads)


@pytest.mark.slow  # >= 60 s on 2 cores: the default run stays short
@pytest.mark.parametrize("tiny", [EDGES._replace(capacity=1e-6), EDGES._replace(trees=1e-3)])
def test_a_buffer_too_small_is_retried_outside_jit_and_refused_inside(x64, monkeypatch, tiny):
    """One crossing slot cannot hold the square's ~60, nor a tree buffer of a few rays the
    mirror's reflections: eagerly the search is rerun with larger buffers (the same gradient
    as the default), and remembered for jit; under jit without that memory it raises."""
    mirror = rt.Square(rt.Material(reflective=1.0), rt.scale(6.0))
    scene_of = lambda x: _moving_square(x, z=1.5, others=(mirror,))
    x = jnp.asarray(0.13)
    eager = jax.grad(_loss(scene_of, tiny, depth=1))(x)
    np.testing.assert_allclose(eager, jax.grad(_loss(scene_of, EDGES, depth=1))(x))
    np.testing.assert_allclose(jax.jit(jax.grad(_loss(scene_of, tiny, depth=1)))(x), eager)
    monkeypatch.setattr(rt._sizing, "grown_edges", {})
    with pytest.raises(Exception, match="edge crossing buffer overflow"):
        jax.jit(jax.grad(_loss(scene_of, tiny, depth=1)))(x)


def test_an_empty_scene_has_no_edges():
    scene = rt.Scene(rt.Camera((0, 0, 3), width=4, height=4), (), (), background=0.5)
    np.testing.assert_array_equal(rt.render(scene, gradients="edges"), 0.5)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_the_image_is_the_plain_image():
    scene = _moving_square(
        0.1, z=1.5, others=(rt.Square(rt.Material(reflective=1.0), rt.scale(6.0)),)
    )
    np.testing.assert_array_equal(
        rt.render(scene, depth=1, gradients="edges"), rt.render(scene, depth=1)
    )


@pytest.mark.parametrize(
    "gradients, message",
    [
        ("exact", "gradients must be"),
        (rt.EdgeGradients(spp=8), "spp must be a perfect square"),
        (rt.EdgeGradients(capacity=0.0), "capacity must be > 0"),
        (rt.EdgeGradients(iterations=0), "iterations must be an integer >= 1"),
        (rt.EdgeGradients(rounds=0), "rounds must be an integer >= 1"),
        (rt.EdgeGradients(refine=8), "refine must be a perfect square"),
        (rt.EdgeGradients(crowded=-0.5), "crowded must be finite and >= 0"),
        (rt.EdgeGradients(warp=-1), "warp must be an integer >= 0"),
        (rt.EdgeGradients(trees=0.0), "trees must be finite and > 0"),
    ],
)
def test_bad_gradients_options_are_refused(gradients, message):
    with pytest.raises(ValueError, match=message):
        rt.render(_moving_square(0.0), gradients=gradients)


def _per_pixel(gradients, x=0.13):
    """d(image)/dx (N, N) of the moving square, mean of the channels."""
    image = lambda x: rt.render(_moving_square(x, turn=0.4), gradients=gradients)
    return np.asarray(jax.jvp(image, (jnp.asarray(x),), (jnp.asarray(1.0),))[1]).mean(-1)


@pytest.mark.slow  # ~50 s: three compilations of the term
def test_refined_pixels_take_the_finer_lattice_and_only_those(x64):
    """Refining every pixel is the finer lattice everywhere (the same segments, each crossing
    counted by the pixel it lies in); refining a few changes those pixels alone, to the finer
    lattice's values, and they are pixels the square's outline crosses."""
    coarse = _per_pixel(rt.EdgeGradients(spp=4, refine=1))
    fine = _per_pixel(rt.EdgeGradients(spp=16, refine=1))
    everywhere = _per_pixel(rt.EdgeGradients(spp=4, refine=16, crowded=N / 2))  # N^2 pixels
    np.testing.assert_allclose(everywhere, fine, rtol=1e-9, atol=1e-12)
    few = _per_pixel(rt.EdgeGradients(spp=4, refine=16, crowded=8 / (2 * N)))  # 8 pixels
    changed = ~np.isclose(few, coarse, rtol=1e-9, atol=1e-12)
    assert 0 < changed.sum() <= 8
    np.testing.assert_allclose(few[changed], fine[changed], rtol=1e-9, atol=1e-12)
    assert np.all(fine[changed] != 0)  # on the outline


def test_the_default_refinement_keeps_its_spacing_in_the_image():
    """`refine=None` refines to about 1/1024 of the image's larger side, at most 1024 points a
    pixel, and not at all where that is not twice as fine as the first lattice; a number given
    is kept. The slots follow the refined points."""
    from raytrace_jax._edges import crossing_slots, refined_pixels, refinement

    camera = lambda w, h: rt.Camera((0, 0, 3), look_at=(0, 0, 0), width=w, height=h)
    auto, spp4 = rt.EdgeGradients(), rt.EdgeGradients(spp=4)
    assert [refinement(camera(s, s), auto) for s in (8, 32, 64, 128)] == [1024, 1024, 256, 64]
    assert refinement(camera(40, 128), auto) == refinement(camera(128, 40), auto) == 64
    assert refined_pixels(camera(256, 256), auto) == 0 < refined_pixels(camera(256, 256), spp4)
    assert refinement(camera(256, 256), rt.EdgeGradients(refine=1024)) == 1024
    assert crossing_slots(camera(256, 256), auto) < crossing_slots(camera(128, 128), auto) * 4


def test_check_gradients_samples_the_integral_as_the_camera_does_unless_told(x64, monkeypatch):
    """The differences' renders keep the scene camera's sampling (here the SBT "corner"), or
    take `fd_sampling`; the AD render always keeps the camera's."""
    from raytrace_jax import _gradcheck

    seen = []

    def fake_render(scene, options):  # records what each render was asked for
        seen.append((options.spp, scene.camera.sampling))
        return jnp.full((N, N, 3), scene.camera.fov)

    monkeypatch.setattr(_gradcheck, "render", fake_render)
    camera = rt.Camera(
        (0, 0, DIST), look_at=(0, 0, 0), width=N, height=N, fov=FOV, sampling="corner"
    )
    scene = rt.Scene(camera, (), ())
    for fd_sampling, expected in ((None, "corner"), ("rotated", "rotated")):
        seen.clear()
        rt.check_gradients(
            scene, lambda s: (s.camera.fov,), gradients=EDGES, fd_spp=64, fd_sampling=fd_sampling
        )
        assert seen[0] == (1, "corner")  # the AD render
        assert seen[1:] and all(x == (64, expected) for x in seen[1:])


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
@pytest.mark.parametrize("turn", [0.4, 0.0])
def test_check_gradients_compares_edges_with_the_pixel_integral(x64, turn):
    """With gradients="edges", `check_gradients` differences the pixel integral (a 1,024-spp
    render, steps that move the edges past many samples): the field of view, which moves every
    edge of the square, passes; plain AD is 0 where the differences are not. Upright
    (turn 0), the square's edges cross a sample every 1/1,024 px of the rotated samples (measured
    within 2.8% at every step; the grid's 32 columns were 6.5% to 29% off)."""
    scene = _moving_square(0.13, turn=turn)
    loss = lambda image: jnp.sum(image * RAMP)
    sampling = "rotated" if turn == 0.0 else "center"
    (edges,) = rt.check_gradients(
        scene, lambda s: (s.camera.fov,), loss=loss, gradients=EDGES, fd_sampling=sampling
    )
    assert edges.passed and (turn == 0.0 or not edges.step_dependent), str(edges)
    assert edges.parameter == ".camera.fov"
    # plain AD against the same differences (check_gradients refuses fd_spp for plain AD, whose
    # own check is against the image as sampled)
    at = lambda fov: eqx.tree_at(lambda s: s.camera.fov, scene, fov)
    plain = jax.grad(lambda fov: loss(rt.render(at(fov))))(scene.camera.fov)
    assert float(plain) == 0.0 and abs(edges.fd) > 0.1, (float(plain), edges.fd)


@pytest.mark.slow  # ~55 s: four compilations of the same term
def test_grad_jvp_vmap_and_jit_agree(x64):
    """The term composes: reverse and forward mode, under vmap over parameters and under jit."""
    loss = _loss(_moving_square, EDGES)
    xs = jnp.asarray([0.1, 0.13])
    rt.render(_moving_square(xs[0]))  # sizes the ray buffer outside the transformations
    batched = jax.vmap(jax.grad(loss))(xs)
    forward = jax.jvp(loss, (xs[1],), (jnp.asarray(1.0),))[1]
    jitted = jax.jit(jax.grad(loss))(xs[1])
    np.testing.assert_allclose(
        [batched[1], forward, jitted], float(jax.grad(loss)(xs[1])), rtol=1e-12
    )


def _lit_frustum(kind):
    place = rt.translate(0.1, -0.3, 0.0) @ rt.rotate((1, 0, 0), -1.0) @ rt.rotate((0, 0, 1), 0.3)
    place = place @ rt.scale(0.5, 0.5, 0.6)
    material = rt.Material(diffuse=0.7, ambient=0.2)
    if kind == "cylinder":
        shape = rt.Cylinder(material, place)
    else:
        shape = rt.Cone(material, place, bottom_radius=1.0, top_radius=0.3)
    camera = rt.Camera((0, 0, DIST), look_at=(0, 0, 0), width=N, height=N, fov=FOV)
    return rt.Scene(camera, (shape,), (rt.PointLight((1.0, 3.0, 3.0), 1.0),), ambient=1.0)


@pytest.mark.slow  # ~80 s each, most of it compiling
@pytest.mark.parametrize("kind", ["cylinder", "cone"])
def test_frustum_outlines_and_rims_have_boundary_terms(x64, kind):
    """A lit capped cylinder (cone) seen at an angle: its outline (side lines, cap ellipses) and
    the rim between side and cap (a colour edge within the shape) move with the field of view;
    the edge-aware derivative agrees with differences of the pixel integral, plain AD does not."""
    loss = lambda image: jnp.sum(image * RAMP)
    where = lambda s: (s.camera.fov,)
    scene = _lit_frustum(kind)
    (edges,) = rt.check_gradients(scene, where, loss=loss, gradients=EDGES, spp=16)
    assert edges.passed and not edges.step_dependent, str(edges)
    at = lambda fov: eqx.tree_at(where, scene, (fov,))
    plain = jax.grad(lambda fov: loss(rt.render(at(fov), spp=16)))(scene.camera.fov)
    assert abs(float(plain) - edges.fd) > 0.2 * abs(edges.fd)


@pytest.mark.slow  # ~90 s
def test_the_shadow_of_a_see_through_pane_moves_with_the_light(x64):
    """A pane that lets 60% of the light through shadows the floor: the shadow's outline, where
    shadow rays start or stop crossing the pane, moves with the light. Both sides of it count:
    the lattice segments that leave the shadow and those that enter it (the pane is out of view,
    so the shadow is the only edge)."""
    floor = rt.Square(rt.Material(diffuse=0.7), rt.scale(6.0))
    place = rt.translate(1.5, 0.0, 1.0) @ rt.rotate((0, 0, 1), 0.4) @ rt.scale(0.5)
    pane = rt.Square(rt.Material(transmissive=0.6), place)
    camera = rt.Camera((0, 0, DIST), look_at=(0, 0, 0), width=N, height=N, fov=FOV)
    light = rt.PointLight((3.0, 0.2, 2.5), 1.0)
    scene = rt.Scene(camera, (floor, pane), (light,), ambient=0.0)
    loss = lambda image: jnp.sum(image * RAMP)
    checks = rt.check_gradients(
        scene, lambda s: (s.lights[0].position,), loss=loss, gradients=EDGES, spp=16, depth=1
    )
    for check in checks:
        assert check.passed and not check.step_dependent, str(check)


@pytest.mark.slow  # ~60 s
def test_a_mesh_outline_through_its_bvh(x64):
    """An emissive icosphere (320 triangles: searched through the BVH) moved sideways: the
    outline's term, from the triangles' smallest barycentric coordinate, agrees with
    differences of the pixel integral (measured -3.6%); plain AD is 0."""
    import trimesh

    sphere = trimesh.creation.icosphere(2)

    def scene(x):
        place = rt.translate(x, 0.0, 0.0) @ rt.scale(0.6)
        mesh = rt.TriangleMesh(
            np.asarray(sphere.vertices),
            np.asarray(sphere.faces),
            material=rt.Material(emissive=GLOW),
            transform=place,
        )
        camera = rt.Camera((0, 0, DIST), look_at=(0, 0, 0), width=N, height=N, fov=FOV)
        return rt.Scene(camera, (mesh,), ())

    loss = lambda x, g="plain", spp=1: jnp.sum(rt.render(scene(x), gradients=g, spp=spp) * RAMP)
    x = jnp.asarray(0.1)
    fd = (loss(x + 0.01, spp=1024) - loss(x - 0.01, spp=1024)) / 0.02
    assert float(jax.grad(loss)(x)) == 0.0
    assert abs(float(jax.grad(loss)(x, EDGES)) / float(fd) - 1) < 0.05


PYRAMID = (
    np.array([[0, 0, 0.5], [-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float),
    np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]]),
)


def _lit_pyramid(x, smooth=False):
    """A diffuse four-sided pyramid before a wall, lit from aside so that each side has its own
    shade: flat (no normals: the shading jumps across its creases) or smooth (normals away from
    a point below it)."""
    v, f = PYRAMID
    normals = None
    if smooth:
        normals = (v + [0, 0, 1]) / np.linalg.norm(v + [0, 0, 1], axis=1, keepdims=True)
    place = rt.translate(x, 0.05, 0.0) @ rt.rotate((0, 0, 1), 0.3) @ rt.scale(0.7)
    mesh = rt.TriangleMesh(v, f, normals, rt.Material(diffuse=0.8), place)
    wall = rt.Square(rt.Material(diffuse=0.3), rt.translate(0, 0, -0.5) @ rt.scale(6.0))
    camera = rt.Camera((0, 0, DIST), look_at=(0, 0, 0), width=N, height=N, fov=FOV)
    light = rt.DirectionalLight((-1.0, -0.4, -1.0), 1.0)
    return rt.Scene(camera, (mesh, wall), (light,), ambient=0.0)


@pytest.mark.parametrize("smooth", [False, True])
def test_a_flat_meshs_faces_are_its_triangles_and_a_smooth_meshs_are_one(smooth):
    """Signatures tell a flat mesh's triangles apart, where the shading jumps, and not a smooth
    mesh's, whose blended normals are continuous across them: rays at each side's centre."""
    from raytrace_jax._intersect import closest
    from raytrace_jax._level import world_of
    from raytrace_jax._math import transform_point
    from raytrace_jax._signatures import _face_on

    scene = _lit_pyramid(0.1, smooth)
    world = world_of(scene, rt._scene.Features.of(scene), 0.0, False)
    v, f = PYRAMID
    centres = transform_point(scene.objects[0].transform, jnp.asarray(v[f].mean(axis=1)))
    o = jnp.broadcast_to(jnp.asarray(scene.camera.position), centres.shape)
    found = closest(world.groups, o, centres - o, 0.0)
    assert bool(jnp.all(found[0])) and set(np.asarray(found[2]).tolist()) == {0, 1, 2, 3}
    faces = np.asarray(_face_on(world, found, o, centres - o, 0.0))
    if smooth:
        assert faces.tolist() == [0, 0, 0, 0]
    else:
        assert sorted(faces.tolist()) == [-4, -3, -2, -1]


def test_a_frustums_faces_tell_its_side_met_from_within_and_its_caps():
    """The side seen from without, the same side seen from within (over an open rim) and the
    caps are four faces; the rim's edge function is 0 on the rim between any two of them."""
    from raytrace_jax.geometry._cone import BOTTOM, INSIDE, SIDE, TOP

    face = lambda n, d: int(rt.Cylinder.face(jnp.asarray(n), jnp.asarray(d)))
    assert face((1.0, 0, 0.2), (-1.0, 0, 0)) == SIDE
    assert face((1.0, 0, 0.2), (1.0, 0, 0)) == INSIDE
    assert face((0, 0, 1.0), (0, 0, -1.0)) == TOP
    assert face((0, 0, -1.0), (0, 0, 1.0)) == BOTTOM
    edge = lambda o, d, fa, fb: float(
        rt.Cylinder.face_edge((True,), jnp.asarray(o), jnp.asarray(d), fa, fb)
    )
    down = (0.0, 0.0, -1.0)
    for fa, fb in ((SIDE, TOP), (INSIDE, TOP), (SIDE, INSIDE)):
        # lines just through the top disc, on its rim and just outside it
        assert edge((0.9, 0, 2.0), down, fa, fb) > 0
        assert abs(edge((1.0, 0, 2.0), down, fa, fb)) < 1e-6
        assert edge((1.1, 0, 2.0), down, fa, fb) < 0
    # the rim nearer the line where no cap says which: the bottom's, for a line near it
    assert abs(edge((1.0, -1.0, -0.05), (0.0, 1.0, 0.05), SIDE, INSIDE)) < 1e-6
    # a ray leaving the open side from within meets the far wall, or leaves through the top:
    # the outline margin counts the side's roots ahead of it, not the one it starts at
    margin = lambda d: float(
        rt.Cylinder.margin((False,), jnp.asarray((0.99, 0, 0.5)), jnp.asarray(d))
    )
    assert margin((-1.0, 0.0, 0.0)) > 0 > margin((-1.0, 0.0, 2.0))


@pytest.mark.slow  # ~50 s
def test_a_flat_meshs_creases_move_with_it(x64):
    """The lit flat pyramid moved sideways: its outline and the creases between its sides,
    edges within one mesh, move; the edge-aware derivative agrees with differences of the pixel
    integral (measured -0.7%); plain AD is 0 (each side's shade is constant)."""
    loss = lambda x, g="plain", spp=1: jnp.sum(
        rt.render(_lit_pyramid(x), gradients=g, spp=spp, depth=0) * RAMP
    )
    x = jnp.asarray(0.1)
    fd = (loss(x + 0.01, spp=1024) - loss(x - 0.01, spp=1024)) / 0.02
    assert abs(float(jax.grad(loss)(x))) < 1e-9
    assert abs(float(jax.grad(loss)(x, EDGES)) / float(fd) - 1) < 0.05


@pytest.mark.slow  # ~60 s
def test_an_open_tubes_rim_moves_with_it(x64):
    """An open tube seen into, lit from the eye: over its front rim its inside is seen beside its
    outside, an edge within one face of one object (the side met from within and from without).
    Moved sideways, the derivative of the pixels around the rim agrees with differences of the
    pixel integral (measured +3.7%; without the rim's term, +22%)."""

    def scene(x):
        place = rt.translate(x, -0.3, 0.0) @ rt.rotate((1, 0, 0), -1.0) @ rt.rotate((0, 0, 1), 0.3)
        tube = rt.Cylinder(
            rt.Material(diffuse=0.7, ambient=0.2), place @ rt.scale(0.5, 0.5, 0.6), False
        )
        camera = rt.Camera((0, 0, DIST), look_at=(0, 0, 0), width=N, height=N, fov=FOV)
        return rt.Scene(camera, (tube,), (rt.PointLight((0.0, 0.0, DIST), 1.0),), ambient=0.1)

    window = np.zeros((N, N, 1))
    window[4:8, 4:8] = 1.0  # the rim's pixels, clear of the outline
    loss = lambda x, g="plain", spp=16: jnp.sum(
        rt.render(scene(x), gradients=g, spp=spp, depth=0) * window
    )
    x = jnp.asarray(0.1)
    fd = (loss(x + 0.01, spp=1024) - loss(x - 0.01, spp=1024)) / 0.02
    assert abs(float(jax.grad(loss)(x, EDGES)) / float(fd) - 1) < 0.05


def _dense_signatures(world, rays, depth):
    """The reference: every node of the dense tree searched, level by level (B^l n rays)."""
    from raytrace_jax._search import search_level
    from raytrace_jax._signatures import Node, _face_on, object_of

    nodes = []
    for level in range(depth + 1):
        tmin = world.eps if level else 0.0
        found, children, _ = search_level(world, rays, tmin)
        face = _face_on(
            world, (found.hit, found.group, found.item), rays.origin, rays.direction, tmin
        )
        obj = jnp.where(found.hit, object_of(world, found.group, found.item), -1)
        nodes.append(Node(found, obj, face))
        rays = children
    return nodes


def _glass_mirror_and_boxes():
    """Glass before a mirror and boxes (faces), a light (shadow rays): its world and the
    primary rays of a 19 x 15 lattice over its 9 x 7 image."""
    from raytrace_jax._edges import camera_rays
    from raytrace_jax._level import primary, world_of

    glass = rt.Material(transmissive=0.8, reflective=0.2, index=1.5)
    mirror = rt.Material(reflective=0.9)
    scene = rt.Scene(
        rt.Camera((0.3, 0.5, 4), look_at=(0, 0, 0), width=9, height=7, fov=50.0),
        (
            rt.Sphere(glass, center=(0, 0, 0), radius=0.8),
            rt.Box(mirror, rt.translate(0.5, 0, -2) @ rt.rotate((0, 1, 0), 0.4)),
            rt.Box(rt.Material(diffuse=0.7), rt.translate(0, -1.2, 0) @ rt.scale(6, 0.2, 6)),
        ),
        (rt.PointLight((2.0, 3.0, 2.0), 1.0),),
    )
    world = world_of(scene, rt._scene.Features.of(scene), 0.0, False)
    grid = np.stack(np.meshgrid(np.linspace(0, 9, 19), np.linspace(0, 7, 15)), -1).reshape(-1, 2)
    o, d = camera_rays(scene.camera, jnp.asarray(grid, jnp.float32))
    return world, primary(o, d, jnp.arange(grid.shape[0]), None)


def _levels_of(trees, branches: int, n: int):
    """`trees` laid out as `_dense_signatures` does: a `Node` a level (B^l n slots), the
    per-light arrays lights first."""
    from raytrace_jax._search import Level
    from raytrace_jax._signatures import children_of, level_count, read

    def node_at(level, slot, point):
        """Node q of level l + 1 is branch q // B^l of node q mod B^l: from the root, q's
        digits in base B, the lowest first."""
        rows = jnp.broadcast_to(point, jnp.broadcast_shapes(slot.shape, point.shape))
        for j in range(level):
            rows = children_of(trees, j, rows, (slot // branches**j) % branches)
        return read(trees, level, rows)

    out = []
    lights_first = lambda x: None if x is None else jnp.moveaxis(x, 1, 0)
    for l in range(level_count(trees)):
        slot, point = jnp.arange(branches**l)[:, None], jnp.arange(n)[None, :]
        node = node_at(l, slot, point)
        node = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), node)
        lv = node.level
        level = Level(
            lv.active,
            lv.hit,
            lv.group,
            lv.item,
            lights_first(lv.blocked),
            lights_first(lv.crossed),
            None,
        )
        out.append(node._replace(level=level))
    return out


@pytest.mark.slow  # 20 to 22 s on 2 cores (chunks of 64; one chunk a level takes longer)
@pytest.mark.parametrize("chunk", [None, 64])
def test_compacted_signatures_equal_the_dense_tree_in_one_chunk_or_many(monkeypatch, chunk):
    """Glass before a mirror and boxes (faces), a light (shadow rays), depth 3: the compacted
    search's signatures are the dense tree's, node for node, where every live node is held
    (searched in one chunk a level, or in chunks of 64 up to the last live one), and so are
    those of two batches searched into one lattice's trees; with too few slots it says that a
    level needed more."""
    if chunk is not None:
        monkeypatch.setattr(rt._signatures, "CHUNK", chunk)
    from raytrace_jax._edges import dense_branches
    from raytrace_jax._signatures import hashes, signatures

    world, rays = _glass_mirror_and_boxes()
    n, B = rays.active.shape[0], dense_branches(world)
    dense = jax.jit(lambda: _dense_signatures(world, rays, 3))()
    held, keys, needed = jax.jit(lambda: signatures(world, rays, 3, 4.0))()
    live = [int(node.level.active.sum()) for node in dense]
    assert live[1] < dense[1].level.active.size and live[3] > 0  # empty nodes, and deep ones
    assert 0 < float(needed) <= 4.0
    np.testing.assert_allclose(float(needed), max(live[1:]) / n)
    for a, b in zip(dense, _levels_of(held, B, n), strict=True):
        jax.tree.map(np.testing.assert_array_equal, a, b)
    half = lambda lo, hi: jax.tree.map(lambda x: x[lo:hi], rays)
    first, _, _ = jax.jit(lambda: signatures(world, half(0, 100), 3, 4.0, room=n - 100))()
    joined = jax.jit(lambda: signatures(world, half(100, n), 3, 4.0, 0, first)[0])()
    assert joined.points == n
    for a, b in zip(dense, _levels_of(joined, B, n), strict=True):
        jax.tree.map(np.testing.assert_array_equal, a, b)
    # each point's key: the sum of its live nodes' hashes
    slot = lambda node: jnp.arange(node.object.shape[0], dtype=jnp.int32) // n
    each = [hashes(l, slot(node), node).reshape(-1, n, 3) for l, node in enumerate(dense)]
    np.testing.assert_array_equal(keys, sum(jnp.sum(h, 0, dtype=jnp.uint32) for h in each))
    assert len(np.unique(np.asarray(keys), axis=0)) > 10  # the keys tell points apart
    few = 0.5 * float(needed)  # the first level that overflows is seen (later ones lack rays)
    assert float(jax.jit(lambda: signatures(world, rays, 3, few)[2])()) > few
    enough = jax.jit(lambda: signatures(world, rays, 3, float(needed)))()  # below 1: level 0 fits
    assert float(enough[2]) == float(needed) and float(needed) < 1
    np.testing.assert_array_equal(enough[1], keys)


def test_inactive_points_have_empty_signatures_and_leave_the_others_alone(monkeypatch):
    """Points whose primary rays are inactive (a further round's segments without a crossing)
    are not searched: every node of theirs reads "none" and their keys are 0, while the active
    points' trees and keys are those of the batch with every point active."""
    monkeypatch.setattr(rt._signatures, "CHUNK", 64)  # the skipped chunks are whole ones too
    from raytrace_jax._edges import dense_branches
    from raytrace_jax._signatures import signatures

    world, rays = _glass_mirror_and_boxes()
    n, B = rays.active.shape[0], dense_branches(world)
    live = np.arange(n) % 5 < 2  # scattered, not packed first
    some = rays._replace(active=jnp.asarray(live))
    full, keys, _ = jax.jit(lambda: signatures(world, rays, 3, 4.0))()
    part, part_keys, _ = jax.jit(lambda: signatures(world, some, 3, 4.0))()
    np.testing.assert_array_equal(np.asarray(part_keys)[live], np.asarray(keys)[live])
    assert not np.asarray(part_keys)[~live].any() and np.asarray(keys)[~live].all()
    for a, b in zip(_levels_of(full, B, n), _levels_of(part, B, n), strict=True):
        columns = np.tile(live, a.object.shape[0] // n)
        assert np.asarray(a.level.active)[columns].any()
        assert not np.asarray(b.level.active)[~columns].any()
        assert (np.asarray(b.object)[~columns] == -1).all()
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            x, y = np.asarray(x), np.asarray(y)  # per-light arrays: lights first
            at = (slice(None),) * (x.shape[0] != columns.size) + (columns,)
            np.testing.assert_array_equal(x[at], y[at])


def test_a_faceted_mesh_of_320_triangles_keeps_its_facets_in_the_narrowed_trees():
    """A glass icosphere without normals (320 flat triangles: faces -1 - item, items and faces
    kept as int16) before a mirror box, a light, depth 2: the trees read back every node of
    the dense tree, facets and the triangles the shadow rays cross included."""
    import trimesh

    from raytrace_jax._edges import camera_rays, dense_branches
    from raytrace_jax._level import primary, world_of
    from raytrace_jax._signatures import _narrowed, signatures

    sphere = trimesh.creation.icosphere(2)
    glass = rt.Material(transmissive=0.8, reflective=0.2, index=1.5)
    mesh = rt.TriangleMesh(np.asarray(sphere.vertices), np.asarray(sphere.faces), material=glass)
    scene = rt.Scene(
        rt.Camera((0.3, 0.5, 4), look_at=(0, 0, 0), width=9, height=7, fov=50.0),
        (mesh, rt.Box(rt.Material(reflective=0.9), rt.translate(0.5, 0, -2))),
        (rt.PointLight((2.0, 3.0, 2.0), 1.0),),
    )
    world = world_of(scene, rt._scene.Features.of(scene), 0.0, False)
    grid = np.stack(np.meshgrid(np.linspace(0, 9, 19), np.linspace(0, 7, 15)), -1).reshape(-1, 2)
    o, d = camera_rays(scene.camera, jnp.asarray(grid, jnp.float32))
    rays = primary(o, d, jnp.arange(grid.shape[0]), None)
    n, B = grid.shape[0], dense_branches(world)
    dense = jax.jit(lambda: _dense_signatures(world, rays, 2))()
    trees = jax.jit(lambda: signatures(world, rays, 2, 4.0)[0])()
    assert trees.nodes.face.dtype == jnp.int16 and trees.nodes.level.item.dtype == jnp.int16
    assert _narrowed(world, dense[0]).object.dtype == jnp.int16
    assert (np.asarray(dense[1].face) < -127).any()  # facets past int8's range
    for a, b in zip(dense, _levels_of(trees, B, n), strict=True):
        jax.tree.map(np.testing.assert_array_equal, a, b)


# both slow (15 s and 26 s on 2 cores): in the default run the crossings' search runs in the
# edge term's gradient tests and in the test of inactive points' signatures
@pytest.mark.slow
@pytest.mark.parametrize("segments", [None, 16])
def test_segments_compared_by_their_keys_find_every_crossing(monkeypatch, segments):
    """The crossings of the segments whose ends' keys differ (compared in one step, or 16
    segments a step) are those of every segment compared node by node, on the lattice and
    between two lattices (a further round's segments); alike keys, alike signatures."""
    from raytrace_jax import _edges
    from raytrace_jax._signatures import signatures

    if segments is not None:
        monkeypatch.setattr(_edges, "SEGMENTS", segments)
    world, rays = _glass_mirror_and_boxes()
    B = _edges.dense_branches(world)
    trees, keys, _ = jax.jit(lambda: signatures(world, rays, 3, 4.0))()
    seg_a, seg_b = _edges._segments(15, 19)
    picked = np.arange(0, seg_a.size, 3)  # the second lattice: the first ends of every third
    # the signatures of the points seg_a[picked], as a lattice of their own
    picked_rays = jax.tree.map(lambda x: x[seg_a[picked]], rays)
    sub, sub_keys, _ = jax.jit(lambda: signatures(world, picked_rays, 3, 4.0))()
    np.testing.assert_array_equal(sub_keys, keys[seg_a[picked]])  # a point's key is its own
    cases = [
        _edges.Pairs(trees, keys, seg_a, trees, keys, seg_b),
        _edges.Pairs(sub, sub_keys, np.arange(picked.size), trees, keys, seg_b[picked]),
    ]
    for pairs in cases:
        a, b = np.asarray(pairs.a), np.asarray(pairs.b)
        masks, meta = _edges._first_differences(
            pairs.a_trees, trees, jnp.asarray(a), jnp.asarray(b), B
        )
        truth = set()
        for mask, (level, light) in zip(masks, meta):
            for node, seg in zip(*np.nonzero(np.asarray(mask))):
                truth.add((level, int(node), light, int(a[seg]), int(b[seg])))
        cr = jax.jit(lambda pairs: _edges._crossings(pairs, B, 4096))(pairs)
        valid = np.asarray(cr.valid)
        found = {
            (int(l), int(q), int(j), int(p), int(r))
            for l, q, j, p, r, v in zip(cr.level, cr.node, cr.light, cr.a, cr.b, valid)
            if v
        }
        assert int(cr.count) == valid.sum() == len(truth) > 20 and found == truth
        differs = np.any(np.asarray(pairs.a_keys)[a] != np.asarray(pairs.b_keys)[b], axis=-1)
        crossed = np.zeros(b.size, bool)
        for _, _, _, p, r in truth:
            crossed[(a == p) & (b == r)] = True
        np.testing.assert_array_equal(differs, crossed)
