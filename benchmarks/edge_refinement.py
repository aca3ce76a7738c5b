"""Refinement against image size: d(loss)/d(index) of benchmarks/edges.py's glass sphere (the
ramp-weighed loss, depth 2, float64) by eager `jax.grad` with edge-aware gradients at a few
settings, against central differences of `--fd-spp` renders (h = 0.01 and 0.005; the error is
against the smaller step), with the first call (compile) and the second call's seconds.

    python benchmarks/edge_refinement.py [--size 64] [--fd-spp 1024] [--settings 16 16,1024,4 16,1]

A setting is benchmarks/edges.py's `spp[,refine[,crowded]]`.
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _timing import first_and_median  # noqa: E402
from edges import glass, setting  # noqa: E402

import raytrace_jax as rt  # noqa: E402
from raytrace_jax._edges import refined_pixels  # noqa: E402


def main(size: int, fd_spp: int, settings: list[str]):
    ramp = jnp.asarray(np.broadcast_to((np.arange(size) / size)[None, :, None], (size, size, 3)))
    p0 = jnp.asarray([0.1, 1.5])
    scene = lambda v: glass(p0.at[1].set(v), size)
    loss = lambda v, **kw: jnp.sum(rt.render(scene(v), depth=2, **kw) * ramp)
    fd = {
        h: float((loss(1.5 + h, spp=fd_spp) - loss(1.5 - h, spp=fd_spp)) / (2 * h))
        for h in (0.01, 0.005)
    }
    truth = fd[0.005]
    plain = float(jax.grad(loss)(jnp.asarray(1.5)))
    print(
        f"glass index, {size}x{size}: differences of {fd_spp}-spp renders, h 0.01 {fd[0.01]:.5g},"
    )
    print(f"h 0.005 {truth:.5g}; plain AD {plain:.4g}\n")
    print("| setting | refined pixels | d/d(index) | error | first call s | second call s |")
    print("|---|---|---|---|---|---|")
    for text in settings:
        edges = setting(text)
        grad = jax.grad(lambda v, edges=edges: loss(v, gradients=edges))
        value, first, second = first_and_median(lambda grad=grad: grad(jnp.asarray(1.5)), 1)
        value = float(value)
        pixels = refined_pixels(scene(1.5).camera, edges)
        print(
            f"| {text} | {pixels} | {value:.5g} | {100 * (value / truth - 1):+.1f}% "
            f"| {first:.1f} | {second:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--fd-spp", type=int, default=1024)
    parser.add_argument("--settings", nargs="+", default=["16", "16,1024,4", "16,1"])
    args = parser.parse_args()
    main(args.size, args.fd_spp, args.settings)
