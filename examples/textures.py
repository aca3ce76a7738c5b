"""Texture maps on every primitive kind, from an image this script writes: the diffuse colour
looked up (bilinearly) at each hit's uv. Textures are differentiable in their texels: a fit can
recover an image painted on a surface.

    python examples/textures.py [--size 320] [-o textures.png]
"""

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np

import raytrace_jax as rt


def grid_image(n: int = 64) -> np.ndarray:
    """A colour grid: hue varies with u, brightness with v, with dark lines every 8 texels."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(1, 0, n))  # row 0 is the top (v = 1)
    rgb = np.stack([u, 0.3 + 0.7 * v, 1 - u], axis=-1) * (0.4 + 0.6 * v[..., None])
    lines = np.arange(n) % 8 == 0
    rgb[lines, :] *= 0.2
    rgb[:, lines] *= 0.2
    return rgb.astype(np.float32)


def scene(texture: rt.Texture, size: int = 320) -> rt.Scene:
    m = rt.Material(diffuse=texture, ambient=0.1)
    objects = (
        rt.Square(m, rt.translate(-2.1, 0, 0) @ rt.scale(1.2)),
        rt.Sphere(m, rt.translate(-0.7, 0, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(0.6)),
        rt.Box(m, rt.translate(0.7, 0, 0) @ rt.rotate((1, 1, 0), 0.6) @ rt.scale(0.85)),
        rt.Cylinder(
            m,
            rt.translate(2.1, -0.55, 0)
            @ rt.rotate((1, 0, 0), -math.pi / 2)
            @ rt.scale(0.55, 0.55, 1.1),
        ),
    )
    camera = rt.Camera(
        (0, 0.4, 5), look_at=(0, 0, 0), fov=30, width=size, height=size // 3, aspect=3.0
    )
    light = rt.PointLight((1, 3, 5), 1.0, constant=1.0, quadratic=0.0)
    return rt.Scene(camera, objects, (light,), ambient=0.5, background=0.05)


def main(size: int = 320, out: str | None = "textures.png") -> np.ndarray:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "grid.png"
        rt.write_image(path, grid_image(), encoding="raw")  # written, then read as a user would
        texture = rt.Texture.read(path)
    image = np.asarray(rt.render(scene(texture, size), depth=0, spp=4))
    if out is not None:
        rt.write_image(out, image)
        print(out)
    return image


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=320)
    parser.add_argument("-o", "--out", default="textures.png")
    args = parser.parse_args()
    main(args.size, args.out)
