"""Forward and forward+backward cost of a render: time and compiled memory, as ratios.

    python benchmarks/gradients.py [--sizes 256 512] [--depth 5] [--out benchmarks/out]

For the showcase scene: the gradient of a squared-error image loss with respect to every material
and light parameter. Memory is XLA's compiled-buffer analysis of each program (arguments, outputs
and temporaries: the peak the program needs), time the median of 3 runs after compilation. Prints
a table and writes the ratios as a bar plot (gradients.png).
"""

import argparse
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from _timing import compiled_mb, first_and_median  # noqa: E402
from showcase import showcase_scene  # noqa: E402

import raytrace_jax as rt  # noqa: E402
from raytrace_jax._scene import Features  # noqa: E402
from raytrace_jax._tracer import TraceOptions, render_image  # noqa: E402


def plot(rows, path: Path):
    """Time and memory ratios per image size, against the targets (3x time, 4x memory)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = [str(r[0]) for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r[1] for r in rows], 0.4, label="time: gradient / forward")
    ax.bar(x + 0.2, [r[2] for r in rows], 0.4, label="memory: gradient / forward")
    ax.axhline(3, c="C0", ls=":", label="time target 3x")
    ax.axhline(4, c="C1", ls=":", label="memory target 4x")
    ax.set(xticks=x, xticklabels=sizes, xlabel="image size (pixels per side)", ylabel="ratio")
    ax.set_title("showcase gradient, every parameter", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    print(f"wrote {path}")


def forward_and_gradient(scene: rt.Scene, depth: int) -> tuple[float, float, float, float]:
    """Median seconds and compiled MB of the forward render and of the gradient of a squared-error
    loss with respect to every float leaf: (t_forward, t_gradient, mb_forward, mb_gradient). The
    program is pruned for the scene's concrete structure (as `render` compiles it)."""
    target = rt.render(scene, depth=depth) * 0.9
    options = TraceOptions(Features.of(scene), depth, capacity=1.0, threshold=0.0)
    params, static = eqx.partition(scene, eqx.is_inexact_array)

    def forward(p):
        return render_image(eqx.combine(p, static), options, spp=1)[0]

    def loss(p):
        return jnp.sum((forward(p) - target) ** 2)

    f, g = jax.jit(forward), jax.jit(jax.grad(loss))
    t_f, t_g = (first_and_median(lambda h=h: h(params))[2] for h in (f, g))
    m_f, m_g = (compiled_mb(h.lower(params).compile()) for h in (f, g))
    return t_f, t_g, m_f, m_g


def main(sizes, depth, out: Path):
    rows = []
    print(
        "| size | forward s | gradient s | time ratio | forward MB | gradient MB | memory ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    for size in sizes:
        scene = showcase_scene(size, size)
        t_f, t_g, m_f, m_g = forward_and_gradient(scene, depth)
        print(
            f"| {size} | {t_f:.3f} | {t_g:.3f} | {t_g / t_f:.2f} | {m_f:.0f} | {m_g:.0f} | "
            f"{m_g / m_f:.2f} |",
            flush=True,
        )
        rows.append((size, t_g / t_f, m_g / m_f))
    plot(rows, out / "gradients.png")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--depth", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    args = parser.parse_args()
    main(args.sizes, args.depth, args.out)
