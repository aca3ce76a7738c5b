"""Dispersion: a white slit seen through a glass prism whose index follows Cauchy's equation
n = a + b / lambda^2: each wavelength is refracted by its own index, and the slit spreads into
a spectrum (16 wavelength samples mixed by the CIE colour matching functions).

    python examples/prism.py [--size 240] [-o prism.png]
"""

import argparse

import numpy as np
import trimesh

import raytrace_jax as rt

# a right-angle prism along y: its cross-section in (x, z)
SECTION = ((-0.7, 0.5), (0.7, 0.5), (0.7, -0.7))


def prism(material: rt.Material) -> rt.TriangleMesh:
    vertices = [(x, y, z) for y in (-1.0, 1.0) for x, z in SECTION]
    faces = [[0, 1, 2], [3, 5, 4], [0, 3, 4], [0, 4, 1], [1, 4, 5], [1, 5, 2], [2, 5, 3], [2, 3, 0]]
    mesh = trimesh.Trimesh(vertices, faces)
    mesh.fix_normals()  # outward: entering and leaving the glass are told by the normal
    return rt.TriangleMesh(mesh.vertices, mesh.faces, material=material)


def scene(size: int = 240, index=rt.Cauchy(1.40, 0.02)) -> rt.Scene:
    glass = prism(rt.Material(transmissive=1.0, index=index))
    slit = rt.Square(
        rt.Material(emissive=1.0),
        rt.translate(2.5, 0, -3) @ rt.rotate((0, 1, 0), -0.6) @ rt.scale(0.4, 4, 1),
    )
    camera = rt.Camera((0, 0, 4), look_at=(0, 0, 0), fov=20, width=size, height=size * 2 // 3)
    return rt.Scene(camera, (glass, slit), ())


def main(size: int = 240, out: str | None = "prism.png", wavelengths: int = 16) -> np.ndarray:
    image = np.asarray(rt.render(scene(size), depth=4, spp=4, wavelengths=wavelengths))
    if out is not None:
        rt.write_image(out, np.clip(1.5 * image, 0, 1))  # the spread light is dim: exposed 1.5x
        print(out)
    return image


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=240)
    parser.add_argument("-o", "--out", default="prism.png")
    args = parser.parse_args()
    main(args.size, args.out)
