"""The showcase's headline speed figures, measured in one run on this machine.

    python benchmarks/targets.py [--size 512] [--depth 5]

For the showcase (float32): the compacted renders (capacity 1.0 and 0.35) against the dense,
uncompacted level-wise tree (capacity=inf), all giving the same image (max difference printed);
the first-call time (compile + one render) of the default; steady time against depth 1..8; the
gradient of an image loss with respect to every parameter against the forward render, in time
and in XLA's compiled-buffer memory. Medians of 3 steady runs.
"""

import argparse
import math
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from _timing import first_and_median  # noqa: E402
from gradients import forward_and_gradient  # noqa: E402
from showcase import showcase_scene  # noqa: E402

import raytrace_jax as rt  # noqa: E402


def main(size: int, depth: int):
    scene = showcase_scene(size, size)
    print(f"showcase {size}x{size}, depth {depth}, float32, {jax.devices()[0].device_kind}\n")

    image, first, default = first_and_median(lambda: rt.render(scene, depth=depth))
    tight, _, tight_s = first_and_median(lambda: rt.render(scene, depth=depth, capacity=0.35))
    dense, _, dense_s = first_and_median(lambda: rt.render(scene, depth=depth, capacity=math.inf))
    same = max(float(np.abs(image - dense).max()), float(np.abs(tight - dense).max()))
    print("| setting | steady s | vs dense |\n|---|---|---|")
    for name, s in (
        ("dense (capacity=inf)", dense_s),
        ("compacted, capacity 1.0", default),
        ("compacted, capacity 0.35", tight_s),
    ):
        print(f"| {name} | {s:.3f} | {dense_s / s:.2f}x |")
    print(f"\nmax |image difference| between the three: {same:.1e}")
    print(f"first call (compile + one render), default: {first:.2f} s\n")

    print("| depth | capacity 1.0 s | capacity 0.35 s | dense s |\n|---|---|---|---|")
    for d in (1, 2, 3, 5, 8):
        capacities = (1.0, 0.35, math.inf) if d <= 3 else (1.0, 0.35)  # dense: 2^d N rays
        row = [
            first_and_median(lambda c=c: rt.render(scene, depth=d, capacity=c))[2]
            for c in capacities
        ]
        print(f"| {d} | " + " | ".join(f"{s:.3f}" for s in row) + " |" * (4 - len(row)), flush=True)

    cost = forward_and_gradient(scene, depth)
    (t_f, _, m_f), (t_g, _, m_g) = cost["forward"], cost["gradient"]
    print(
        f"\ngradient: {t_g:.3f} s vs forward {t_f:.3f} s ({t_g / t_f:.2f}x); compiled "
        f"buffers {m_g:.0f} MB vs {m_f:.0f} MB ({m_g / m_f:.2f}x)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--depth", type=int, default=5)
    args = parser.parse_args()
    main(args.size, args.depth)
