"""The edges issue's measure on its three scenes, as `benchmarks/edge_scenes.py` takes it: the
derivative of a whole-image L2 loss (float64) by `gradients="edges"` against central differences
of the pixel integral (1,024 rotated samples per pixel), same sign, within 5% and per-pixel
cosine at least 0.9; plain AD misses every row (by more than 5% or with a cosine below 0.9)."""

import sys

import jax
import pytest
from conftest import ROOT, shared_path

pytestmark = pytest.mark.slow  # 3 to 5 minutes a scene on 2 cores

sys.path.insert(0, str(ROOT / "benchmarks"))
_enabled = jax.config.jax_enable_x64
import edge_scenes  # noqa: E402  (it turns float64 on for its own runs)

jax.config.update("jax_enable_x64", _enabled)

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
