"""Edge-aware derivatives of whole images (float64). On three scenes, as
`benchmarks/edge_scenes.py` measures them: the derivative of an L2 loss by `gradients="edges"`
against central differences of the pixel integral (1,024 rotated samples per pixel), same sign,
within 5% and per-pixel cosine at least 0.9, where plain AD misses every row (by more than 5% or
with a cosine below 0.9); and on a faceted glass mesh of `benchmarks/edge_truth.py`'s suite, a
derivative that stays bounded."""

import sys

import jax
import jax.numpy as jnp
import pytest
from conftest import ROOT, shared_path

pytestmark = pytest.mark.slow  # 3 to 5 minutes a scene on 2 cores

sys.path.insert(0, str(ROOT / "benchmarks"))
_enabled = jax.config.jax_enable_x64
import edge_scenes  # noqa: E402  (it turns float64 on for its own runs)

jax.config.update("jax_enable_x64", _enabled)

import raytrace_jax as rt  # noqa: E402

SIZE, SPP, FD_SPP, STEPS = 32, 64, 1024, (2e-2, 1e-2, 5e-3)
ALL = edge_scenes.PARAMETERS


def _meets(derivative, cosine, truth):
    return derivative * truth > 0 and abs(derivative / truth - 1) <= 0.05 and cosine >= 0.9


@pytest.mark.parametrize(
    "name, parameters",
    [
        ("glass", ALL),
        ("corpus", ALL),
        # the point light's differences spread by 20% over these steps (docs/edges.md): no truth
        ("showcase", ("index", "object x", "fov")),
    ],
)
def test_edge_aware_loss_derivatives_meet_the_measure(x64, name, parameters):
    if name == "corpus":
        shared_path("scenes", "sbt", edge_scenes.CORPUS_SCENE)
    ((_, scene, depth, move),) = edge_scenes.scenes(SIZE, [name])
    rows, _ = edge_scenes.measure(scene, depth, move, SPP, FD_SPP, STEPS)
    for p in parameters:
        truth = rows[p]["fd"][-1]
        assert _meets(*rows[p]["edges"], truth), (p, rows[p])
        assert not _meets(*rows[p]["plain"], truth), (p, rows[p])


def test_shadows_seen_through_a_faceted_glass_mesh_stay_bounded(x64):
    """Through a glass icosphere of 80 flat triangles the shadow edges' functions jump where the
    rebuilt chain crosses from facet to facet: such a root is no edge (weighted by 1 / |grad h|,
    it would add a derivative of about 1e13). The light's x moves only shadows, which plain AD
    gets nearly right on this image (-0.1% of the truth in `benchmarks/edge_truth.py`): the
    edge-aware derivative stays close."""
    import edge_truth

    scene, parameters = edge_truth.suite((16, 12))["mesh"]
    light_x = [p for p in parameters if p[0] == "light x"]

    def mean(gradients):
        h = jnp.zeros(1)
        render = lambda h: rt.render(
            edge_truth.moved(scene, light_x, h), depth=5, spp=4, gradients=gradients
        )
        return float(jax.grad(lambda h: jnp.mean(render(h)))(h)[0])

    plain, edges = mean("plain"), mean("edges")
    assert plain < 0 and abs(edges / plain - 1) < 0.2
