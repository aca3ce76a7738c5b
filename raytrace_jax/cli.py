"""Command line: `raytrace-jax demo` renders the showcase scene of `examples/`."""

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import jax

from ._tracer import render
from .io import write_image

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


def main(argv: list[str] | None = None) -> int:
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
    args = parser.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
