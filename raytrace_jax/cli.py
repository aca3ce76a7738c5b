"""Command line: `raytrace-jax render SCENE -o OUT` renders a `.ray` or mesh file;
`raytrace-jax demo` renders the showcase scene shipped in the package; `raytrace-jax fit SCENE
TARGET --param NAME.FIELD` fits parameters of a `.ray` scene to a target image.

Every option and the output path are checked before anything is loaded or rendered; a bad one is
reported in one line with exit code 2.

Each command is a new process, which would trace and compile its XLA program anew: the command
line keeps programs on disk (`--cache`): the traced program as a `jax.export` artefact
(`_stored.py`) and its compiled code in JAX's persistent compilation cache, so a later command
of the same scene structure and options skips both.
"""

import argparse
import json
import logging
import os
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
from jax.experimental.compilation_cache import compilation_cache

from . import __version__
from ._buffer import check_ray_count
from ._camera import Camera
from ._colour import colour_science
from ._fit import GRADIENTS, SOLVERS, fit
from ._image_files import FLOAT_FORMATS, check_output_path
from ._lights import PointLight
from ._materials import Material
from ._options import RenderOptions
from ._scene import Scene
from ._showcase import showcase_scene
from ._stored import keep_programs
from ._tracer import render
from ._validate import is_count
from .io import PRESETS, SceneError, load_mesh, load_scene, read_image, write_image

MESH_SUFFIXES = {".obj", ".ply", ".stl", ".off", ".gltf", ".glb"}
CACHE_ENV = "RAYTRACE_JAX_CACHE"  # the compile cache's folder, or "off"


def default_cache() -> str:
    """$RAYTRACE_JAX_CACHE, else raytrace_jax/xla in the user's cache folder ($XDG_CACHE_HOME,
    else ~/.cache)."""
    if CACHE_ENV in os.environ:
        return os.environ[CACHE_ENV]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "raytrace_jax", "xla")


def use_compile_cache(given: str | None) -> bool:
    """Keep compiled programs in the folder `given` by --cache, else in `default_cache()` ("off"
    or empty: none): the traced programs as `jax.export` artefacts in its `programs` folder, and
    the XLA programs that take over a second to compile in JAX's persistent cache there, unless
    the user gave JAX a cache of their own (JAX_COMPILATION_CACHE_DIR,
    `jax_compilation_cache_dir`). A given folder that cannot be made or written is a UsageError;
    the default one is then skipped. Returns whether it set JAX's cache (`forget_compile_cache`
    unsets it)."""
    folder = default_cache() if given is None else given
    if folder in ("off", ""):
        return False
    try:
        os.makedirs(folder, exist_ok=True)
        writable = os.access(folder, os.W_OK)
    except OSError as e:
        writable, why = False, e.strerror
    else:
        why = "not writable"
    if not writable:
        if given is None:
            return False
        raise UsageError(f"--cache {folder}: cannot keep compiled programs there ({why})")
    keep_programs(os.path.join(folder, "programs"))
    if jax.config.jax_compilation_cache_dir:
        return False
    jax.config.update("jax_compilation_cache_dir", folder)
    return True


def forget_compile_cache() -> None:
    """Unset the cache `use_compile_cache` set: a caller's later compiles in this process are
    kept where its own settings say (JAX reads the folder again when one is set)."""
    jax.config.update("jax_compilation_cache_dir", None)
    compilation_cache.reset_cache()


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each default, except where the help text explains it already."""

    def _get_help_string(self, action):
        if action.default is None or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class UsageError(Exception):
    """A bad option or path: reported in one line, exit code 2."""


def _timed_render(scene, repeats: int, options: RenderOptions):
    """Render once (timed: compile + run), then `repeats` more times; the image, the first
    call's seconds and those of each repeat (the first call's program: a buffer that overflowed
    was grown inside it). An image larger than the ray buffers index is a UsageError before
    anything is traced."""
    cam = scene.camera
    spp = options.spp
    try:
        check_ray_count(
            cam.width * cam.height * spp,
            f"--width {cam.width} x --height {cam.height} x --spp {spp}",
        )
    except ValueError as e:
        raise UsageError(str(e)) from None
    t0 = time.perf_counter()
    image = jax.block_until_ready(render(scene, options))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        image = jax.block_until_ready(render(scene, options))
        runs.append(time.perf_counter() - t0)
    return image, first, runs


def _timing(first: float, runs: list[float]) -> str:
    text = f"compile + render {first:.2f} s"
    if runs:
        text += f", median of {len(runs)} more {sorted(runs)[len(runs) // 2]:.3f} s"
    return text


def _check_common(args, images: tuple = ()) -> RenderOptions:
    """Options shared by every command and the image outputs (default: `--output`), checked on
    the host before any work (each error names its flag); the renders' options."""
    for name in ("width", "height"):
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise UsageError(f"--{name} must be >= 1, got {value}")
    if args.depth < 0:
        raise UsageError(f"--depth must be >= 0, got {args.depth}")
    if not is_count(args.spp, square=True):
        raise UsageError(f"--spp must be a perfect square >= 1 (1, 4, 9, ...), got {args.spp}")
    if getattr(args, "time", 0) < 0:
        raise UsageError(f"--time must be >= 0, got {args.time}")
    for path in images or (args.output,):
        try:
            check_output_path(path)
        except ValueError as e:
            raise UsageError(str(e)) from None
    return RenderOptions(depth=args.depth, spp=args.spp)


def _import_colour_meanwhile(output: str, raw: bool = False) -> None:
    """Where `output` is an 8-bit sRGB file, import colour-science (which encodes it) on a
    thread of its own: its import, about half a second of Python, overlaps the render's
    compile and run."""
    if not raw and Path(output).suffix.lower() not in FLOAT_FORMATS:
        threading.Thread(target=colour_science, daemon=True).start()


def demo(args) -> int:
    options = _check_common(args)
    _import_colour_meanwhile(args.output)
    scene = showcase_scene(args.width, args.height)
    image, first, runs = _timed_render(scene, args.time, options)
    path = write_image(args.output, image)
    print(
        f"showcase {args.width}x{args.height} depth {args.depth} spp {args.spp} on "
        f"{jax.devices()[0].platform}: {_timing(first, runs)} -> {path}"
    )
    return 0


def mesh_scene(path: Path, width: int, height: int) -> Scene:
    """A mesh file alone: a grey material, a camera framing its bounding sphere, a headlight."""
    mesh = load_mesh(path, material=Material(diffuse=0.7, ambient=0.2, specular=0.3, shininess=40))
    v = mesh.vertices
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre, radius = (lo + hi) / 2, float(jax.numpy.linalg.norm(hi - lo)) / 2 or 1.0
    eye = centre + jax.numpy.array([0.0, 0.3, 1.0]) * (radius / 0.45)
    camera = Camera(eye, look_at=centre, fov=45, width=width, height=height)
    light = PointLight(eye, 1.0, constant=1.0, quadratic=0.0)
    return Scene(camera, (mesh,), (light,), ambient=0.1)


def render_command(args) -> int:
    options = _check_common(args)
    path = Path(args.scene)
    if not path.is_file():
        raise UsageError(f"{path}: no such scene file")
    precision = args.precision or ("float64" if args.compat == "ut2026" else "float32")
    if precision == "float64":
        jax.config.update("jax_enable_x64", True)
    if path.suffix.lower() in MESH_SUFFIXES:
        scene = mesh_scene(path, args.width, args.height or args.width)
    else:
        scene = load_scene(path, compat=args.compat, width=args.width, height=args.height)
    raw = args.compat == "ut2026" if args.encoding is None else args.encoding == "raw"
    _import_colour_meanwhile(args.output, raw)
    image, first, runs = _timed_render(scene, args.time, options)
    write_image(args.output, image, encoding="raw" if raw else "srgb")
    print(
        f"{path.name} {scene.camera.width}x{scene.camera.height} depth {args.depth} spp "
        f"{args.spp} {precision}: {_timing(first, runs)} -> {args.output}"
    )
    return 0


def fit_outputs(args) -> tuple[Path, Path, Path]:
    """The fit's files: the values (`--output`), the fitted render and the comparison image
    (`--render`, `--compare`; by default beside the values: OUT.png, OUT-compare.png). Each
    is refused if it exists, unless `--force`."""
    values = Path(args.output)
    image = Path(args.render) if args.render else values.with_suffix(".png")
    compare = Path(args.compare) if args.compare else values.with_name(f"{values.stem}-compare.png")
    if len({p.resolve() for p in (values, image, compare)}) < 3:
        raise UsageError(f"-o {values}, --render {image} and --compare {compare} must differ")
    for path in (values, image, compare):
        if path.exists() and not args.force:
            raise UsageError(f"{path}: exists (pass --force to replace it)")
    return values, image, compare


def fit_command(args) -> int:
    """Fit `--param`s of a `.ray` scene to a target image; write the values (JSON), the fitted
    render and target | fit | difference side by side."""
    out, render_path, compare_path = fit_outputs(args)
    options = _check_common(args, images=(render_path, compare_path))
    if args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
    if not out.resolve().parent.is_dir():
        raise UsageError(f"{out}: the folder {out.parent} does not exist")
    scene_path, target_path = Path(args.scene), Path(args.target)
    for path, what in ((scene_path, "scene"), (target_path, "target image")):
        if not path.is_file():
            raise UsageError(f"{path}: no such {what} file")
    if args.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    target = read_image(target_path)
    if target.ndim != 3 or target.shape[2] not in (3, 4):
        raise UsageError(f"{target_path}: expected an RGB image, got {target.shape[2:]} channels")
    target = target[..., :3]
    height, width = target.shape[:2]
    scene = load_scene(scene_path, compat=args.compat, width=width, height=height)
    try:
        result = fit(
            scene,
            target,
            args.param,
            solver=args.solver,
            space=args.space,
            gradients=args.gradients,
            max_steps=args.max_steps,
            progress=not args.quiet,
            options=options,
        )
    except ValueError as e:
        raise UsageError(str(e)) from None
    image = np.asarray(render(result.scene, options))
    difference = np.abs(image - target)
    write_image(render_path, image)
    write_image(compare_path, np.concatenate([target, image, difference], axis=1))
    values = {k: v.tolist() for k, v in result.values.items()}
    record = dict(
        values=values,
        loss=result.losses[-1] if result.losses else None,
        steps=result.steps,
        seconds=result.seconds,
        converged=result.converged,
        message=result.message,
    )
    out.write_text(json.dumps(record, indent=2) + "\n")
    rmse = float(np.sqrt(np.mean(difference**2)))
    print(
        f"{scene_path.name} {width}x{height}: {result.message}; RMSE {rmse:.3g} -> "
        f"{out}, {render_path}, {compare_path}"
    )
    return 0 if result.converged else 1


def _common_options(p: argparse.ArgumentParser, output: str | None) -> None:
    if output is None:
        p.add_argument("-o", "--output", required=True, help="output image (.png, .exr, .tif, ...)")
    else:
        p.add_argument("-o", "--output", default=output, help="output image")
    p.add_argument("--depth", type=int, default=5, help="reflection/refraction levels")
    p.add_argument("--spp", type=int, default=1, help="samples per pixel (a perfect square)")
    p.add_argument("--time", type=int, default=0, metavar="N", help="render N more times, timed")
    _cache_option(p)


def _cache_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--cache",
        default=None,
        metavar="DIR",
        help="compiled programs kept here for later commands, or 'off' (default: "
        f"${CACHE_ENV}, else ~/.cache/raytrace_jax/xla)",
    )


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="raytrace-jax", description=__doc__, formatter_class=_Help)
    top.add_argument("--version", action="version", version=f"raytrace-jax {__version__}")
    sub = top.add_subparsers(dest="command", required=True)
    for add in (_demo_parser, _render_parser, _fit_parser):
        add(sub)
    return top


def _demo_parser(sub) -> None:
    p = sub.add_parser("demo", help="render the showcase scene", formatter_class=_Help)
    _common_options(p, "showcase.png")
    p.add_argument("--width", type=int, default=512, help="image width in pixels")
    p.add_argument("--height", type=int, default=512, help="image height in pixels")
    p.set_defaults(run=demo)


def _render_parser(sub) -> None:
    r = sub.add_parser("render", help="render a .ray scene or a mesh file", formatter_class=_Help)
    r.add_argument("scene", help="a .ray file, or a mesh file (.obj, .ply, .stl, .off, .gltf)")
    _common_options(r, None)
    r.add_argument("--width", type=int, default=512, help="image width in pixels")
    r.add_argument(
        "--height", type=int, default=None, help="image height (default: width / aspectratio)"
    )
    r.add_argument("--compat", choices=sorted(PRESETS), default="default", help="conventions")
    r.add_argument(
        "--precision",
        choices=("float32", "float64"),
        default=None,
        help="(default: float64 for --compat ut2026, as its reference images, else float32)",
    )
    r.add_argument(
        "--encoding",
        choices=("srgb", "raw"),
        default=None,
        help="8-bit encoding (default: raw for --compat ut2026, else srgb)",
    )
    r.set_defaults(run=render_command)


def _fit_parser(sub) -> None:
    f = sub.add_parser(
        "fit",
        help="fit scene parameters to a target image",
        description="Fit --param values of a .ray scene to a target image; exit code 0 when "
        "the fit converged, 1 when it did not (the message says why), 2 for a bad option.",
        formatter_class=_Help,
    )
    f.add_argument("scene", help="a .ray file (its size is the target's)")
    f.add_argument("target", help="the target image (.exr linear; 8-bit sRGB decoded)")
    f.add_argument(
        "--param",
        action="append",
        required=True,
        metavar="NAME.FIELD",
        help="a fitted value, repeatable: 'glass.index' (a .ray `name`), 'camera.fov', "
        "'lights[0].color', 'objects[2].translation', 'objects[0].material.index'",
    )
    f.add_argument("-o", "--output", default="fitted.json", help="the fitted values (JSON)")
    f.add_argument("--depth", type=int, default=5, help="reflection/refraction levels")
    f.add_argument("--spp", type=int, default=1, help="samples per pixel (a perfect square)")
    f.add_argument(
        "--render", default=None, help="the fitted scene's render (default: OUTPUT's name, .png)"
    )
    f.add_argument(
        "--compare",
        default=None,
        help="target | fit | difference (default: OUTPUT's name with -compare.png)",
    )
    f.add_argument("--force", action="store_true", help="replace output files that exist")
    f.add_argument(
        "--solver", choices=sorted(SOLVERS), default="levenberg-marquardt", help="optimistix solver"
    )
    f.add_argument("--space", choices=("linear", "srgb"), default="linear", help="loss space")
    f.add_argument(
        "--gradients",
        choices=GRADIENTS,
        default="auto",
        help="plain AD, central differences, the edge term (docs/edges.md), or auto: differences "
        "for values that move edges, AD for the others",
    )
    f.add_argument("--max-steps", type=int, default=256, help="solver steps at most")
    f.add_argument("--compat", choices=sorted(PRESETS), default="default", help="conventions")
    f.add_argument(
        "--precision", choices=("float32", "float64"), default="float32", help="float precision"
    )
    f.add_argument("--quiet", action="store_true", help="no progress line per step")
    _cache_option(f)
    f.set_defaults(run=fit_command)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    cached = False
    try:
        cached = use_compile_cache(args.cache)
        return args.run(args)
    except (UsageError, SceneError, OSError) as e:
        print(f"raytrace-jax: error: {e}", file=sys.stderr)
        return 2
    finally:  # a caller's later renders in this process are its own: none are kept
        keep_programs(None)
        if cached:
            forget_compile_cache()


def run() -> None:
    """The `raytrace-jax` command: `main`, then, with its files written and its output
    flushed, an exit that skips Python's teardown of the loaded modules (JAX's and XLA's
    destructors)."""
    code = main()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    run()
