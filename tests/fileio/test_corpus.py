"""The real SBT corpus (../shared, skipped where absent): standard files load and render,
extension files are refused by name, and the UT 2026 reference images are reproduced."""

import re
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import SHARED, shared_path

import raytrace_jax as rt

SBT = SHARED / "scenes/sbt"


def _grammar() -> dict[str, str]:
    if not (SBT / "SOURCES.md").exists():
        return {}
    rows = re.findall(
        r"^\| `(.+?)` \|.*\| (standard|ext:\S+) \|", (SBT / "SOURCES.md").read_text(), re.M
    )
    return dict(rows)


GRAMMAR = _grammar()
STANDARD = sorted(n for n, g in GRAMMAR.items() if g == "standard")
EXTENSION = sorted(n for n, g in GRAMMAR.items() if g != "standard")
# Texture maps are standard grammar, but the corpus ships no texture images: those files must be
# refused with a message naming the missing file.
TEXTURED = {n for n in STANDARD if (SBT / n).exists() and "map(" in (SBT / n).read_text()}
SMALL = [n for n in STANDARD if n not in TEXTURED and (SBT / n).stat().st_size < 3000]


@pytest.mark.parametrize("name", STANDARD or ["-"])
def test_standard_files_load(name):
    path = shared_path("scenes/sbt", name)
    if name in TEXTURED:
        with pytest.raises(rt.SceneError, match=r"map\(.*texture file .* not found"):
            rt.load_scene(path, width=32)
    else:
        scene = rt.load_scene(path, width=32)
        assert isinstance(scene, rt.Scene)


# Extensions that raytrace_jax reads (the lights of docs/lights.md).
SUPPORTED = {"spot_light", "area_light"}


@pytest.mark.parametrize("name", EXTENSION or ["-"])
def test_extension_files_are_refused_by_name(name):
    path = shared_path("scenes/sbt", name)
    keyword = GRAMMAR[name].removeprefix("ext:")
    if keyword in SUPPORTED:  # read; a file may still use a further extension, named then
        try:
            scene = rt.load_scene(path, width=32)
        except rt.SceneError as e:
            assert re.match(r".+:\d+:\d+: ", str(e)) and keyword not in str(e), str(e)
        else:
            kinds = {"spot_light": rt.SpotLight, "area_light": (rt.RectLight, rt.SphereLight)}
            assert any(isinstance(light, kinds[keyword]) for light in scene.lights)
        return
    with pytest.raises(rt.SceneError) as info:
        rt.load_scene(path, width=32)
    message = str(info.value)
    assert re.match(r".+:\d+:\d+: ", message)
    # the reported word is the first unknown one, or the construct that uses it
    named = ("extension", "expected", "not found", "texture maps", "malformed")
    assert keyword in message or any(word in message for word in named), message


def _render_small(name, compat="default", width=128):
    scene = rt.load_scene(shared_path("scenes/sbt", name), compat=compat, width=width)
    image = np.asarray(rt.render(scene, depth=5))
    assert image.shape[1] == width and np.all(np.isfinite(image))


@pytest.mark.parametrize("name", SMALL[:6] or ["-"])
def test_some_standard_files_render_finite(name):
    _render_small(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in STANDARD if n not in TEXTURED] or ["-"])
def test_every_standard_file_renders_finite(name):
    _render_small(name)


@pytest.mark.slow
@pytest.mark.parametrize("compat", sorted(rt.io.PRESETS))
@pytest.mark.parametrize("name", [n for n in STANDARD if n not in TEXTURED] or ["-"])
def test_every_standard_file_renders_under_every_preset(name, compat):
    """Every file that loads under a preset renders (finite) under it."""
    try:
        rt.load_scene(shared_path("scenes/sbt", name), compat=compat, width=16)
    except rt.SceneError as e:
        pytest.skip(f"does not load under {compat}: {e}")
    _render_small(name, compat, width=16)


# PSNR (dB) of our UT 2026 preset against the reference binary's images, 512x512, depth 5,
# float64, raw 8-bit; measured with `python benchmarks/reference_images.py` and pinned here.
# docs/reference-images.md explains each difference.
REFERENCE = {
    "aashish-sheshadri_cone": 99,
    "aashish-sheshadri_cube": 99,
    "aashish-sheshadri_cyl_ambient": 99,
    "aashish-sheshadri_cylinder": 99,
    "aashish-sheshadri_simple": 99,
    "aashish-sheshadri_sphere_reflect": 99,
    "aashish-sheshadri_sphere_refract": 99,
    "cyl_diffuse": 99,
    "scene": 99,
    "sphere_refract_simple": 99,
    "spheres1": 99,
    "trans": 99,
    "aashish-sheshadri_box_cyl_reflect": 70,
    "aashish-sheshadri_box_cyl_transp_shadow": 60,
    "box_cyl_opaque_shadow": 60,
    "chipbuster_sphere_refract2": 60,
    "reflection": 60,
    "aashish-sheshadri_sphere_refract4": 44,
    "sphere_box": 100,
}
FAST = ["aashish-sheshadri_cone", "cyl_diffuse", "scene", "spheres1"]


def psnr_against_reference(name: str) -> float:
    ref = rt.read_image(
        shared_path("scenes/sbt/reference_ut2026", f"{name}.std.png"), encoding="raw"
    )[..., :3]
    with jax.enable_x64(True):
        scene = rt.load_scene(
            SBT / f"{name}.ray", compat="ut2026", width=ref.shape[1], height=ref.shape[0]
        )
        image = np.asarray(rt.render(scene, depth=5))
    ours = np.floor(255 * np.clip(image, 0, 1))
    theirs = np.round(255 * ref)
    mse = np.mean((ours - theirs) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255**2 / mse))


@pytest.mark.parametrize("name", FAST)
def test_reference_images_fast(name):
    assert psnr_against_reference(name) >= REFERENCE[name]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_reference_images(name):
    assert psnr_against_reference(name) >= max(REFERENCE[name], 40)


def _cli_psnr(name: str, tmp_path, *options) -> float:
    """`raytrace-jax render NAME.ray --compat ut2026 -o out.png [options]` as a user runs it,
    against the reference image (raw 8-bit both)."""
    ref_path = shared_path("scenes/sbt/reference_ut2026", f"{name}.std.png")
    ref = rt.read_image(ref_path, encoding="raw")[..., :3]
    out = tmp_path / f"{name}.png"
    script = Path(sys.executable).with_name("raytrace-jax")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "raytrace_jax.cli"]
    args = ["render", str(SBT / f"{name}.ray"), "--compat", "ut2026", "-o", str(out)]
    args += ["--width", str(ref.shape[1]), "--height", str(ref.shape[0]), *options]
    subprocess.run([*command, *args], check=True, capture_output=True, timeout=600)
    ours = np.round(255 * rt.read_image(out, encoding="raw")[..., :3])
    mse = np.mean((ours - np.round(255 * ref)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255**2 / mse))


CLI_FAST = ["aashish-sheshadri_cone", "spheres1"]


def _cli_floor(name: str, precision: str | None) -> float:
    """float64 (the CLI's default for ut2026) keeps the pinned figures; float32 reaches 40 dB on
    every pinned scene (its RAY_EPSILON floor keeps the preset's 1e-8 from causing acne)."""
    return max(REFERENCE[name], 40) if precision is None else 40


@pytest.mark.parametrize("precision", [None, "float32"])
@pytest.mark.parametrize("name", CLI_FAST)
def test_cli_reproduces_reference_images(name, precision, tmp_path):
    options = () if precision is None else ("--precision", precision)
    assert _cli_psnr(name, tmp_path, *options) >= _cli_floor(name, precision)


@pytest.mark.slow
@pytest.mark.parametrize("precision", [None, "float32"])
@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_cli_reproduces_every_reference_image(name, precision, tmp_path):
    options = () if precision is None else ("--precision", precision)
    assert _cli_psnr(name, tmp_path, *options) >= _cli_floor(name, precision)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in STANDARD if n not in TEXTURED] or ["-"])
def test_every_standard_file_renders_under_jit(name):
    """`jax.jit(rt.render)` at default options after an eager render: the same image."""
    scene = rt.load_scene(shared_path("scenes/sbt", name), width=16)
    eager = np.asarray(rt.render(scene))
    jitted = np.asarray(jax.jit(lambda s: rt.render(s))(scene))
    assert np.mean(np.abs(jitted - eager) > 1e-3) <= 0.01  # float32 rounding at a few edges
