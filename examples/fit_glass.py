"""Fit the index of refraction and k_t of a glass sphere in front of a checkered square.

The target is rendered at index 1.52, k_t 0.8; the fit starts at 1.3, 0.5. The index moves the
checker's edges seen through the sphere, which plain AD does not see (docs/edges.md): `rt.fit`
gives it central differences of the image, and k_t plain AD.

    python examples/fit_glass.py [--size 64] [--target target.exr]
"""

import argparse
import time

import raytrace_jax as rt

TRUE, START = (1.52, 0.8), (1.3, 0.5)


def scene(index: float, transmissive: float, size: int = 64) -> rt.Scene:
    glass = rt.Sphere(
        rt.Material(
            diffuse=0.05, specular=0.3, shininess=40, transmissive=transmissive, index=index
        ),
        radius=0.6,
    )
    checker = tuple(  # 4 x 4 tiles, turned so that no edge runs along the pixel grid
        rt.Square(
            rt.Material(diffuse=0.3, ambient=0.1 + 0.6 * ((i + j) % 2)),
            rt.translate(0.2, 0.1, 0)
            @ rt.rotate((0, 0, 1), 0.3)
            @ rt.translate(i - 1.5, j - 1.5, -1.5),
        )
        for i in range(4)
        for j in range(4)
    )
    camera = rt.Camera((0, 0, 3), look_at=(0, 0, 0), fov=40, width=size, height=size)
    light = rt.PointLight((2, 3, 4), 1.0)
    return rt.Scene(camera, (glass, *checker), (light,), ambient=1.0, background=0.1)


def where(s: rt.Scene):
    return s.objects[0].material.index, s.objects[0].material.transmissive


def main(size: int = 64, target_file: str | None = None, depth: int = 2) -> rt.FitResult:
    target = rt.render(scene(*TRUE, size), depth=depth)
    if target_file:  # a target read from a file, as a user's would be (EXR: linear, as stored)
        rt.write_image(target_file, target, encoding="raw")
        target = target_file
    t0 = time.perf_counter()
    result = rt.fit(scene(*START, size), target, where, depth=depth)
    index = float(result.values["objects[0].material.index"])
    kt = result.values["objects[0].material.transmissive"]
    error = max(abs(index - TRUE[0]), float(abs(kt - TRUE[1]).max()))
    print(
        f"{size}x{size}: index {index:.5f} (true {TRUE[0]}), k_t {kt.round(5).tolist()} (true "
        f"{TRUE[1]}); error {error:.1e}; {result.steps} steps, {time.perf_counter() - t0:.1f} s\n"
        f"{result.message}"
    )
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--target", default=None, help="write the target here and fit to the file")
    args = parser.parse_args()
    main(args.size, args.target)
