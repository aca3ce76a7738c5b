"""Image files: EXR keeps linear floats, 8-bit formats encode sRGB or raw, writes are atomic."""

import os
import stat

import colour
import numpy as np
import pytest

import raytrace_jax as rt


def _gradient_image():
    rng = np.random.default_rng(0)
    return rng.uniform(0, 1, size=(7, 9, 3)).astype(np.float32)


def test_exr_round_trip_is_exact(tmp_path):
    image = _gradient_image() * 4.0 - 1.0  # linear data outside [0, 1] too
    rt.write_image(tmp_path / "a.exr", image)
    back = rt.read_image(tmp_path / "a.exr")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, image)


def test_png_round_trip_within_one_step(tmp_path):
    image = _gradient_image()
    rt.write_image(tmp_path / "a.png", image)
    back = rt.read_image(tmp_path / "a.png")
    encoded = lambda x: np.asarray(colour.cctf_encoding(x, function="sRGB"))
    assert np.abs(encoded(back) - encoded(image)).max() <= 0.5 / 255 + 1e-6


def test_raw_png_truncates_like_the_reference_binary(tmp_path):
    image = np.array([[[0.0, 0.5, 1.0], [1.5, -0.2, 254.9 / 255]]], np.float32)
    rt.write_image(tmp_path / "a.png", image, encoding="raw")
    back = rt.read_image(tmp_path / "a.png", encoding="raw")
    np.testing.assert_array_equal(np.round(back * 255), [[[0, 127, 255], [255, 0, 254]]])


def test_failed_write_keeps_the_old_file(tmp_path):
    good = tmp_path / "a.png"
    rt.write_image(good, _gradient_image())
    before = good.read_bytes()
    with pytest.raises(ValueError, match="NaN"):
        rt.write_image(good, np.full((4, 4, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match="shape"):
        rt.write_image(good, np.zeros((4, 4, 7), np.float32))
    assert good.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]  # no temporary left behind


def test_unwritable_format(tmp_path):
    with pytest.raises(ValueError, match="no OpenImageIO writer"):
        rt.write_image(tmp_path / "a.notaformat", _gradient_image())


@pytest.mark.parametrize("suffix", [".tif", ".pfm", ".exr"])
def test_float_formats_round_trip_exactly(tmp_path, suffix):
    image = _gradient_image() * 4.0 - 1.0
    image[0, 0] = (1.0, 0.0, 0.0)  # top-left red: a flipped image would put it bottom-left
    rt.write_image(tmp_path / f"a{suffix}", image)
    np.testing.assert_array_equal(rt.read_image(tmp_path / f"a{suffix}"), image)


def test_new_file_mode_follows_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        rt.write_image(tmp_path / "a.png", _gradient_image())
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.png").stat().st_mode) == 0o640


def test_overwritten_file_keeps_its_mode(tmp_path):
    path = tmp_path / "a.png"
    path.write_bytes(b"old")
    path.chmod(0o664)
    rt.write_image(path, _gradient_image())
    assert stat.S_IMODE(path.stat().st_mode) == 0o664
    assert path.read_bytes() != b"old"


def test_symlink_is_written_through(tmp_path):
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "a.png"
    rt.write_image(target, np.zeros((2, 2, 3), np.float32))
    link = tmp_path / "link.png"
    link.symlink_to(target)
    rt.write_image(link, _gradient_image())
    assert link.is_symlink()
    np.testing.assert_array_equal(rt.read_image(link), rt.read_image(target))
    assert rt.read_image(target).shape == (7, 9, 3)
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["a.png"]


def test_missing_folder_is_refused_before_writing(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        rt.write_image(tmp_path / "no" / "a.png", _gradient_image())


def test_raw_encoding_of_float64_truncates_in_float64(tmp_path):
    """floor(255 c) of a float64 just below a level stays below it (float32 would round up)."""
    c = np.nextafter(128 / 255, 0.0)  # 127.99999... in float64; float32(c) * 255 is 128
    rt.write_image(tmp_path / "a.png", np.full((1, 1, 3), c), encoding="raw")
    assert np.round(255 * rt.read_image(tmp_path / "a.png", encoding="raw")).max() == 127
