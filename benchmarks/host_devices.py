"""Renders, gradients and ray casts on one CPU device against one device per core, in one run.

    python benchmarks/host_devices.py [--devices N] [--size 512] [--rays 65536]

XLA:CPU runs one program's traversal loops on about one core. This script asks JAX for N CPU
devices (default: one per usable core, `jax_num_cpu_devices`, before the backend starts) and
times, per scene (examples/scenes, depth 5), the first call and the median of 5 of `rt.render`
on one device (the default) and with `devices=jax.devices()` (image rows dealt to the devices,
search and replay sharded), the largest difference between the two images, and the median of 5
jitted gradients of an L2 image loss (every leaf) both ways. Then closest-hit casts of
`bvh_throughput.py`'s rays on its 81,920-triangle icosphere, on one device and sharded over the
devices, for packets of 8 and 1.
"""

import argparse
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import trimesh
from _timing import first_and_median
from bvh_throughput import camera_rays, random_rays
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import raytrace_jax as rt
from raytrace_jax._intersect import build_groups, intersect
from raytrace_jax.geometry import _bvh

SCENES = Path(__file__).resolve().parents[1] / "examples" / "scenes"
DEPTH = 5


def renders(name: str, size: int) -> None:
    scene = rt.load_scene(SCENES / name, width=size)
    settings = {"one device": None, f"{jax.device_count()} devices": jax.devices()}
    images = {}
    for label, devices in settings.items():
        render = lambda devices=devices: rt.render(scene, depth=DEPTH, devices=devices)
        image, first, median = first_and_median(render, repeats=5)
        images[label] = np.asarray(image)
        print(f"{name} {size}: {label}: first {first:.2f} s, median {median:.3f} s")
    a, b = images.values()
    print(f"{name} {size}: max difference between the images {np.max(np.abs(a - b)):.1e}")
    target = 0.9 * jnp.asarray(a)
    for label, devices in settings.items():
        loss = lambda s, devices=devices: jnp.mean(
            (rt.render(s, depth=DEPTH, devices=devices) - target) ** 2
        )
        grad = jax.jit(jax.grad(loss, allow_int=True))
        _, first, median = first_and_median(lambda: grad(scene), repeats=5)
        print(f"{name} {size}: gradient, {label}: first {first:.2f} s, median {median:.3f} s")


def casts(n: int) -> None:
    ball = trimesh.creation.icosphere(subdivisions=6)
    groups = build_groups((rt.TriangleMesh(ball.vertices, ball.faces),), (rt.TriangleMesh,), True)

    def nearest_t(o, d):
        hit = intersect(groups, o, d, 0.0)
        return jnp.where(hit.mask, hit.t, jnp.inf)

    mesh = Mesh(np.array(jax.devices()), ("rays",))
    spec = PartitionSpec("rays")
    for packet in (8, 1):
        _bvh.PACKET = packet  # read when a cast is traced: a new jit per width
        one = jax.jit(lambda o, d: nearest_t(o, d))
        sharded = jax.jit(
            jax.shard_map(
                nearest_t, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False
            )
        )
        for kind, rays in (("random", random_rays), ("camera", camera_rays)):
            o, d = (jnp.asarray(x, jnp.float32) for x in rays(n))
            placed = [jax.device_put(x, NamedSharding(mesh, spec)) for x in (o, d)]
            t1, _, s1 = first_and_median(lambda: one(o, d), repeats=5)
            tn, _, sn = first_and_median(lambda: sharded(*placed), repeats=5)
            same = np.array_equal(np.asarray(t1), np.asarray(tn))
            print(
                f"{n} {kind} rays, packets of {packet}: one device {n / s1 / 1e6:.3f} Mrays/s, "
                f"{jax.device_count()} devices {n / sn / 1e6:.3f} Mrays/s "
                f"(ratio {s1 / sn:.2f}; the same t: {same})"
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--rays", type=int, default=65536)
    parser.add_argument(
        "--scenes", nargs="+", default=["showcase.ray", "glass_slab.ray", "mesh_and_quadrics.ray"]
    )
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    parser.add_argument("--devices", type=int, default=cores)
    args = parser.parse_args()
    jax.config.update("jax_num_cpu_devices", args.devices)  # before the backend starts
    print(f"{jax.device_count()} CPU devices ({jax.devices()[0].device_kind})")
    for name in args.scenes:
        renders(name, args.size)
    casts(args.rays)
