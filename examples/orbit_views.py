"""Batch rendering: the showcase seen from a ring of cameras, as one program sharded over
every device, written as one contact sheet.

    python examples/orbit_views.py [--views 8] [--size 192] [-o orbit.png]

Only the camera differs between the scenes, so `render_batch` stacks the camera leaves and gives
the objects and lights whole to every view. With several devices (GPUs, or host CPUs with
XLA_FLAGS=--xla_force_host_platform_device_count=N) each renders its share of the views.
"""

import argparse
import math
import time

import equinox as eqx
import jax
import numpy as np
from showcase import showcase_scene

import raytrace_jax as rt


def orbit(scene: rt.Scene, views: int, radius: float = 6.0, height: float = 1.3) -> list[rt.Scene]:
    """The scene from `views` eyes on a circle around the y axis, all looking at the centre."""
    out = []
    for k in range(views):
        a = 2 * math.pi * k / views
        eye = np.array([radius * math.sin(a), height, radius * math.cos(a)])
        cam = scene.camera
        camera = rt.Camera(
            eye, look_at=(0.0, -0.2, -0.5), fov=cam.fov, width=cam.width, height=cam.height
        )
        out.append(eqx.tree_at(lambda s: s.camera, scene, camera))
    return out


def contact_sheet(images: np.ndarray, columns: int) -> np.ndarray:
    """(n, h, w, 3) images tiled row by row into one (rows * h, columns * w, 3) image."""
    n, h, w, c = images.shape
    rows = -(-n // columns)
    sheet = np.zeros((rows * h, columns * w, c), images.dtype)
    for k, image in enumerate(images):
        r, col = divmod(k, columns)
        sheet[r * h : (r + 1) * h, col * w : (col + 1) * w] = image
    return sheet


def main(views: int = 8, size: int = 192, out: str | None = "orbit.png", depth: int = 5):
    scenes = orbit(showcase_scene(size, size), views)
    t0 = time.perf_counter()
    images = np.asarray(rt.render_batch(scenes, depth=depth, devices=jax.devices()))
    seconds = time.perf_counter() - t0
    print(f"{views} views of {size}x{size} on {len(jax.devices())} device(s): {seconds:.2f} s")
    if out is not None:
        rt.write_image(out, contact_sheet(images, columns=min(views, 4)))
        print(out)
    return images


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--views", type=int, default=8)
    parser.add_argument("--size", type=int, default=192)
    parser.add_argument("-o", "--out", default="orbit.png")
    args = parser.parse_args()
    main(args.views, args.size, args.out)
