"""Lights beyond the point light: a hard shadow, the penumbra of a rectangle and of a sphere
light (deterministic stratified samples, so the image and its gradients are reproducible), and
a spot light's cone.

    python examples/soft_shadows.py [--size 160] [-o soft_shadows.png]
"""

import argparse
import math

import numpy as np

import raytrace_jax as rt

LIGHTS = {
    "point": rt.PointLight((0.5, 3, 0.5), 12.0),
    "rectangle": rt.RectLight((-0.25, 3, -0.25), (1.5, 0, 0), (0, 0, 1.5), 12.0, samples=64),
    "sphere": rt.SphereLight((0.5, 3, 0.5), 0.6, 12.0, samples=128),
    "spot": rt.SpotLight((0.5, 3, 0.5), (-0.2, -1, -0.2), 12.0, angle=28, blend=0.3),
}


def scene(light, size: int = 160) -> rt.Scene:
    floor = rt.Square(
        rt.Material(diffuse=0.8),
        rt.translate(0, -1, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(12),
    )
    ball = rt.Sphere(
        rt.Material(diffuse=(0.8, 0.25, 0.2), specular=0.3, shininess=30),
        center=(0, -0.4, 0),
        radius=0.6,
    )
    camera = rt.Camera((0, 1.6, 3.8), look_at=(0, -0.6, 0), fov=40, width=size, height=size)
    return rt.Scene(camera, (floor, ball), (light,), ambient=0.05)


def main(size: int = 160, out: str | None = "soft_shadows.png") -> dict:
    images = {k: np.asarray(rt.render(scene(light, size), depth=0)) for k, light in LIGHTS.items()}
    if out is not None:
        rt.write_image(out, np.concatenate(list(images.values()), axis=1))
        print(out)
    return images


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=160)
    parser.add_argument("-o", "--out", default="soft_shadows.png")
    args = parser.parse_args()
    main(args.size, args.out)
