"""Beer-Lambert absorption: three glass spheres of one index whose `absorption` sigma grows
(per unit length, per channel): thick parts darken as exp(-sigma length), thin rims stay clear.

    python examples/absorbing_glass.py [--size 256] [-o absorbing_glass.png]
"""

import argparse

import numpy as np
from fresnel_glass import checker_floor

import raytrace_jax as rt

SIGMA = ((0.0, 0.0, 0.0), (0.2, 0.6, 1.2), (0.6, 1.8, 3.6))  # clear, pale and deep amber


def scene(size: int = 256) -> rt.Scene:
    spheres = tuple(
        rt.Sphere(
            rt.Material(reflective=1.0, transmissive=1.0, index=1.5, fresnel=True, absorption=s),
            center=(x, -0.35, 0),
            radius=0.65,
        )
        for s, x in zip(SIGMA, (-1.5, 0.0, 1.5))
    )
    camera = rt.Camera(
        (0, 1.0, 4.5), look_at=(0, -0.4, 0), fov=40, width=size, height=size // 2, aspect=2.0
    )
    light = rt.PointLight((3, 5, 4), 1.0, constant=1.0, quadratic=0.0)
    return rt.Scene(
        camera, (*checker_floor(), *spheres), (light,), ambient=0.2, background=(0.35, 0.45, 0.6)
    )


def main(size: int = 256, out: str | None = "absorbing_glass.png", depth: int = 6) -> np.ndarray:
    image = np.asarray(rt.render(scene(size), depth=depth, spp=4))
    if out is not None:
        rt.write_image(out, image)
        print(out)
    return image


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("-o", "--out", default="absorbing_glass.png")
    args = parser.parse_args()
    main(args.size, args.out)
