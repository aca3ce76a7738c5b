"""Absolute times on an accelerator: one short script (a few minutes) for a machine with a GPU.

    python benchmarks/gpu.py [--size 1024] [--depth 5]

On the first device JAX finds (pip install 'jax[cuda12]' on the GPU machine): the showcase's first
render (compile + run) and steady-state render, float32 and float64 (error of float32 against it),
the gradient of an image loss with respect to every parameter (time and memory against the
forward, as benchmarks/gradients.py measures them; no first-call column), and a batch of 16
material variants (`render_batch`), each the median of 3 runs. Prints one markdown table naming the device.
"""

import argparse
import math
import sys
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from _timing import first_and_median  # noqa: E402
from gradients import forward_and_gradient  # noqa: E402
from showcase import showcase_scene  # noqa: E402

import raytrace_jax as rt  # noqa: E402


def main(size: int, depth: int):
    device = jax.devices()[0]
    rows = []
    scene = showcase_scene(size, size)
    image, first, steady = first_and_median(lambda: rt.render(scene, depth=depth))
    with jax.enable_x64(True):
        scene64 = showcase_scene(size, size)
        image64, first64, steady64 = first_and_median(lambda: rt.render(scene64, depth=depth))
    err = float(np.sqrt(np.mean((np.asarray(image, np.float64) - np.asarray(image64)) ** 2)))
    rows.append(("render float32", first, steady, f"RMSE vs float64 {err:.1e}"))
    rows.append(("render float64", first64, steady64, ""))

    measured = forward_and_gradient(scene, depth)  # name -> (median s, compile s, MB)
    (t_f, _, m_f), (t_g, _, m_g) = measured["forward"], measured["gradient"]
    rows.append(
        ("gradient (every leaf)", math.nan, t_g, f"{t_g / t_f:.1f}x, {m_g:.0f} MB vs {m_f:.0f} MB")
    )

    mirror = lambda s: s.objects[2].material.reflective
    batch = [eqx.tree_at(mirror, scene, mirror(scene) * f) for f in np.linspace(0.1, 1.0, 16)]
    _, first_b, steady_b = first_and_median(lambda: rt.render_batch(batch, depth=depth))
    rows.append(("render_batch of 16", first_b, steady_b, f"{steady_b / 16:.4f} s per image"))

    print(f"{device.device_kind} ({device.platform}), showcase {size}x{size}, depth {depth}\n")
    print("| what | first call s | steady s (median of 3) | note |\n|---|---|---|---|")
    for name, f, s, note in rows:
        print(f"| {name} | {f:.2f} | {s:.4f} | {note} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--depth", type=int, default=5)
    args = parser.parse_args()
    main(args.size, args.depth)
