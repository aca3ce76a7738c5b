"""Command line: `raytrace-jax render SCENE -o OUT` renders a `.ray` or mesh file;
`raytrace-jax demo` renders the showcase scene shipped in the package.

Every option and the output path are checked before anything is loaded or rendered; a bad one is
reported in one line with exit code 2.
"""

import argparse
import math
import sys
import time
from pathlib import Path

import jax

from . import __version__
from ._camera import Camera
from ._lights import PointLight
from ._materials import Material
from ._scene import Scene
from ._showcase import showcase_scene
from ._tracer import render
from .io import PRESETS, SceneError, load_mesh, load_scene, write_image
from .io._image import check_output_path

MESH_SUFFIXES = {".obj", ".ply", ".stl", ".off", ".gltf", ".glb"}


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each default, except where the help text explains it already."""

    def _get_help_string(self, action):
        if action.default is None or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class UsageError(Exception):
    """A bad option or path: reported in one line, exit code 2."""


def _timed_render(scene, repeats: int, **options):
    """Render once (timed: compile + run), then `repeats` more times; image, first s, runs s."""
    t0 = time.perf_counter()
    image = jax.block_until_ready(render(scene, **options))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        image = jax.block_until_ready(render(scene, **options))
        runs.append(time.perf_counter() - t0)
    return image, first, runs


def _timing(first: float, runs: list[float]) -> str:
    text = f"compile + render {first:.2f} s"
    if runs:
        text += f", median of {len(runs)} more {sorted(runs)[len(runs) // 2]:.3f} s"
    return text


def _check_common(args) -> None:
    """Options shared by every command, checked on the host before any work."""
    for name in ("width", "height"):
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise UsageError(f"--{name} must be >= 1, got {value}")
    if args.depth < 0:
        raise UsageError(f"--depth must be >= 0, got {args.depth}")
    if args.spp < 1 or math.isqrt(args.spp) ** 2 != args.spp:
        raise UsageError(f"--spp must be a perfect square >= 1 (1, 4, 9, ...), got {args.spp}")
    if args.time < 0:
        raise UsageError(f"--time must be >= 0, got {args.time}")
    try:
        check_output_path(args.output)
    except ValueError as e:
        raise UsageError(str(e)) from None


def demo(args) -> int:
    _check_common(args)
    scene = showcase_scene(args.width, args.height)
    image, first, runs = _timed_render(scene, args.time, depth=args.depth, spp=args.spp)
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
    _check_common(args)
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
    image, first, runs = _timed_render(scene, args.time, depth=args.depth, spp=args.spp)
    write_image(args.output, image, encoding="raw" if raw else "srgb")
    print(
        f"{path.name} {scene.camera.width}x{scene.camera.height} depth {args.depth} spp "
        f"{args.spp} {precision}: {_timing(first, runs)} -> {args.output}"
    )
    return 0


def _common_options(p: argparse.ArgumentParser, output: str | None) -> None:
    if output is None:
        p.add_argument("-o", "--output", required=True, help="output image (.png, .exr, .tif, ...)")
    else:
        p.add_argument("-o", "--output", default=output, help="output image")
    p.add_argument("--depth", type=int, default=5, help="reflection/refraction levels")
    p.add_argument("--spp", type=int, default=1, help="samples per pixel (a perfect square)")
    p.add_argument("--time", type=int, default=0, metavar="N", help="render N more times, timed")


def parser() -> argparse.ArgumentParser:
    fmt = _Help
    top = argparse.ArgumentParser(prog="raytrace-jax", description=__doc__, formatter_class=fmt)
    top.add_argument("--version", action="version", version=f"raytrace-jax {__version__}")
    sub = top.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="render the showcase scene", formatter_class=fmt)
    _common_options(p, "showcase.png")
    p.add_argument("--width", type=int, default=512, help="image width in pixels")
    p.add_argument("--height", type=int, default=512, help="image height in pixels")
    p.set_defaults(run=demo)
    r = sub.add_parser("render", help="render a .ray scene or a mesh file", formatter_class=fmt)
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
    return top


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.run(args)
    except (UsageError, SceneError, OSError) as e:
        print(f"raytrace-jax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
