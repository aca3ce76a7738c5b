"""The examples of docs/extensions.md, run small as a user would run them (their own checks of
the maths are in test_dielectrics, test_lights, test_textures and test_dispersion)."""

import absorbing_glass
import fit_spheres
import fresnel_glass
import numpy as np
import prism
import pytest
import soft_shadows
import textures


@pytest.mark.slow  # ~20 s each; the maths is tested in the default run elsewhere
def test_fresnel_glass_differs_from_constant_weights():
    images = fresnel_glass.main(size=24, out=None, depth=3)
    assert all(np.all(np.isfinite(i)) for i in images.values())
    assert np.abs(images["fresnel"] - images["constant"]).max() > 0.05


@pytest.mark.slow  # ~20 s each; the maths is tested in the default run elsewhere
def test_absorbing_glass_tints_the_thick_spheres():
    image = absorbing_glass.main(size=48, out=None, depth=3)
    third = image.shape[1] // 3
    ratio = lambda part: part[..., 2].mean() / part[..., 0].mean()  # blue over red
    assert ratio(image[:, 2 * third :]) < ratio(image[:, :third])  # amber absorbs blue most


@pytest.mark.slow  # ~20 s each; the maths is tested in the default run elsewhere
def test_soft_shadows_panels_are_finite_and_distinct():
    images = list(soft_shadows.main(size=24, out=None).values())
    assert all(np.all(np.isfinite(i)) for i in images)
    assert all(np.abs(a - b).max() > 1e-3 for k, a in enumerate(images) for b in images[k + 1 :])


def test_textures_example_reads_its_image_and_maps_it():
    image = textures.main(size=48, out=None)
    assert np.all(np.isfinite(image)) and image.std() > 0.05


def test_prism_spreads_red_and_blue_apart():
    image = prism.main(size=48, out=None, wavelengths=8)
    columns = np.arange(image.shape[1])
    centroid = lambda c: np.sum(image[..., c].sum(0) * columns) / image[..., c].sum()
    assert centroid(2) + 0.5 < centroid(0)  # blue bent further from the slit's side than red


@pytest.mark.slow  # ~45 s on 2 cores: the edge-aware gradient's compile
def test_fitting_spheres_positions_with_edge_gradients_recovers_them():
    """Four spheres (12 values) moved by up to 0.12 along the floor: the edge-aware fit puts
    every centre within 0.02 in 10 steps; plain AD, blind to their outlines and shadows, does
    not."""
    kwargs = dict(size=24, spheres=4, spp=16, max_steps=10)
    _, edges = fit_spheres.main(gradients="edges", **kwargs)
    _, plain = fit_spheres.main(gradients="plain", **kwargs)
    assert edges.max() < 0.02 < plain.max()
