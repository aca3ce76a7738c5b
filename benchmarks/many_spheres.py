"""Many small spheres: light buffers and the analytic objects' BVH against testing every sphere.

    python benchmarks/many_spheres.py [--size 256] [--depth 3] [--counts 10 100 1000]
                                      [--bvh-from 1000] [--buffer-from 64]

A k x k grid of spheres (a third of them mirror-like) over a diffuse ground square, one point
light, covering the same area for every count (radius 0.4 / k of a 4 x 4 patch), so 1,000 spheres
are small. For each count: first render (compile and run) and the steady median of 3 of
`rt.render` as the library does by default (the primary rays and the point light's shadow rays
through light buffers from `--buffer-from` objects of a kind, the other rays through the BVH from
`--bvh-from`: the library's `LIGHT_BUFFER_MIN_OBJECTS` and `BVH_MIN_OBJECTS`), without light
buffers (the BVH only), and with `accelerate=False` (every ray and shadow ray tests every
sphere); the largest pixel difference from the last, and each time's ratio to the 10-sphere
scene's of the same run. (In float32 the programs may round a shadow ray's
origin differently, which flips a few grazing shadow rays: see the pixel count.)
"""

import argparse
import math

import jax
import numpy as np
from _timing import first_and_median

import raytrace_jax as rt
from raytrace_jax.geometry import _group


def spheres(count: int, size: int) -> rt.Scene:
    """`count` spheres on a grid over a 4 x 4 patch of a diffuse ground, seen from above."""
    rng = np.random.default_rng(0)
    k = math.ceil(math.sqrt(count))
    ground = rt.Square(rt.Material(diffuse=0.6, ambient=0.3), rt.scale(12))
    objects = [ground]
    for i in range(count):
        x, y = ((i % k + 0.5) / k - 0.5) * 4, ((i // k + 0.5) / k - 0.5) * 4
        colour = rng.uniform(0.2, 0.9, 3)
        material = rt.Material(
            diffuse=colour,
            ambient=0.3 * colour,
            specular=0.4,
            shininess=40,
            reflective=0.5 if i % 3 == 0 else 0.0,
        )
        radius = 0.4 * 4 / k
        objects.append(rt.Sphere(material, center=(x, y, radius), radius=radius))
    light = rt.PointLight((2.0, -3.0, 6.0), (1.0, 1.0, 0.95), quadratic=0.002)
    camera = rt.Camera((0, -5.0, 5.0), look_at=(0, 0, 0), updir=(0, 0, 1), fov=45,
                       width=size, height=size)  # fmt: skip
    return rt.Scene(camera, tuple(objects), (light,), ambient=0.1)


def main(size: int, depth: int, counts: list[int], buffer_from: int) -> None:
    print(f"{size}x{size}, depth {depth}, float32; seconds: first render (compile + run), steady")
    print("| spheres | default first | default steady | BVH only steady | every sphere first "
          "| every sphere steady | default / every sphere | default / 10 spheres "
          "| every sphere / 10 spheres | max pixel difference |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    base = None
    for count in counts:
        scene = spheres(count, size)
        _group.LIGHT_BUFFER_MIN_OBJECTS = buffer_from
        jax.clear_caches()  # the threshold is read when tracing: trace again
        image, first, steady = first_and_median(lambda: rt.render(scene, depth=depth))
        _group.LIGHT_BUFFER_MIN_OBJECTS = 10**9
        jax.clear_caches()
        _, _, bvh_steady = first_and_median(lambda: rt.render(scene, depth=depth))
        brute, brute_first, brute_steady = first_and_median(
            lambda: rt.render(scene, depth=depth, accelerate=False)
        )
        base = (steady, brute_steady) if base is None else base
        difference = np.abs(np.asarray(image) - np.asarray(brute)).max(axis=-1)
        error = f"{difference.max():.1e} ({np.sum(difference > 1e-3)} px > 1e-3)"
        print(
            f"| {count} | {first:.2f} | {steady:.3f} | {bvh_steady:.3f} | {brute_first:.2f} "
            f"| {brute_steady:.3f} | {steady / brute_steady:.2f}x | {steady / base[0]:.2f}x "
            f"| {brute_steady / base[1]:.2f}x | {error} |"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--depth", type=int, default=3)
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 100, 1000])
    parser.add_argument("--bvh-from", type=int, default=_group.BVH_MIN_OBJECTS)
    parser.add_argument("--buffer-from", type=int, default=_group.LIGHT_BUFFER_MIN_OBJECTS)
    args = parser.parse_args()
    _group.BVH_MIN_OBJECTS = args.bvh_from
    main(args.size, args.depth, args.counts, args.buffer_from)
