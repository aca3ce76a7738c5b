"""The SBT camera model: framing, sampling positions and validation."""

import math

import numpy as np
import pytest

import raytrace_jax as rt


def _projected(camera_pos, target, look_at, up, fov, aspect, width, height):
    """Continuous pixel coordinates (column, row from the top) of `target`, written from the
    pinhole model independently of the library: right = f x up, image plane at distance 1."""
    f = np.subtract(look_at, camera_pos)
    f = f / np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    q = np.subtract(target, camera_pos)
    x, y, z = q @ r, q @ u, q @ f
    h = 2 * math.tan(math.radians(fov) / 2)
    w = h * aspect
    col = (x / z / w + 0.5) * width - 0.5
    row = height - (y / z / h + 0.5) * height - 0.5
    return col, row


@pytest.mark.parametrize(
    "fov, aspect, width, height",
    [(40.0, None, 64, 48), (70.0, None, 40, 40), (30.0, 2.0, 64, 48), (90.0, 0.75, 48, 64)],
)
def test_small_sphere_lands_on_its_projected_pixel(x64, fov, aspect, width, height):
    eye, look_at, up = (1.0, 2.0, 6.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    target = (0.6, 0.4, -0.5)
    cam = rt.Camera(
        eye, look_at=look_at, updir=up, fov=fov, aspect=aspect, width=width, height=height
    )
    radius = 0.03 * math.tan(math.radians(fov) / 2) * 7
    scene = rt.Scene(cam, (rt.Sphere(rt.Material(emissive=1.0), center=target, radius=radius),), ())
    image = np.asarray(rt.render(scene, depth=0, spp=16))[..., 0]
    assert image.sum() > 0
    rows, cols = np.indices(image.shape)
    centroid = (
        float((cols * image).sum() / image.sum()),
        float((rows * image).sum() / image.sum()),
    )
    expected = _projected(eye, target, look_at, up, fov, aspect or width / height, width, height)
    np.testing.assert_allclose(centroid, expected, atol=0.25)


def test_default_fov_is_unit_image_plane(x64):
    cam = rt.Camera((0, 0, 0), viewdir=(0, 0, -2), width=10, height=10)
    look, u, v = (np.asarray(x) for x in cam.frame())
    np.testing.assert_allclose(look, [0, 0, -1])
    np.testing.assert_allclose(np.linalg.norm(v), 1.0)
    np.testing.assert_allclose(math.degrees(2 * math.atan(0.5)), 53.13010235415598)


def test_corner_sampling_shifts_half_a_pixel(x64):
    kw = dict(viewdir=(0, 0, -1), width=4, height=2)
    centre = rt.Camera((0, 0, 0), **kw).primary_rays()[1]
    corner = rt.Camera((0, 0, 0), sampling="corner", **kw).primary_rays()[1]
    # corner: pixel (i, j) samples x = i / W, y = j / H with j = 0 the bottom row
    d = np.asarray(corner)
    top_left = d[0] / d[0, 2] * -1
    np.testing.assert_allclose(top_left[:2], [-0.5 * 2, 0.0], atol=1e-12)  # aspect 2: u spans 2
    assert not np.allclose(np.asarray(centre), d)


def test_rotated_sampling_keeps_one_sample_per_stratum_and_none_share_a_column():
    s = 5
    xy = np.asarray(
        rt.Camera((0, 0, 0), width=1, height=1, sampling="rotated").sample_offsets(s * s)
    )
    strata = {(int(x * s), int(y * s)) for x, y in xy}
    assert len(strata) == s * s  # stratified: one sample in each of the s x s cells
    for axis in (0, 1):  # n-rooks: the s^2 columns (rows) of a fine grid each hold one sample
        np.testing.assert_array_equal(np.sort(np.floor(xy[:, axis] * s * s)), np.arange(s * s))


def test_rotated_sampling_resolves_an_upright_edge_to_a_sample(x64):
    """One pixel spanning image x in [-1, 1] (fov 90, the plane z = -1), an emissive square
    covering x >= edge: its value is the covered fraction (1 - edge) / 2, which `spp` samples
    estimate to 1 / (2 spp) when no two share a column, and only to 1 / (2 sqrt(spp)) on a grid."""
    spp, errors = 16, {"rotated": [], "center": []}
    for edge in (-0.55, -0.2, 0.13, 0.4, 0.77):
        square = rt.Square(rt.Material(emissive=1.0), rt.translate(edge + 2, 0, -1) @ rt.scale(4))
        for sampling, error in errors.items():
            camera = rt.Camera((0, 0, 0), fov=90.0, width=1, height=1, sampling=sampling)
            value = rt.render(rt.Scene(camera, (square,), ()), spp=spp)[0, 0, 0]
            error.append(abs(float(value) - (1 - edge) / 2))
    assert max(errors["rotated"]) <= 0.5 / spp + 1e-12
    assert 0.5 / spp < max(errors["center"]) <= 0.5 / math.isqrt(spp) + 1e-12


def test_as_written_basis_keeps_vector_lengths(x64):
    cam = rt.Camera(
        (0, 0, 0), viewdir=(0, 0, -2), updir=(0, 3, 0), width=8, height=8, basis="as_written"
    )
    look, u, v = (np.asarray(x) for x in cam.frame())
    np.testing.assert_allclose(look, [0, 0, -2])
    np.testing.assert_allclose(v, [0, 3, 0])
    np.testing.assert_allclose(u, [6, 0, 0])  # updir x (-viewdir) = (0,3,0) x (0,0,2)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(viewdir=(0, 0, 0)), "zero length"),
        (dict(look_at=(1, 2, 3), position=(1, 2, 3)), "zero length"),
        (dict(viewdir=(0, 1, 0)), "parallel"),
        (dict(fov=0.0), "fov"),
        (dict(fov=float("nan")), "fov"),
        (dict(aspect=-1.0), "aspect"),
        (dict(width=0), "width"),
        (dict(height=-3), "height"),
        (dict(width=2.5), "width"),
        (dict(position=(0, float("inf"), 0)), "position"),
        (dict(sampling="jittered"), "sampling"),
    ],
)
def test_bad_camera(kwargs, field):
    args = dict(position=(0, 0, 0), width=4, height=4)
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        rt.Camera(**args)


def test_spp_must_be_a_square():
    cam = rt.Camera((0, 0, 0), width=4, height=4)
    scene = rt.Scene(cam, (rt.Sphere(center=(0, 0, -3), radius=1.0),), ())
    with pytest.raises(ValueError, match="perfect square"):
        rt.render(scene, spp=3)
