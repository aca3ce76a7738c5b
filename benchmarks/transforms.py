"""`render` under jax.jit at default options: before and after a concrete render of the same
structure, against the eager render, with the compiled program's memory and the image error.

    python benchmarks/transforms.py [--size 512]

Per scene (float32, depth 5), in one process: `jax.jit(render)` of the whole scene before any
eager render of its structure (first call and steady median), the eager default (first call,
second call and steady median), `jax.jit(render)` with only the camera traced (the eager
program's features: materials concrete), and `eqx.filter_grad` of a whole-image loss over
the whole scene. Memory: XLA's compiled buffers (arguments, outputs, temporaries) of the jitted
program. A jitted call's first time includes its compile. Error: the largest difference from the
eager image (0 means the same image).
"""

import argparse
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _timing import compiled_mb, first_and_median  # noqa: E402

import raytrace_jax as rt  # noqa: E402
from raytrace_jax import _sizing  # noqa: E402
from raytrace_jax._tracer import remembered_capacity  # noqa: E402


def megabytes(fn, *args) -> float:
    return compiled_mb(jax.jit(fn).lower(*args).compile())


def measure(name, scene):
    _sizing.needed_capacity.clear()
    render = lambda s: rt.render(s)
    t0 = time.perf_counter()
    cold_mb = megabytes(render, scene)  # the compile: the jitted call below reuses it
    compile_s = time.perf_counter() - t0
    cold = jax.jit(render)
    cold_img, cold_first, cold_s = first_and_median(lambda: cold(scene))
    cold_first += compile_s
    t0 = time.perf_counter()
    eager_img = jax.block_until_ready(rt.render(scene))
    eager_first = time.perf_counter() - t0
    _, eager_second, eager_s = first_and_median(lambda: rt.render(scene))
    place = lambda c: rt.render(eqx.tree_at(lambda s: s.camera, scene, c))
    t0 = time.perf_counter()
    camera_mb = megabytes(place, scene.camera)
    compile_s = time.perf_counter() - t0
    camera = jax.jit(place)
    camera_img, camera_first, camera_s = first_and_median(lambda: camera(scene.camera))
    camera_first += compile_s
    grad = eqx.filter_jit(eqx.filter_grad(lambda s: jnp.sum(rt.render(s) ** 2)))
    _, grad_first, grad_s = first_and_median(lambda: grad(scene))
    err = lambda a: float(np.abs(np.asarray(a) - np.asarray(eager_img)).max())
    capacity = remembered_capacity(scene)
    rows = [
        (f"eager (capacity {capacity:g}): first / second call", eager_first, eager_second,
         eager_s, float("nan"), 0.0),
        ("jit, whole scene traced, before any eager render", cold_first, float("nan"), cold_s,
         cold_mb, err(cold_img)),
        ("jit, camera traced", camera_first, float("nan"), camera_s, camera_mb, err(camera_img)),
        ("filter_jit(filter_grad), whole scene", grad_first, float("nan"), grad_s,
         float("nan"), 0.0),
    ]  # fmt: skip
    for label, first, second, steady, mb, e in rows:
        print(
            f"| {name} | {label} | {first:.2f} | {second:.3f} | {steady:.3f} | "
            f"{steady / eager_s:.2f} | {mb:.0f} | {e:.1e} |"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=512)
    size = parser.parse_args().size
    scenes = {
        "showcase": rt.showcase_scene(size, size),
        "glass_slab": rt.load_scene(ROOT / "examples/scenes/glass_slab.ray", width=size),
        "mesh_and_quadrics": rt.load_scene(
            ROOT / "examples/scenes/mesh_and_quadrics.ray", width=size // 2
        ),
    }
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, {size}x{size} (mesh scene: half)")
    print("| scene | call | first s | second s | steady s | steady / eager | MB | max diff |")
    print("|---|---|---|---|---|---|---|---|")
    for name, scene in scenes.items():
        measure(name, scene)
