"""Absolute times on an accelerator: one short script (a few minutes) for a machine with a GPU.

    python benchmarks/gpu.py [--size 1024] [--depth 5]

On the first device JAX finds (pip install 'jax[cuda12]' on the GPU machine): the showcase's first
render (compile + run) and steady-state render, float32 and float64 (error of float32 against it),
the gradient of an image loss with respect to every parameter, and a batch of 16 material variants
(`render_batch`), each the median of 5 runs. Prints one markdown table naming the device.
"""

import argparse
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from showcase import showcase_scene  # noqa: E402

import raytrace_jax as rt  # noqa: E402


def timed(fn, repeats=5):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    return out, first, float(np.median(runs))


def main(size: int, depth: int):
    device = jax.devices()[0]
    rows = []
    scene = showcase_scene(size, size)
    image, first, steady = timed(lambda: rt.render(scene, depth=depth))
    with jax.enable_x64(True):
        scene64 = showcase_scene(size, size)
        image64, first64, steady64 = timed(lambda: rt.render(scene64, depth=depth))
    err = float(np.sqrt(np.mean((np.asarray(image, np.float64) - np.asarray(image64)) ** 2)))
    rows.append(("render float32", first, steady, f"RMSE vs float64 {err:.1e}"))
    rows.append(("render float64", first64, steady64, ""))

    params, static = eqx.partition(scene, eqx.is_inexact_array)
    target = image * 0.9
    grad = jax.jit(
        jax.grad(lambda p: jnp.sum((rt.render(eqx.combine(p, static), depth=depth) - target) ** 2))
    )
    _, first_g, steady_g = timed(lambda: grad(params))
    rows.append(("gradient (every leaf)", first_g, steady_g, f"{steady_g / steady:.1f}x render"))

    mirror = lambda s: s.objects[2].material.reflective
    batch = [eqx.tree_at(mirror, scene, mirror(scene) * f) for f in np.linspace(0.1, 1.0, 16)]
    _, first_b, steady_b = timed(lambda: rt.render_batch(batch, depth=depth))
    rows.append(("render_batch of 16", first_b, steady_b, f"{steady_b / 16:.4f} s per image"))

    print(f"{device.device_kind} ({device.platform}), showcase {size}x{size}, depth {depth}\n")
    print("| what | first call s | steady s (median of 5) | note |\n|---|---|---|---|")
    for name, f, s, note in rows:
        print(f"| {name} | {f:.2f} | {s:.4f} | {note} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--depth", type=int, default=5)
    args = parser.parse_args()
    main(args.size, args.depth)
