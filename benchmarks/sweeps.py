"""An eager sweep over values, as a researcher first writes it: `rt.render` of the README's scene,
then the same scene again, then values set with `eqx.tree_at` as plain Python numbers (the
glass's index, its k_t, the light's position), and `render_batch` of a list twice. Each call's
seconds and whether it compiled (JAX's compile events counted around it), in one process.

    python benchmarks/sweeps.py [--size 128] [--values 10]

The error figure beside the times: the largest difference between each value's image and a
render of a scene built with that value by the constructors (the same program must give the
same image).
"""

import argparse
import time

import equinox as eqx
import jax
import numpy as np
from jax import monitoring

import raytrace_jax as rt

COMPILES = [0]
monitoring.register_event_duration_secs_listener(
    lambda event, _, **kw: (
        COMPILES.__setitem__(0, COMPILES[0] + 1)
        if event == "/jax/core/compile/backend_compile_duration"
        else None
    )
)


def readme_scene(size: int, index=1.5, kt=0.9, light=(3.0, 4.0, 3.0)) -> rt.Scene:
    glass = rt.Material(transmissive=kt, reflective=0.1, specular=0.8, shininess=200, index=index)
    floor = rt.Material(diffuse=(0.8, 0.7, 0.6), ambient=(0.8, 0.7, 0.6))
    return rt.Scene(
        rt.Camera((0, 1, 5), look_at=(0, 0, 0), fov=45, width=size, height=size),
        objects=(
            rt.Sphere(glass, center=(0, 0, 0), radius=1),
            rt.Box(floor, center=(0, -1.1, 0), size=(8, 0.2, 8)),
        ),
        lights=(rt.PointLight(light, 1.0, constant=1.0, quadratic=0.01),),
        ambient=0.1,
        background=(0.3, 0.4, 0.6),
    )


def timed(fn):
    """(result, seconds, programs compiled) of fn()."""
    before, t0 = COMPILES[0], time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t0, COMPILES[0] - before


def main(size: int, values: int) -> None:
    scene = readme_scene(size)
    print(f"README scene {size}x{size}, depth 5, {jax.devices()[0].platform}")
    for label in ("first render", "second render", "third render"):
        _, seconds, compiled = timed(lambda: rt.render(scene))
        print(f"  {label:32s} {seconds:7.3f} s  compiles {compiled}")
    sweeps = {
        "index": (lambda s: s.objects[0].material.index, np.linspace(1.2, 1.8, values), "index"),
        "k_t": (lambda s: s.objects[0].material.transmissive, np.linspace(0.3, 0.9, values), "kt"),
        "light x": (lambda s: s.lights[0].position, np.linspace(1.0, 4.0, values), "light"),
    }
    for name, (where, grid, field) in sweeps.items():
        times, compiles, error = [], 0, 0.0
        for value in grid:
            value = float(value)
            new = (value, 4.0, 3.0) if field == "light" else value
            image, seconds, compiled = timed(lambda: rt.render(eqx.tree_at(where, scene, new)))
            built = rt.render(readme_scene(size, **{field: new}))
            error = max(error, float(np.abs(np.asarray(image) - np.asarray(built)).max()))
            times.append(seconds)
            compiles += compiled
        print(
            f"  sweep of {values} {name:8s} values: median {np.median(times):.3f} s, "
            f"max {max(times):.3f} s, compiles {compiles}, max |image - constructed| {error:.1e}"
        )
    batch = [eqx.tree_at(lambda s: s.objects[0].material.index, scene, x) for x in (1.3, 1.5)]
    for label in ("render_batch of a list", "render_batch again"):
        _, seconds, compiled = timed(lambda: rt.render_batch(batch))
        print(f"  {label:32s} {seconds:7.3f} s  compiles {compiled}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--values", type=int, default=10)
    args = parser.parse_args()
    main(args.size, args.values)
