"""Forward and forward+backward cost of a render: time and compiled memory, as ratios.

    python benchmarks/gradients.py [--sizes 256 512] [--depth 5]

For the showcase scene: the gradient of a squared-error image loss with respect to every material
and light parameter. Memory is XLA's compiled-buffer analysis of each program (arguments, outputs
and temporaries: the peak the program needs), time the median of 3 runs after compilation.
"""

import argparse
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from raytrace_jax.cli import use_recommended_cpu_flags

use_recommended_cpu_flags()
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from showcase import showcase_scene  # noqa: E402

import raytrace_jax as rt  # noqa: E402
from raytrace_jax._scene import Features  # noqa: E402
from raytrace_jax._tracer import TraceOptions, render_image  # noqa: E402


def compiled_bytes(compiled) -> int:
    m = compiled.memory_analysis()
    return m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes


def median_time(fn, *args) -> float:
    jax.block_until_ready(fn(*args))
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    return float(np.median(runs))


def main(sizes, depth):
    print(
        "| size | forward s | gradient s | time ratio | forward MB | gradient MB | memory ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    for size in sizes:
        scene = showcase_scene(size, size)
        target = rt.render(scene, depth=depth) * 0.9
        options = TraceOptions(Features.of(scene), depth, capacity=1.0, threshold=0.0)
        params, static = eqx.partition(scene, eqx.is_inexact_array)

        def forward(p):
            return render_image(eqx.combine(p, static), None, options, spp=1)[0]

        def loss(p):
            return jnp.sum((forward(p) - target) ** 2)

        f = jax.jit(forward)
        g = jax.jit(jax.grad(loss))
        t_f, t_g = median_time(f, params), median_time(g, params)
        m_f = compiled_bytes(f.lower(params).compile())
        m_g = compiled_bytes(g.lower(params).compile())
        print(
            f"| {size} | {t_f:.3f} | {t_g:.3f} | {t_g / t_f:.2f} | {m_f / 2**20:.0f} | "
            f"{m_g / 2**20:.0f} | {m_g / m_f:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--depth", type=int, default=5)
    args = parser.parse_args()
    main(args.sizes, args.depth)
