"""A batch, its gradient and a fit spread over several processes with `jax.distributed`.

Run the same command once per process (here two on this machine, over the loopback address):

    python examples/across_processes.py --coordinator 127.0.0.1:12345 --processes 2 --id 0 &
    python examples/across_processes.py --coordinator 127.0.0.1:12345 --processes 2 --id 1

On a cluster, start one process per host with the first host's address as the coordinator
(or under Slurm / Open MPI call `jax.distributed.initialize()` with no arguments). After
`jax.distributed.initialize`, `jax.devices()` lists every process's devices: `render_batch`
then renders each process's share of the scenes, `render` and `fit` each process's share of
the image rows, and the gradients are summed across processes by XLA's collectives. Every
process runs the same program; results are global arrays, gathered here on every process with
`multihost_utils.process_allgather`. Process 0 prints them (and writes them with `--out`).
"""

import argparse

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import raytrace_jax as rt

MIRROR_KR = lambda s: s.objects[2].material.reflective  # noqa: E731


def variants(factor, size=(16, 12), count: int = 4) -> list[rt.Scene]:
    """`count` showcase scenes whose mirror's k_r is scaled by `factor` times 0.3, 0.5, ..."""
    base = rt.showcase_scene(*size)
    scale = lambda i: factor * (0.3 + 0.2 * i)  # noqa: E731
    return [eqx.tree_at(MIRROR_KR, base, MIRROR_KR(base) * scale(i)) for i in range(count)]


def batch_and_gradient(devices) -> tuple[jax.Array, jax.Array]:
    """The batch's images (count, h, w, 3) and d/d(factor) of their sum of squares at 1."""
    images = rt.render_batch(variants(1.0), devices=devices)
    loss = lambda f: jnp.sum(rt.render_batch(variants(f), devices=devices) ** 2)  # noqa: E731
    return images, jax.grad(loss)(jnp.asarray(1.0))


def fitted_kr(devices) -> np.ndarray:
    """The mirror's k_r fitted to an image rendered at k_r 0.5, from the showcase's own."""
    base = rt.showcase_scene(16, 12)
    target = rt.render(eqx.tree_at(MIRROR_KR, base, jnp.full(3, 0.5)))
    result = rt.fit(base, np.asarray(target), MIRROR_KR, devices=devices, max_steps=30)
    return np.asarray(result.values["objects[2].material.reflective"])


def main(coordinator: str, processes: int, process_id: int, out: str | None) -> None:
    # CPU devices talk over Gloo (GPUs use NCCL whatever this says); before any JAX computation
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=processes, process_id=process_id)
    from jax.experimental import multihost_utils

    devices = jax.devices()  # every process's devices
    images, gradient = batch_and_gradient(devices)
    images = multihost_utils.process_allgather(images, tiled=True)
    kr = fitted_kr(devices)
    if jax.process_index() == 0:
        print(
            f"{jax.process_count()} processes, {len(devices)} devices: images {images.shape}, "
            f"d(sum of squares)/d(k_r factor) {float(gradient):.6f}, fitted k_r {kr}"
        )
        if out:
            np.savez(out, images=images, gradient=np.asarray(gradient), kr=kr)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--coordinator", required=True, help="host:port of process 0")
    parser.add_argument("--processes", type=int, required=True)
    parser.add_argument("--id", type=int, required=True, help="this process's index")
    parser.add_argument("--out", help="process 0 writes the results here (.npz)")
    args = parser.parse_args()
    main(args.coordinator, args.processes, args.id, args.out)
