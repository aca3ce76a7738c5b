"""Inverse rendering: recover the reflectivity k_r of a mirror sphere and the transmissivity k_t of
a glass sphere from an image, with optimistix's Levenberg-Marquardt on the residual image.

    python examples/fit_materials.py [--size 96]
"""

import argparse
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

import raytrace_jax as rt


def scene_with(kr, kt, size: int) -> rt.Scene:
    floor = rt.Square(
        rt.Material(diffuse=(0.7, 0.6, 0.5), ambient=0.3),
        rt.translate(0, -1, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(20),
    )
    wall = rt.Square(
        rt.Material(diffuse=(0.2, 0.4, 0.8), ambient=0.3), rt.translate(0, 0, -4) @ rt.scale(20)
    )
    mirror = rt.Sphere(rt.Material(diffuse=0.05, reflective=kr), center=(-1.1, 0, -1), radius=0.9)
    glass = rt.Sphere(rt.Material(transmissive=kt, index=1.5), center=(1.0, -0.2, 0), radius=0.8)
    red = rt.Sphere(
        rt.Material(diffuse=(0.9, 0.2, 0.1), ambient=0.2), center=(1.6, -0.5, -2.2), radius=0.5
    )
    camera = rt.Camera((0, 0.8, 5), look_at=(0, -0.2, -0.5), fov=45, width=size, height=size)
    light = rt.PointLight((3, 5, 4), 1.0, constant=1.0, quadratic=0.01)
    return rt.Scene(camera, (floor, wall, mirror, glass, red), (light,), ambient=0.2)


def where(scene):
    """The fitted leaves: the mirror's k_r and the glass's k_t."""
    return scene.objects[2].material.reflective, scene.objects[3].material.transmissive


def fit(target, start: rt.Scene, *, depth: int = 4, verbose: bool = True):
    """Least squares over (k_r, k_t), grey (one value for all three channels)."""

    def residual(y, args):
        kr, kt = y
        scene = eqx.tree_at(where, start, (jnp.full(3, kr), jnp.full(3, kt)))
        return rt.render(scene, depth=depth) - target

    y0 = (start.objects[2].material.reflective[0], start.objects[3].material.transmissive[0])
    solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10, verbose=verbose)
    return optx.least_squares(residual, solver, y0, max_steps=50)


def main(size: int = 96, true=(0.7, 0.8), start=(0.3, 0.4)):
    with jax.enable_x64(True):
        target = rt.render(scene_with(*true, size), depth=4)
        t0 = time.perf_counter()
        solution = fit(target, scene_with(*start, size))
        kr, kt = (float(x) for x in solution.value)
        seconds = time.perf_counter() - t0
    print(
        f"{size}x{size}: k_r = {kr:.8f} (true {true[0]}), k_t = {kt:.8f} (true {true[1]}), "
        f"{int(solution.stats['num_steps'])} steps, {seconds:.1f} s; "
        f"error {max(abs(kr - true[0]), abs(kt - true[1])):.2e}"
    )
    return kr, kt


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=96)
    main(parser.parse_args().size)
