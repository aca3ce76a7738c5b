"""Command line: `raytrace-jax render SCENE -o OUT` renders a `.ray` or mesh file;
`raytrace-jax demo` renders the showcase scene of `examples/`."""

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

import jax

from ._camera import Camera
from ._lights import PointLight
from ._materials import Material
from ._scene import Scene
from ._tracer import render
from .io import PRESETS, SceneError, load_mesh, load_scene, write_image

MESH_SUFFIXES = {".obj", ".ply", ".stl", ".off", ".gltf", ".glb"}

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _load_example(name: str):
    path = EXAMPLES / f"{name}.py"
    if not path.exists():
        raise SystemExit(f"raytrace-jax: {path} not found (the demo needs the source checkout)")
    spec = importlib.util.spec_from_file_location(f"raytrace_jax_examples.{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _timed_render(scene, repeats: int, **options):
    """Render once to compile (timed), then `repeats` more times; returns image, compile s, runs s."""
    t0 = time.perf_counter()
    image = jax.block_until_ready(render(scene, **options))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        image = jax.block_until_ready(render(scene, **options))
        runs.append(time.perf_counter() - t0)
    return image, first, runs


def demo(args) -> int:
    scene = _load_example("showcase").showcase_scene(args.width, args.height)
    image, first, runs = _timed_render(scene, args.repeats, depth=args.depth, spp=args.spp)
    runs.sort()
    steady = runs[len(runs) // 2] if runs else float("nan")
    path = write_image(args.output, image)
    print(
        f"showcase {args.width}x{args.height} depth {args.depth} spp {args.spp} on "
        f"{jax.devices()[0].platform}: first render (compile + run) {first:.2f} s, "
        f"steady-state median of {len(runs)} {steady:.3f} s -> {path}"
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
    path = Path(args.scene)
    out = Path(args.output)
    if args.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    try:
        if path.suffix.lower() in MESH_SUFFIXES:
            scene = mesh_scene(path, args.width, args.height or args.width)
        else:
            scene = load_scene(path, compat=args.compat, width=args.width, height=args.height)
    except (SceneError, OSError) as e:
        print(f"raytrace-jax: {e}", file=sys.stderr)
        return 2
    raw = args.compat == "ut2026" if args.encoding is None else args.encoding == "raw"
    image, first, (steady,) = _timed_render(scene, 1, depth=args.depth, spp=args.spp)
    write_image(out, image, encoding="raw" if raw else "srgb")
    print(
        f"{path.name} {scene.camera.width}x{scene.camera.height} depth {args.depth} spp "
        f"{args.spp} {args.precision}: compile + render {first:.2f} s, render {steady:.3f} s "
        f"-> {out}"
    )
    return 0


# XLA:CPU's newer fusion emitters compile this tracer's kernels into code that ran 1.4x (showcase)
# to 9x (a scene with every primitive kind) slower than the classic emitters; measured with
# `python benchmarks/xla_cpu_flags.py`. Read when the CPU backend starts, so set before any work.
CPU_FLAGS = "--xla_cpu_use_fusion_emitters=false"


def use_recommended_cpu_flags() -> None:
    """Add CPU_FLAGS to XLA_FLAGS unless the user chose a value for that flag."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {CPU_FLAGS}".strip()


def main(argv: list[str] | None = None) -> int:
    use_recommended_cpu_flags()
    parser = argparse.ArgumentParser(prog="raytrace-jax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="render the showcase scene")
    p.add_argument("-o", "--output", default="showcase.png")
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--height", type=int, default=512)
    p.add_argument("--depth", type=int, default=5)
    p.add_argument("--spp", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3, help="steady-state renders to time")
    p.set_defaults(run=demo)
    r = sub.add_parser("render", help="render a .ray scene or a mesh file")
    r.add_argument("scene")
    r.add_argument("-o", "--output", required=True, help="output image (.png, .exr, .jpg, ...)")
    r.add_argument("--width", type=int, default=512)
    r.add_argument("--height", type=int, default=None, help="default: width / aspectratio")
    r.add_argument("--depth", type=int, default=5)
    r.add_argument("--spp", type=int, default=1)
    r.add_argument("--compat", choices=sorted(PRESETS), default="default")
    r.add_argument("--precision", choices=("float32", "float64"), default="float32")
    r.add_argument(
        "--encoding",
        choices=("srgb", "raw"),
        default=None,
        help="8-bit encoding (default: raw for --compat ut2026, else srgb)",
    )
    r.set_defaults(run=render_command)
    args = parser.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
