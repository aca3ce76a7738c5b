"""`render` under jax.jit at default options: before and after a concrete render of the same
structure, against the eager render, with the compiled program's memory and the image error.

    python benchmarks/transforms.py [--size 512]

Per scene (float32, depth 5): eager default (first call and steady median), `jax.jit(render)`
before any concrete render of the structure (the dense tree, which holds every ray of any scene),
`jax.jit(render)` after one (the remembered capacity), and `eqx.filter_grad` of a whole-image
loss over the whole scene. Memory: XLA's compiled buffers (arguments, outputs, temporaries).
Error: the largest difference from the eager image (0 means the same image).
"""

import argparse
import sys
import warnings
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


def megabytes(fn, *args) -> float:
    return compiled_mb(jax.jit(fn).lower(*args).compile())


def measure(name, scene):
    _sizing.needed_capacity.clear()
    warnings.simplefilter("ignore", rt.DenseTreeWarning)
    render = lambda s: rt.render(s)
    cold_mb = megabytes(render, scene)
    cold = jax.jit(render)
    cold_img, cold_first, cold_s = first_and_median(lambda: cold(scene))
    eager_img, eager_first, eager_s = first_and_median(lambda: rt.render(scene))
    capacity = next(iter(_sizing.needed_capacity.values()))
    render = lambda s: rt.render(s)  # a new function: jit would reuse the trace of the old one
    warm_mb = megabytes(render, scene)
    warm = jax.jit(render)
    warm_img, warm_first, warm_s = first_and_median(lambda: warm(scene))
    grad = eqx.filter_jit(eqx.filter_grad(lambda s: jnp.sum(rt.render(s) ** 2)))
    _, grad_first, grad_s = first_and_median(lambda: grad(scene))
    err = lambda a: float(np.abs(np.asarray(a) - np.asarray(eager_img)).max())
    rows = [
        ("eager, default", eager_first, eager_s, float("nan"), 0.0),
        ("jit before a concrete render (dense)", cold_first, cold_s, cold_mb, err(cold_img)),
        (f"jit after one (capacity {capacity:g})", warm_first, warm_s, warm_mb, err(warm_img)),
        ("filter_jit(filter_grad) of the whole scene", grad_first, grad_s, float("nan"), 0.0),
    ]
    for label, first, steady, mb, e in rows:
        print(
            f"| {name} | {label} | {first:.2f} | {steady:.3f} | {steady / eager_s:.2f} | "
            f"{mb:.0f} | {e:.1e} |"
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
    print("| scene | call | first s | steady s | steady / eager | MB | max diff |")
    print("|---|---|---|---|---|---|---|")
    for name, scene in scenes.items():
        measure(name, scene)
