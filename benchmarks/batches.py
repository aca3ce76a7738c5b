"""A batch of showcase variants: `rt.render_batch` against `jax.vmap(rt.render)` and a loop of
`rt.render`, and the gradient of a loss over the batch, in one run.

The variants differ in the glass's k_t. Each way's images are compared with the loop's; steady
figures are medians, interleaved round by round so that the machine's load moves them alike.

    python benchmarks/batches.py [--size 128] [--batch 4] [--rounds 7]
"""

import argparse
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import raytrace_jax as rt

GLASS_KT = lambda s: s.objects[3].material.transmissive  # noqa: E731


def variants(scene: rt.Scene, kt: jax.Array, batch: int) -> list[rt.Scene]:
    return [eqx.tree_at(GLASS_KT, scene, kt * (1.0 + 0.1 * i)) for i in range(batch)]


def ways(scene: rt.Scene, batch: int) -> dict:
    """name -> a function of the base k_t (3,) giving the batch's images (batch, h, w, 3)."""
    stacked = lambda kt: jax.tree.map(lambda *x: jnp.stack(x), *variants(scene, kt, batch))
    return {
        "loop of rt.render": lambda kt: jnp.stack(
            [rt.render(s) for s in variants(scene, kt, batch)]
        ),
        "rt.render_batch": lambda kt: rt.render_batch(variants(scene, kt, batch)),
        "jax.jit(jax.vmap(rt.render))": jax.jit(lambda kt: jax.vmap(rt.render)(stacked(kt))),
    }


def _seconds(fn, *args) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0


def main(size: int, batch: int, rounds: int) -> None:
    scene = rt.showcase_scene(size, size)
    kt = jnp.full(3, 0.5)
    forward = ways(scene, batch)
    gradient = {
        name: jax.jit(jax.grad(lambda kt, f=f: jnp.mean(f(kt) ** 2))) for name, f in forward.items()
    }
    print(f"showcase {size}x{size}, batch of {batch}, depth 5, {jax.devices()[0].platform}")
    first, steady = {}, {name: ([], []) for name in forward}
    for name in forward:
        first[name] = (_seconds(forward[name], kt), _seconds(gradient[name], kt))
    truth = np.asarray(forward["loop of rt.render"](kt))
    for _ in range(rounds):
        for name in forward:
            steady[name][0].append(_seconds(forward[name], kt))
            steady[name][1].append(_seconds(gradient[name], kt))
    g_truth = np.asarray(gradient["loop of rt.render"](kt))
    print(
        f"  {'way':30s} {'first s':>8s} {'steady ms':>10s} {'grad first s':>13s} "
        f"{'grad ms':>8s} {'max |image diff|':>17s} {'max |grad diff|':>16s}"
    )
    for name in forward:
        image_diff = float(np.abs(np.asarray(forward[name](kt)) - truth).max())
        grad_diff = float(np.abs(np.asarray(gradient[name](kt)) - g_truth).max())
        f, g = steady[name]
        print(
            f"  {name:30s} {first[name][0]:8.2f} {np.median(f) * 1e3:10.0f} "
            f"{first[name][1]:13.2f} {np.median(g) * 1e3:8.0f} {image_diff:17.1e} {grad_diff:16.1e}"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    main(args.size, args.batch, args.rounds)
