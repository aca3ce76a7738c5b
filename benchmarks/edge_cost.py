"""What the edge-aware gradient costs against plain AD's: `jax.jit(jax.grad)` of an L2 loss in
the glass's index (the target: the index 1.45), on the README's scene and the showcase (its
glass sphere), both at `--size`, `--spp` 4, `--depth` 5, float32. Per method: the first call
(trace and compile), the median of `--calls` later calls, the compiled program's temporary
memory, and the gradient; beside them the truth's estimate, central differences of the loss at
`--fd-spp` (the same samples at index +- h, for two h).

    python benchmarks/edge_cost.py [--size 128] [--scenes readme showcase] [--calls 3]
"""

import argparse
import time

import equinox as eqx
import jax
import jax.numpy as jnp
from _timing import median_seconds
from sweeps import readme_scene

import raytrace_jax as rt


def glass_index(scene: rt.Scene):
    """The index leaf of the scene's first transmissive object."""
    k = next(i for i, o in enumerate(scene.objects) if float(o.material.transmissive.max()) > 0)
    return lambda s: s.objects[k].material.index


SCENES = {"readme": readme_scene, "showcase": lambda size: rt.showcase_scene(size, size)}


def main(size: int, spp: int, depth: int, calls: int, fd_spp: int, scenes: list[str]):
    print(
        f"{size}x{size}, spp {spp}, depth {depth}, float32; jit(grad) of an L2 loss in the index\n"
    )
    print("| scene | gradients | first call s | later call s | temp memory MB | d loss / d index |")
    print("|---|---|---|---|---|---|")
    for name in scenes:
        scene = SCENES[name](size)
        where = glass_index(scene)
        at = lambda v, scene=scene, where=where: eqx.tree_at(where, scene, v)
        target = rt.render(at(1.45), depth=depth, spp=spp)

        def loss(v, gradients, at=at, target=target, spp=spp):
            return jnp.mean(
                (rt.render(at(v), depth=depth, spp=spp, gradients=gradients) - target) ** 2
            )

        v = jnp.asarray(1.5)
        for gradients in ("plain", "edges"):
            step = jax.jit(jax.grad(loss), static_argnums=1)
            t0 = time.perf_counter()
            g = float(step(v, gradients))
            first = time.perf_counter() - t0
            later = median_seconds(lambda: step(v, gradients), calls)
            memory = step.lower(v, gradients).compile().memory_analysis().temp_size_in_bytes
            print(
                f"| {name} | {gradients} | {first:.1f} | {later:.3f} | {memory / 2**20:.0f} | {g:.4g} |",
                flush=True,
            )
        fd = [
            (float(loss(1.5 + h, "plain", spp=fd_spp)) - float(loss(1.5 - h, "plain", spp=fd_spp)))
            / (2 * h)
            for h in (0.01, 0.005)
        ]
        print(
            f"| {name} | differences, spp {fd_spp}, h 0.01 / 0.005 | | | | {fd[0]:.4g} / {fd[1]:.4g} |"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--depth", type=int, default=5)
    parser.add_argument("--calls", type=int, default=3)
    parser.add_argument("--fd-spp", type=int, default=64)
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    main(**vars(parser.parse_args()))
