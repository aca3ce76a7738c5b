"""Fit the reflectivity k_r of two mirror spheres and the colour of the light from one image.

Nothing fitted moves an edge, so `rt.fit` uses plain AD, the exact gradient, with
Levenberg-Marquardt on the residual image.

    python examples/fit_mirror.py [--size 96]
"""

import argparse
import time

import raytrace_jax as rt

TRUE = dict(kr=(0.7, 0.4), color=(1.0, 0.9, 0.8))
START = dict(kr=(0.2, 0.9), color=(0.5, 0.5, 0.5))


def scene(kr, color, size: int = 96) -> rt.Scene:
    floor = rt.Box(
        rt.Material(diffuse=(0.8, 0.5, 0.3), ambient=0.1), center=(0, -1.2, 0), size=(8, 0.2, 8)
    )
    wall = rt.Square(
        rt.Material(diffuse=0.2, ambient=(0.1, 0.3, 0.6)), rt.translate(0, 0, -3) @ rt.scale(8)
    )
    spheres = tuple(
        rt.Sphere(rt.Material(diffuse=0.1, reflective=k), center=(x, -0.3, 0), radius=0.7)
        for k, x in zip(kr, (-0.8, 0.8))
    )
    camera = rt.Camera((0, 0.5, 4), look_at=(0, -0.3, 0), fov=40, width=size, height=size)
    light = rt.PointLight((2, 4, 3), color, constant=1.0, quadratic=0.01)
    return rt.Scene(camera, (floor, wall, *spheres), (light,), ambient=0.3)


def where(s: rt.Scene):
    return s.objects[2].material.reflective, s.objects[3].material.reflective, s.lights[0].color


def main(size: int = 96, depth: int = 2) -> rt.FitResult:
    target = rt.render(scene(**TRUE, size=size), depth=depth)
    t0 = time.perf_counter()
    result = rt.fit(scene(**START, size=size), target, where, depth=depth)
    true = (TRUE["kr"][0],) * 3, (TRUE["kr"][1],) * 3, TRUE["color"]
    error = max(abs(v - t).max() for v, t in zip(result.values.values(), true))
    for name, value in result.values.items():
        print(f"{name} = {value.round(6).tolist()}")
    print(
        f"{size}x{size}: error {error:.1e}; {result.steps} steps, "
        f"{time.perf_counter() - t0:.1f} s\n{result.message}"
    )
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=96)
    main(parser.parse_args().size)
