"""Fit one material (diffuse colour and specular weight of a sphere) from three views at once.

The three target images are rendered from cameras around the scene; `rt.fit(..., cameras=)`
renders every view in one program per step.

    python examples/fit_multiview.py [--size 64]
"""

import argparse
import math
import time

import raytrace_jax as rt

TRUE = dict(diffuse=(0.8, 0.3, 0.2), specular=0.6)
START = dict(diffuse=(0.5, 0.5, 0.5), specular=0.2)


def scene(diffuse, specular, size: int = 64) -> rt.Scene:
    ball = rt.Sphere(
        rt.Material(diffuse=diffuse, specular=specular, shininess=30, ambient=0.1), radius=0.8
    )
    floor = rt.Box(rt.Material(diffuse=0.6, ambient=0.1), center=(0, -1.0, 0), size=(6, 0.2, 6))
    light = rt.PointLight((2, 4, 3), 1.0, constant=1.0, quadratic=0.02)
    return rt.Scene(views(size)[0], (ball, floor), (light,), ambient=0.3)


def views(size: int) -> list[rt.Camera]:
    """Three cameras on a circle around the sphere."""
    at = lambda a: (4 * math.sin(a), 1.0, 4 * math.cos(a))
    return [
        rt.Camera(at(a), look_at=(0, 0, 0), fov=40, width=size, height=size) for a in (-1, 0, 1)
    ]


def where(s: rt.Scene):
    return s.objects[0].material.diffuse, s.objects[0].material.specular


def main(size: int = 64, depth: int = 1) -> rt.FitResult:
    true = scene(**TRUE, size=size)
    cameras = views(size)
    targets = [rt.render(rt.Scene(c, true.objects, true.lights, true.ambient)) for c in cameras]
    t0 = time.perf_counter()
    result = rt.fit(scene(**START, size=size), targets, where, cameras=cameras, depth=depth)
    for name, value in result.values.items():
        print(f"{name} = {value.round(6).tolist()}")
    print(
        f"{len(cameras)} views {size}x{size}: {result.steps} steps, {time.perf_counter() - t0:.1f} s"
    )
    print(result.message)
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=64)
    main(parser.parse_args().size)
