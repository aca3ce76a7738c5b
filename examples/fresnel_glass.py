"""Exact Fresnel: a glass sphere over a checkered floor with the lecture's constant k_r and k_t,
and with `Material(fresnel=True)`, whose weights k_r F and k_t (1 - F) follow the index (strong
reflections at grazing angles, total internal reflection inside).

    python examples/fresnel_glass.py [--size 256] [-o fresnel_glass.png]
"""

import argparse
import math

import numpy as np

import raytrace_jax as rt


def checker_floor(squares: int = 8, size: float = 8.0, texels: int = 256) -> tuple:
    """A checkered floor at y = -1: one square with a checker texture (fine enough texels that
    the bilinear lookup keeps the tiles sharp)."""
    tile = (np.arange(texels) * squares // texels) % 2
    checker = np.where(tile[:, None] ^ tile[None, :], 0.8, 0.15)
    material = rt.Material(diffuse=rt.Texture(checker), ambient=0.1)
    placed = rt.translate(0, -1, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(size)
    return (rt.Square(material, placed),)


def scene(fresnel: bool, size: int = 256) -> rt.Scene:
    glass = rt.Material(reflective=1.0, transmissive=1.0, index=1.5, fresnel=fresnel)
    if not fresnel:  # the lecture's constants: what a course file would give
        glass = rt.Material(reflective=0.1, transmissive=0.9, index=1.5)
    sphere = rt.Sphere(glass, center=(0, -0.1, 0), radius=0.9)
    camera = rt.Camera((0, 1.4, 4.2), look_at=(0, -0.4, 0), fov=38, width=size, height=size)
    light = rt.PointLight((3, 5, 4), 1.0, constant=1.0, quadratic=0.0)
    return rt.Scene(
        camera, (*checker_floor(), sphere), (light,), ambient=0.2, background=(0.35, 0.45, 0.6)
    )


def main(size: int = 256, out: str | None = "fresnel_glass.png", depth: int = 6) -> dict:
    images = {
        k: np.asarray(rt.render(scene(k == "fresnel", size), depth=depth, spp=4))
        for k in ("constant", "fresnel")
    }
    if out is not None:
        rt.write_image(out, np.concatenate(list(images.values()), axis=1))
        print(out)
    return images


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("-o", "--out", default="fresnel_glass.png")
    args = parser.parse_args()
    main(args.size, args.out)
