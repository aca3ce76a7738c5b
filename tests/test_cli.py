"""The command line as a user runs it: one-line errors with exit code 2 before any rendering,
`--version`, defaults in `--help`, one render unless timing is asked for, `demo` from the package."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import raytrace_jax as rt
from raytrace_jax import _stored, cli
from raytrace_jax._programs import render_program

ROOT = Path(__file__).resolve().parent.parent
SLAB = ROOT / "examples" / "scenes" / "glass_slab.ray"


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    "options, message",
    [
        (["--depth", "-1"], "--depth must be >= 0"),
        (["--spp", "0"], "--spp must be a perfect square"),
        (["--spp", "2"], "--spp must be a perfect square"),
        (["--width", "0"], "--width must be >= 1"),
        (["--height", "-3"], "--height must be >= 1"),
        (["--time", "-1"], "--time must be >= 0"),
    ],
)
def test_bad_options_are_one_line_errors(capsys, tmp_path, monkeypatch, options, message):
    rendered = []
    monkeypatch.setattr(cli, "render", lambda *a, **k: rendered.append(1))
    code, out, err = run(capsys, "render", SLAB, "-o", tmp_path / "a.png", *options)
    assert code == 2 and not rendered
    assert err.startswith("raytrace-jax: error: ") and message in err
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    "output, message",
    [("missing/a.png", "does not exist"), ("a.xyz", "no OpenImageIO writer"), (".", "directory")],
)
def test_bad_outputs_are_refused_before_rendering(capsys, tmp_path, monkeypatch, output, message):
    rendered = []
    monkeypatch.setattr(cli, "render", lambda *a, **k: rendered.append(1))
    code, _, err = run(capsys, "render", SLAB, "-o", tmp_path / output)
    assert code == 2 and not rendered and message in err and err.count("\n") == 1
    assert ".tmp" not in err and sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_cache_folder_that_cannot_be_written_is_a_one_line_error(capsys, tmp_path, monkeypatch):
    rendered = []
    monkeypatch.setattr(cli, "render", lambda *a, **k: rendered.append(1))
    taken = tmp_path / "a file"
    taken.write_text("mine")
    tests_cache = jax.config.jax_compilation_cache_dir  # conftest's: a cache JAX was given
    jax.config.update("jax_compilation_cache_dir", None)
    try:
        for folder in (taken, taken / "below"):
            code, _, err = run(capsys, "render", SLAB, "-o", tmp_path / "a.png", "--cache", folder)
            assert code == 2 and not rendered and err.count("\n") == 1
            assert err.startswith(f"raytrace-jax: error: --cache {folder}: cannot keep")
        assert taken.read_text() == "mine" and not jax.config.jax_compilation_cache_dir
    finally:
        jax.config.update("jax_compilation_cache_dir", tests_cache)


def test_missing_and_malformed_scene_files(capsys, tmp_path):
    code, _, err = run(capsys, "render", tmp_path / "none.ray", "-o", tmp_path / "a.png")
    assert code == 2 and "no such scene file" in err
    bad = tmp_path / "bad.ray"
    bad.write_text("SBT-raytracer 1.0\nsphere { material = { diffuse = (1, 2); } }\n")
    code, _, err = run(capsys, "render", bad, "-o", tmp_path / "a.png")
    assert code == 2 and f"{bad}:2:" in err and err.count("\n") == 1


@pytest.mark.slow  # >= 30 s on 2 cores: the default run stays short
def test_render_writes_one_image_with_one_render(capsys, tmp_path, monkeypatch):
    calls = []
    real = cli.render
    monkeypatch.setattr(cli, "render", lambda *a, **k: calls.append(1) or real(*a, **k))
    out = tmp_path / "slab.exr"
    code, text, _ = run(capsys, "render", SLAB, "-o", out, "--width", 24, "--depth", 2)
    assert code == 0 and len(calls) == 1 and str(out) in text
    image = rt.read_image(out)
    expected = rt.render(rt.load_scene(SLAB, width=24), depth=2)
    np.testing.assert_allclose(image, expected, rtol=0, atol=1e-6)
    # a new structure: only its first render compiles, so `--time 1` times a steady render
    programs = render_program._cache_size()
    code, text, _ = run(capsys, "render", SLAB, "-o", out, "--width", 8, "--time", 2)
    assert code == 0 and len(calls) == 4 and "median of 2" in text
    assert render_program._cache_size() == programs + 1


def test_version_and_help_show_defaults(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0 and rt.__version__ in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["render", "--help"])
    text = capsys.readouterr().out
    assert "(default: 5)" in text and "(default: float64 for --compat ut2026" in text


def test_the_command_exits_with_the_status_of_main_and_its_output_written(tmp_path):
    """`python -m raytrace_jax.cli` (as the console script) ends without Python's teardown:
    its piped (block-buffered) output still arrives, and its status is main's."""
    command = [sys.executable, "-m", "raytrace_jax.cli", "render"]
    out = tmp_path / "out.png"
    run = lambda *a: subprocess.run([*command, *a], capture_output=True, text=True, cwd=tmp_path)
    done = run("missing.ray", "-o", str(out))
    assert done.returncode == 2
    assert done.stderr == "raytrace-jax: error: missing.ray: no such scene file\n"
    done = run(str(SLAB), "-o", str(out), "--width", "8", "--depth", "1", "--cache", "off")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("glass_slab.ray 8x8 depth 1") and done.stdout.endswith(f"{out}\n")
    assert rt.read_image(out).shape == (8, 8, 3)


def test_demo_runs_from_a_fresh_wheel(tmp_path):
    """Build the wheel, install it alone (no source tree on the path) and run `demo` from it."""
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    built = subprocess.run([*pip, "wheel", "--no-deps", str(ROOT), "-w", tmp_path / "dist"])
    if built.returncode != 0:
        pytest.skip("cannot build the wheel here (no build backend available)")
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    site = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--target", site, wheel], check=True)
    code = (
        "import raytrace_jax, sys; from raytrace_jax.cli import main; "
        "assert raytrace_jax.__file__.startswith(sys.argv[1]), raytrace_jax.__file__; "
        "sys.exit(main(['demo', '-o', 'demo.png', '--width', '16', '--height', '12', '--depth', '1']))"
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    result = subprocess.run(
        [sys.executable, "-c", code, str(site)], cwd=work, env=env, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    assert rt.read_image(work / "demo.png").shape == (12, 16, 3)


def test_main_keeps_programs_for_its_own_command_only(tmp_path):
    """In a caller's process, `main` keeps its render's program in the cache folder and stops
    keeping them when it returns: the caller's later renders are traced as usual, and JAX's
    compilation cache is as the caller had it (unset, or the caller's own folder)."""
    cache = tmp_path / "cache"
    argv = ["render", str(SLAB), "-o", str(tmp_path / "o.png"), "--width", "8", "--depth", "1"]
    tests_cache = jax.config.jax_compilation_cache_dir  # conftest's: a cache JAX was given
    try:
        for callers in (None, str(tmp_path / "callers")):
            jax.config.update("jax_compilation_cache_dir", callers)
            assert cli.main([*argv, "--cache", str(cache)]) == 0
            assert len(list((cache / "programs").iterdir())) == 1 and not _stored._kept
            assert jax.config.jax_compilation_cache_dir == callers
    finally:
        jax.config.update("jax_compilation_cache_dir", tests_cache)


def test_a_later_command_reads_the_compiled_program_from_the_cache(tmp_path):
    """Each command is a new process; the second of one scene structure calls the render
    program kept in the cache folder instead of tracing and compiling it (JAX logs each trace,
    cache hit and miss with JAX_LOG_COMPILES and JAX_EXPLAIN_CACHE_MISSES; every compile is
    cached here, as a fast machine may compile in under the default second) and renders the
    same image. `--cache off` reads and writes none."""
    logs = {"JAX_LOG_COMPILES": "1", "JAX_EXPLAIN_CACHE_MISSES": "1"}
    env = {**os.environ, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", **logs}
    miss = "PERSISTENT COMPILATION CACHE MISS for 'jit_call_exported'"  # the kept program
    traced = "Finished tracing render_counted"
    size = ["--width", "24", "--depth", "1"]
    command = [sys.executable, "-m", "raytrace_jax.cli", "render", SLAB, *size]

    def render(output, cache):
        out = tmp_path / output
        done = subprocess.run(
            [*command, "-o", out, "--cache", cache],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
        )
        assert done.returncode == 0, done.stderr
        return rt.read_image(out), done.stderr

    cache = tmp_path / "cache"
    first, log = render("first.png", cache)
    assert miss in log and traced in log
    entries = set(os.listdir(cache))
    assert any(name.startswith("jit_call_exported") for name in entries)
    assert len(os.listdir(cache / "programs")) == 1
    second, log = render("second.png", cache)
    assert "cache hit for 'jit_call_exported'" in log
    assert miss not in log and traced not in log
    np.testing.assert_array_equal(first, second)
    _, log = render("third.png", "off")
    assert "cache hit" not in log and set(os.listdir(cache)) == entries
    assert not (tmp_path / "off").exists()


def test_fit_writes_its_images_beside_its_output_and_replaces_nothing(capsys, tmp_path):
    folder = tmp_path / "sub"
    folder.mkdir()
    args = cli.parser().parse_args(
        ["fit", "s.ray", "t.exr", "--param", "a.index", "-o", str(folder / "res.json")]
    )
    assert cli.fit_outputs(args) == (
        folder / "res.json",
        folder / "res.png",
        folder / "res-compare.png",
    )
    (folder / "res.png").write_text("mine")
    target = tmp_path / "t.exr"
    rt.write_image(target, np.zeros((4, 4, 3), np.float32))
    argv = ["fit", SLAB, target, "--param", "objects[0].material.index", "-o", folder / "res.json"]
    code, _, err = run(capsys, *argv)
    assert (
        code == 2
        and err
        == f"raytrace-jax: error: {folder / 'res.png'}: exists (pass --force to replace it)\n"
    )
    assert (folder / "res.png").read_text() == "mine" and not (folder / "res.json").exists()
    args = cli.parser().parse_args([str(a) for a in argv] + ["--force"])
    assert cli.fit_outputs(args)[1] == folder / "res.png"  # --force lets it be replaced


@pytest.mark.skipif(
    not os.path.isdir("/proc"), reason="needs /proc, a folder no file can be made in"
)
def test_an_output_folder_that_refuses_new_files_is_found_before_rendering(capsys, monkeypatch):
    rendered = []
    monkeypatch.setattr(cli, "render", lambda *a, **k: rendered.append(1))
    code, _, err = run(capsys, "render", SLAB, "-o", "/proc/out.png")
    assert code == 2 and not rendered and err.count("\n") == 1
    assert err.startswith("raytrace-jax: error: /proc/out.png: cannot write in the folder /proc")


def test_an_image_beyond_what_the_buffers_index_is_a_one_line_error(capsys, tmp_path, monkeypatch):
    rendered = []
    monkeypatch.setattr(cli, "render", lambda *a, **k: rendered.append(1))
    code, _, err = run(capsys, "render", SLAB, "-o", tmp_path / "a.png", "--width", 99999)
    assert code == 2 and not rendered and err.count("\n") == 1 and "Traceback" not in err
    assert "rays, more than the 268,435,456 that the ray buffers index" in err
