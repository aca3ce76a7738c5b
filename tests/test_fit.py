"""`rt.fit`: parameters by function and by `.ray` name, bounds, recovery from several starts,
under noise, with masks, several views and solvers; the honest verdict; clear errors."""

import math
import warnings

import colour
import equinox as eqx
import fit_mirror
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import raytrace_jax as rt
from raytrace_jax import _fit
from raytrace_jax._colour import srgb_encode
from raytrace_jax._parameters import from_free, inside, select, to_free

NAMED = """SBT-raytracer 1.0
camera { position = (0,0,3); viewdir = (0,0,-1); updir = (0,1,0); fov = 40; }
point_light { position = (2,3,4); color = (1,1,1); }
material = { name glass; transmissive = (0.8,0.8,0.8); index = 1.5; }
sphere { name = ball; }
translate(1,0,0, sphere { material = glass; })
translate(0,0,-2, square { name = wall; material = { diffuse = (0.5,0.5,0.5); }; })
"""


def mirrors(kr=(0.7, 0.4), color=(1.0, 0.9, 0.8), size=16) -> rt.Scene:
    """examples/fit_mirror.py's scene (two mirror spheres, one light), small by default."""
    return fit_mirror.scene(kr, color, size)


fitted = fit_mirror.where  # both k_r and the light's colour


def test_names_of_a_ray_file_select_what_they_name():
    scene = rt.parse_scene(NAMED, width=8)
    assert dict(scene.names) == {"ball": (0,), "glass": (0, 1), "wall": (2,)}
    (index,) = select(scene, "glass.index")
    assert index.moves_edges and index.bounds == (1.0, math.inf)
    moved = index.set(scene, jnp.asarray(1.7))
    np.testing.assert_allclose(
        [o.material.index for o in moved.objects], [1.7, 1.7, 1.5], rtol=1e-6
    )
    (t,) = select(scene, "wall.translation")
    np.testing.assert_allclose(t.get(scene), [0, 0, -2])
    np.testing.assert_allclose(t.get(t.set(scene, jnp.asarray([1.0, 2, 3]))), [1, 2, 3])
    params = select(scene, ["camera.fov", "lights[0].position", "lights[0].color", "ambient"])
    assert [p.moves_edges for p in params] == [True, True, False, False]
    assert params[0].bounds == (0.0, 180.0)


def test_a_function_names_its_leaves_by_path():
    params = select(mirrors(), fitted)
    assert [p.name for p in params] == [
        "objects[2].material.reflective",
        "objects[3].material.reflective",
        "lights[0].color",
    ]
    assert [p.bounds for p in params] == [(0.0, 1.0), (0.0, 1.0), (0.0, math.inf)]
    assert not any(p.moves_edges for p in params)
    (center,) = select(mirrors(), lambda s: s.objects[2].transform)
    assert center.moves_edges
    # the names a function's parameters get are names `where` takes (the CLI's --param too)
    again = select(mirrors(), [p.name for p in params])
    assert [p.name for p in again] == [p.name for p in params]
    for a, b in zip(again, params):
        assert a.bounds == b.bounds and a.moves_edges == b.moves_edges
        np.testing.assert_array_equal(a.get(mirrors()), b.get(mirrors()))


@pytest.mark.parametrize(
    "where, message",
    [
        ("glas.index", "no object or material is named 'glas'"),
        ("glass.colour", "has no field 'colour'"),
        ("objects[0].material.translation", "material has the fields"),
        ("camera.material.fov", "material has the fields"),
        ("objects[0].matrial.index", "bad parameter name .*one of: NAME.FIELD"),
        ("objects[9].index", "index 9 is out of range"),
        ("camera.width", "expected one of"),
        ("glass", "name a field after the dot"),
        (["glass.index", "glass.index"], "twice"),
        ((), "names"),
        (lambda s: s.objects[0].material, "must return leaves"),
        (lambda s: (), "selects no parameter"),
        (lambda s: s.missing, r"where\(scene\) failed: AttributeError"),
    ],
)
def test_a_bad_selection_is_refused_before_rendering(where, message):
    with pytest.raises(ValueError, match=message):
        select(rt.parse_scene(NAMED, width=8), where)


def test_bounds_are_kept_by_a_map_that_returns_the_start():
    for bounds, x in [
        ((0.0, 1.0), 0.3),
        ((1.0, math.inf), 1.52),
        ((-math.inf, 2.0), -5.0),
        ((-math.inf, math.inf), 0.7),
    ]:
        back = from_free(to_free(jnp.float32(x), bounds), bounds)
        assert abs(float(back) - x) <= 4 * np.finfo(np.float32).eps * max(1, abs(x)), (bounds, x)
        assert bounds[0] < float(from_free(jnp.float32(-5.0), bounds)) or bounds[0] == -math.inf
    (kr,) = select(mirrors(kr=(0.0, 1.0)), lambda s: s.objects[2].material.reflective)
    np.testing.assert_allclose(inside(kr, 0.0), 1e-3)  # a start on a bound moves inside
    with pytest.raises(ValueError, match="outside its bounds"):
        inside(kr, 1.5)


def test_the_srgb_loss_uses_colour_sciences_transfer():
    x = np.linspace(0.0, 1.5, 1001)
    np.testing.assert_allclose(
        srgb_encode(jnp.asarray(x)), colour.cctf_encoding(x, function="sRGB"), atol=1e-6
    )
    assert np.all(np.isfinite(jax.vmap(jax.grad(srgb_encode))(jnp.asarray(x))))


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
@pytest.mark.parametrize("start", [((0.2, 0.9), (0.5, 0.5, 0.5)), ((0.95, 0.05), (2.0, 1.5, 0.3))])
def test_fit_recovers_reflectivities_and_a_light_colour_from_several_starts(start):
    target = rt.render(mirrors(), depth=1)
    with warnings.catch_warnings():  # the fit sizes the ray buffer before its jitted steps
        warnings.simplefilter("error", rt.DenseTreeWarning)
        result = rt.fit(mirrors(*start), target, fitted, depth=1)
    assert result.converged, result.message
    for value, true in zip(result.values.values(), ((0.7,) * 3, (0.4,) * 3, (1.0, 0.9, 0.8))):
        np.testing.assert_allclose(value, true, atol=1e-3)
    assert result.losses[0] > result.losses[-1] and len(result.losses) <= result.steps
    np.testing.assert_allclose(fitted(result.scene)[2], result.values["lights[0].color"])


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_fit_under_noise_lands_within_the_noise():
    """k_r of one sphere from a target with Gaussian noise sigma: the least-squares estimate has
    standard deviation sigma / |d(image)/d(k_r)| (linear in k_r), and lands within 4 of them."""
    sigma, where = 0.02, lambda s: s.objects[2].material.reflective
    clean = rt.render(mirrors(), depth=1)
    noisy = clean + sigma * np.random.default_rng(0).standard_normal(clean.shape)
    jac = jax.jacfwd(lambda k: rt.render(mirrors(kr=(k, 0.4)), depth=1))(0.7)
    spread = sigma / float(jnp.sqrt(jnp.sum(jac**2) / 3))  # per channel
    result = rt.fit(mirrors(kr=(0.2, 0.4)), noisy, where, depth=1)
    assert result.converged, result.message
    assert np.all(np.abs(result.values["objects[2].material.reflective"] - 0.7) < 4 * spread)
    assert spread < 0.05  # the test measures something


@pytest.mark.slow  # 14 s on 2 cores: the default run stays under 8 minutes
def test_fit_with_a_mask_weights_srgb_and_bfgs():
    target = np.array(rt.render(mirrors(), depth=1))
    mask = np.ones(target.shape[:2], bool)
    mask[:, 12:] = False  # the right sphere's right edge is corrupted in the target, and masked
    target[:, 12:] *= 0.5
    where = lambda s: s.objects[3].material.reflective
    result = rt.fit(
        mirrors(kr=(0.7, 0.1)), target, where, mask=mask, space="srgb", solver="bfgs", depth=1
    )
    assert result.converged, result.message
    np.testing.assert_allclose(result.values["objects[3].material.reflective"], 0.4, atol=1e-3)
    assert isinstance(result.result, type(optx.RESULTS.successful))


@pytest.mark.parametrize("moving", [1, 4])
def test_central_differences_trace_one_render_however_many_values_move_edges(moving):
    """The differences' Jacobian maps one render over every moved component: `image_of` is
    traced twice (its shading JVP and the moved renders) whether one value moves edges or
    four. Each component's column is its central difference; the others' is AD; reverse mode
    gives the same columns."""
    traces = []
    weights = jnp.arange(1.0, 8.0)[:, None]

    def image_of(values):  # stands for a render (7, n): each trace of it is counted
        traces.append(1)
        return weights * jnp.sin(10 * jnp.concatenate([jnp.ravel(v) for v in values]))

    values = (jnp.asarray(0.3), jnp.asarray([0.5, -0.2]))
    values += tuple(jnp.asarray(0.1 * k) for k in range(moving - 1))
    moves_edges = (False, *(True,) * moving)
    jacobian = jax.jacfwd(_fit._with_differences(image_of, moves_edges))(values)
    assert len(traces) == 2
    x = np.concatenate([np.ravel(v) for v in values])
    columns = np.concatenate([np.asarray(j).reshape(7, x.size, -1) for j in jacobian], axis=2)
    flags = np.concatenate([np.full(v.size, e) for v, e in zip(values, moves_edges)])
    h = _fit.DIFFERENCE_STEP * np.maximum(np.abs(x), 1.0)
    # sin(10 x): the difference quotient is 0.17% from the derivative at these steps
    difference = (np.sin(10 * (x + h)) - np.sin(10 * (x - h))) / (2 * h)
    slope = np.where(flags, difference, 10 * np.cos(10 * x))
    np.testing.assert_allclose(columns, weights[:, :, None] * np.diag(slope), rtol=1e-4, atol=1e-5)
    # reverse mode (a minimiser's gradient) transposes the same JVP: the same columns
    cotangent = jnp.linspace(-1.0, 1.0, 7 * x.size).reshape(7, x.size)
    images = _fit._with_differences(image_of, moves_edges)
    grads = jax.grad(lambda v: jnp.sum(cotangent * images(v)))(values)
    flat = np.concatenate([np.ravel(g) for g in grads])
    np.testing.assert_allclose(flat, np.einsum("ri,rij->j", cotangent, columns), rtol=1e-5)


def test_fits_of_one_structure_share_their_compiled_step(monkeypatch):
    """Fits of the same scene (but the fitted values) and parameters, from other starts and to
    other targets, trace the solver's step once; a repeated fit repeats its losses exactly; a
    value that is not fitted is part of the program (it prunes branches), so changing it traces
    anew."""
    traces = []
    objective = _fit._objective
    monkeypatch.setattr(_fit, "_objective", lambda solver: traces.append(1) or objective(solver))
    target = np.asarray(rt.render(mirrors(), depth=0))  # depth 0: a small program
    where = lambda s: s.lights[0].color
    steps = []

    def fit(kr, color, target):
        start = mirrors(kr, color)
        return rt.fit(start, target, where, depth=0, max_steps=3, progress=steps.append)

    first = fit((0.7, 0.4), (0.5, 0.5, 0.5), target)
    traced = len(traces)
    again = fit((0.7, 0.4), (0.5, 0.5, 0.5), target)
    steps.clear()
    other = fit((0.7, 0.4), (0.8, 0.2, 0.6), 0.9 * target)
    assert len(traces) == traced
    assert again.losses == first.losses and other.losses != first.losses
    # each step's loss is that of the values it reports (those the step started from)
    for step in steps:
        color = step.values["lights[0].color"]
        image = rt.render(eqx.tree_at(where, mirrors((0.7, 0.4), color), color), depth=0)
        assert float(jnp.mean((image - 0.9 * target) ** 2)) == pytest.approx(step.loss, rel=1e-5)
    assert len({s.loss for s in steps}) >= 2  # the values moved
    fit((0.7, 0.5), (0.5, 0.5, 0.5), target)  # objects[3]'s k_r, not fitted, changed
    assert len(traces) > traced


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_fit_sees_several_views_at_once():
    views = [
        rt.Camera((x, 0.5, 4), look_at=(0, -0.3, 0), fov=40, width=12, height=12)
        for x in (-2, 0, 2)
    ]
    true = mirrors(size=12)
    targets = np.stack(
        [rt.render(rt.Scene(v, true.objects, true.lights, true.ambient), depth=1) for v in views]
    )
    result = rt.fit(
        mirrors(kr=(0.3, 0.4), size=12), targets, "objects[2].reflective", cameras=views, depth=1
    )
    assert result.converged, result.message
    np.testing.assert_allclose(result.values["objects[2].reflective"], 0.7, atol=1e-3)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_the_verdict_says_when_a_fit_did_not_converge(capsys):
    target = rt.render(mirrors(), depth=1)
    result = rt.fit(mirrors(kr=(0.1, 0.4)), target, fitted, depth=1, max_steps=2, progress=True)
    assert not result.converged and "max_steps=2" in result.message and result.steps == 2
    lines = [x for x in capsys.readouterr().out.splitlines() if x.startswith("step")]
    assert len(lines) == 2 and "lights[0].color=(" in lines[0] and "loss" in lines[0]

    def interrupt(step):
        if step.step == 3:
            raise KeyboardInterrupt

    result = rt.fit(mirrors(kr=(0.1, 0.4)), target, fitted, depth=1, progress=interrupt)
    assert not result.converged and "interrupted after 3 steps" in result.message
    assert result.losses[-1] < result.losses[0]


def test_the_verdict_says_when_a_fit_stops_on_a_flat_step_of_the_loss():
    """An emissive square 0.3 to the right of the target's, 8x8 at 1 spp: no sample changes
    colour under a move of 0.1% or 1% (its edges are 0.064 and 0.155 from the next samples), so
    the loss is a flat step there and the fit cannot move; the solver's "successful" is not a
    minimum, and the verdict says so."""

    def square(x):
        glow = rt.Square(rt.Material(emissive=0.8), rt.translate(x, 0.05, 0))
        camera = rt.Camera((0, 0, 3), look_at=(0, 0, 0), fov=40, width=8, height=8)
        return rt.Scene(camera, (glow,), ())

    result = rt.fit(square(0.3), rt.render(square(0.0)), "objects[0].translation", depth=0)
    assert not result.converged and result.losses[-1] > 0
    assert "flat loss" in result.message and "objects[0].translation[0]" in result.message


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(targets=np.zeros((8, 8, 3))), "targets are 8x8 but scene.camera renders 16x16"),
        (dict(targets=np.zeros((16, 16, 4))), "RGB images"),
        (dict(targets=np.full((16, 16, 3), np.nan)), "NaN or Inf"),
        (dict(mask=np.ones((4, 4))), "does not fit"),
        (dict(mask=np.zeros((16, 16))), "no pixel"),
        (dict(solver="adam"), "solver must be one of"),
        (dict(space="lab"), "space must be"),
        (dict(loss="l1"), "loss must be 'l2'"),
        (dict(gradients="exact"), "gradients must be one of"),
        (dict(gradients=rt.EdgeGradients(spp=8)), "EdgeGradients.spp must be a perfect square"),
        (dict(where=lambda s: s.objects[0].material), "must return leaves"),
        (dict(cameras=[rt.Camera((0, 0, 3), width=16, height=16)] * 2), "2 cameras for 1 target"),
    ],
)
def test_bad_fits_are_refused_before_rendering(change, message):
    args = dict(targets=np.zeros((16, 16, 3)), where=fitted) | change
    with pytest.raises(ValueError, match=message):
        rt.fit(mirrors(), args.pop("targets"), args.pop("where"), **args)


def test_differences_are_central_for_edge_values_and_ad_for_the_others(x64):
    """The JVP of `_with_differences`: exact AD along values that move no edge, the central
    difference with step DIFFERENCE_STEP max(|x|, 1) along those that do; linear, so
    transposable (jax.grad works)."""
    f = lambda v: jnp.stack([jnp.sin(v[0][0]) * v[1], v[0][1] ** 3 + v[1] ** 2])
    g = _fit._with_differences(f, (True, False))
    x = (jnp.asarray([0.3, 2.0]), jnp.asarray(1.5))
    jac = jax.jacfwd(g)(x)
    h0, h1 = _fit.DIFFERENCE_STEP * 1.0, _fit.DIFFERENCE_STEP * 2.0
    fd0 = (f(((0.3 + h0, 2.0), 1.5)) - f(((0.3 - h0, 2.0), 1.5))) / (2 * h0)
    fd1 = (f(((0.3, 2.0 + h1), 1.5)) - f(((0.3, 2.0 - h1), 1.5))) / (2 * h1)
    np.testing.assert_allclose(jac[0][:, 0], fd0, rtol=1e-6)
    np.testing.assert_allclose(jac[0][:, 1], fd1, rtol=1e-6)
    assert abs(float(jac[0][1, 1]) - 12.0) > 1e-5  # a difference, not the derivative 3 x^2
    np.testing.assert_allclose(jac[1], [np.sin(0.3), 3.0], rtol=1e-6)  # AD
    grad = jax.grad(lambda v: jnp.sum(g(v)))(x)
    np.testing.assert_allclose(
        grad[0], fd0.sum() * np.array([1, 0]) + fd1.sum() * np.array([0, 1]), rtol=1e-6
    )


@pytest.mark.slow  # ~120 s: two fits of a 17-object scene
def test_fit_recovers_an_index_where_plain_ad_stalls():
    """The index moves the checker's edges seen through the sphere: plain AD misses that and
    stalls (the verdict says so); the default gradients (differences there) recover it."""
    from fit_glass import scene, where

    target = rt.render(scene(1.52, 0.8, 32), depth=2)
    plain = rt.fit(scene(1.3, 0.5, 32), target, where, depth=2, gradients="plain")
    auto = rt.fit(scene(1.3, 0.5, 32), target, where, depth=2)
    assert not plain.converged and "stalled" in plain.message
    assert abs(float(plain.values["objects[0].material.index"]) - 1.52) > 1e-2
    assert auto.converged, auto.message
    assert abs(float(auto.values["objects[0].material.index"]) - 1.52) < 2e-3
    np.testing.assert_allclose(auto.values["objects[0].material.transmissive"], 0.8, atol=1e-3)


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_the_cli_fits_a_named_material_and_writes_its_outputs(tmp_path):
    from raytrace_jax import cli

    text = NAMED.replace(
        "transmissive = (0.8,0.8,0.8)", "transmissive = (0.8,0.8,0.8); diffuse = (0.2,0.1,0.1)"
    )
    (tmp_path / "true.ray").write_text(text)
    (tmp_path / "start.ray").write_text(
        text.replace("transmissive = (0.8,0.8,0.8)", "transmissive = (0.3,0.3,0.3)")
    )
    target = tmp_path / "target.exr"
    assert (
        cli.main(
            [
                "render",
                str(tmp_path / "true.ray"),
                "-o",
                str(target),
                "--width",
                "12",
                "--depth",
                "2",
            ]
        )
        == 0
    )
    out = tmp_path / "fitted.json"
    argv = [
        "fit",
        str(tmp_path / "start.ray"),
        str(target),
        "--param",
        "glass.transmissive",
        "--depth",
        "2",
        "--gradients",
        "plain",  # k_t moves no edge: what "auto" gives it too
    ]
    argv += [
        "-o",
        str(out),
        "--render",
        str(tmp_path / "fit.png"),
        "--compare",
        str(tmp_path / "cmp.png"),
    ]
    assert cli.main(argv) == 0
    import json

    record = json.loads(out.read_text())
    np.testing.assert_allclose(record["values"]["glass.transmissive"], 0.8, atol=1e-3)
    assert record["converged"] and rt.read_image(tmp_path / "cmp.png").shape == (12, 36, 3)
    assert cli.main([*argv[:3], "--param", "glas.index"]) == 2  # a one-line error


@pytest.mark.slow  # ~3 min: the edge term's compile
def test_fit_with_the_edge_term_moves_an_edge_that_plain_ad_cannot():
    """A turned emissive square moved sideways: every sample keeps its colour under a small move,
    so plain AD's gradient is 0 and the fit cannot leave its start; the edge term's
    gradient moves it to the target's place, to the width of the 1-spp loss's flat steps."""
    from test_edges import _moving_square

    scene = lambda x: _moving_square(x, turn=0.3)
    target = rt.render(scene(0.13), depth=0)
    where = "objects[0].translation"
    x_of = lambda result: float(result.values[where][0])
    plain = rt.fit(scene(0.0), target, where, depth=0, gradients="plain", max_steps=20)
    edges = rt.fit(
        scene(0.0), target, where, depth=0, gradients=rt.EdgeGradients(spp=16), max_steps=40
    )
    assert abs(x_of(plain)) < 1e-6  # AD's gradient is 0: it cannot move
    assert abs(x_of(edges) - 0.13) < 0.03, edges.message


def test_a_step_to_non_finite_values_ends_the_fit_at_the_last_accepted_point():
    """A solver step the render refuses (a non-finite value) ends the fit with the values
    accepted before it and a verdict that says so, not an error from inside the program."""
    target = np.asarray(rt.render(mirrors(), depth=0))
    with jax.debug_nans(False):  # the NaN step is the point of the test
        solver = optx.GradientDescent(learning_rate=math.nan, rtol=1e-6, atol=1e-8)
        result = rt.fit(
            mirrors(color=(0.5, 0.5, 0.5)),
            target,
            lambda s: s.lights[0].color,
            solver=solver,
            depth=0,
            max_steps=5,
        )
    assert not result.converged and "non-finite" in result.message, result.message
    np.testing.assert_allclose(result.values["lights[0].color"], 0.5, rtol=1e-6)


@pytest.mark.parametrize("newton_to_cauchy", [3000.0, 6000.0, 20000.0])
def test_the_dogleg_step_ends_on_the_trust_regions_edge_in_float32(newton_to_cauchy):
    """`solver="dogleg"`: where the Newton step is thousands of times the Cauchy step (r(y) =
    J y + r0, J = diag(1 / ratio, 1): |Newton| = ratio |Cauchy|), a step between them has the
    trust region's length (`_dogleg.StableDoglegDescent`; optimistix's closed form for the
    two-norm missed by up to 67% here in float32, and gave NaN on the glass fit)."""
    import lineax as lx

    jac = jnp.diag(jnp.array([1.0 / newton_to_cauchy, 1.0], jnp.float32))
    info = optx.FunctionInfo.ResidualJac(jnp.ones(2, jnp.float32), lx.MatrixLinearOperator(jac))
    descent = _fit.solver_class("dogleg")(rtol=1e-6, atol=1e-8).descent
    y = jnp.zeros(2, jnp.float32)
    state = descent.query(y, info, descent.init(y, info))
    for radius in (1.14, 1.2, 1.8, 3.0, 6.0):  # in units of |Cauchy| (= 1 here)
        step, result = descent.step(jnp.float32(radius / state.newton_norm), state)
        assert result == optx.RESULTS.successful
        np.testing.assert_allclose(optx.two_norm(step), radius, rtol=1e-5)
    # a radius past the Newton step: the Newton step; inside the Cauchy step: C scaled to it
    step, _ = descent.step(jnp.float32(1.5), state)
    np.testing.assert_allclose(step, state.newton)
    step, _ = descent.step(jnp.float32(0.5 / state.newton_norm), state)
    np.testing.assert_allclose(step, 0.5 * state.cauchy / state.cauchy_norm, rtol=1e-6)
