"""What one Jacobian-vector product of a fit costs, plain AD against the edge term.

A glass sphere before eight checker tiles (9 objects), depth 3, float32, this machine: the first
concrete render, the compile + first call of a jitted JVP along (index, k_t), and a second call.
`rt.fit` uses central differences for values that move edges by default because of these.

    python benchmarks/fit_gradient_cost.py [--size 64] [--gradients plain edges]
"""

import argparse
import time

import jax
import jax.numpy as jnp

import raytrace_jax as rt


def scene(index, kt, size):
    glass = rt.Sphere(
        rt.Material(diffuse=0.05, specular=0.3, shininess=40, transmissive=kt, index=index),
        center=(0, 0, 0.5),
        radius=0.6,
    )
    tiles = tuple(
        rt.Square(
            rt.Material(diffuse=0.2, ambient=0.1),
            rt.rotate((0, 0, 1), 0.3) @ rt.translate(-1.5 + i, -1.5 + j, -1.0),
        )
        for i in range(4)
        for j in range(4)
        if (i + j) % 2 == 0
    )
    camera = rt.Camera((0, 0, 3), look_at=(0, 0, 0), width=size, height=size, fov=40.0)
    light = rt.PointLight((2.0, 3.0, 4.0), 1.0)
    return rt.Scene(camera, (glass, *tiles), (light,), ambient=1.0, background=0.8)


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--gradients", nargs="+", default=["plain", "edges"])
    args = parser.parse_args()
    for mode in args.gradients:
        render = lambda p: rt.render(scene(p[0], p[1], args.size), depth=3, gradients=mode)
        t0 = time.perf_counter()
        jax.block_until_ready(render(jnp.array([1.5, 0.8])))
        first = time.perf_counter() - t0
        jvp = jax.jit(lambda p: jax.jvp(render, (p,), (jnp.array([1.0, 0.0]),)))
        t0 = time.perf_counter()
        jax.block_until_ready(jvp(jnp.array([1.5, 0.8])))
        compiled = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(jvp(jnp.array([1.51, 0.8])))
        run = time.perf_counter() - t0
        print(
            f"{mode}: first render {first:.1f} s, JVP compile + first call {compiled:.1f} s, "
            f"JVP {run:.3f} s ({args.size}x{args.size})"
        )


if __name__ == "__main__":
    main()
