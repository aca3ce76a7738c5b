"""Fit the positions of 30 spheres at once: 90 values, each of which moves edges.

Thirty diffuse spheres rest on a floor under a low point light, seen from above; the target is
rendered with them where they are, the fit starts with each moved up to 0.12 (a third of a
radius) along the floor. Their outlines and shadows move with them, which plain AD does not see
(docs/edges.md). `gradients="edges"` differentiates the renders' edges directly; the default,
`"auto"`, takes central differences of the image, two renders per value per step.

    python examples/fit_spheres.py [--size 64] [--spheres 30] [--gradients edges auto]
"""

import argparse
import time

import numpy as np

import raytrace_jax as rt

RADIUS = 0.35
MOVE = 0.12  # the start's largest move of a sphere along each axis of the floor
WITHIN = 1e-2  # the error the report times: every centre this close to its true place


def centres(spheres: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The true centres (spheres, 3), on a jittered grid of 6 columns on the floor y = 0, and
    the start's: each moved by up to MOVE in x and z."""
    rng = np.random.default_rng(seed)
    i = np.arange(spheres)
    jitter = rng.uniform(-0.2, 0.2, (2, spheres))
    true = np.stack([i % 6 - 2.5 + jitter[0], np.full(spheres, RADIUS), i // 6 - 2 + jitter[1]], 1)
    start = true + rng.uniform(-MOVE, MOVE, (spheres, 3)) * [1, 0, 1]
    return true, start


def scene(centres: np.ndarray, size: int = 64) -> rt.Scene:
    rng = np.random.default_rng(1)
    colours = rng.uniform(0.2, 0.9, (len(centres), 3))
    spheres = tuple(
        rt.Sphere(rt.Material(diffuse=c, ambient=0.3 * c), center=p, radius=RADIUS)
        for p, c in zip(centres, colours)
    )
    floor = rt.Square(
        rt.Material(diffuse=0.6, ambient=0.2),
        rt.rotate((1, 0, 0), -np.pi / 2) @ rt.scale(12, 12, 1),
    )
    camera = rt.Camera((0.3, 7, 2.5), look_at=(0, 0, 0), fov=50, width=size, height=size)
    light = rt.PointLight((6, 3.5, 2), 0.9, constant=1.0, quadratic=0.0)
    return rt.Scene(camera, (floor, *spheres), (light,), ambient=0.6, background=0.05)


def where(spheres: int) -> list[str]:
    return [f"objects[{k}].translation" for k in range(1, spheres + 1)]


def main(
    size: int = 64, spheres: int = 30, gradients: str = "edges", spp: int = 16, max_steps: int = 60
) -> tuple[rt.FitResult, np.ndarray]:
    """One fit; its result and the error |fitted - true| (spheres, 3) of every centre."""
    true, start = centres(spheres)
    target = rt.render(scene(true, size), depth=1, spp=spp)
    t0, steps = time.perf_counter(), []  # per step: (seconds since the call, max error)

    def record(step: rt.FitStep):
        fitted = np.stack([step.values[n] for n in where(spheres)])
        steps.append((time.perf_counter() - t0, np.abs(fitted - true).max()))

    result = rt.fit(
        scene(start, size),
        target,
        where(spheres),
        gradients=gradients,
        depth=1,
        spp=spp,
        max_steps=max_steps,
        progress=record,
    )
    error = np.abs(np.stack([result.values[n] for n in where(spheres)]) - true)
    within = next((k for k, (_, e) in enumerate(steps) if e < WITHIN), None)
    reached = "never" if within is None else f"after {within} steps ({steps[within][0]:.1f} s)"
    print(
        f"{size}x{size}, {spheres} spheres ({3 * spheres} values), gradients={gradients!r}: "
        f"{result.steps} steps, {result.seconds:.1f} s (first step {steps[0][0]:.1f} s); every "
        f"centre within {WITHIN:g}: {reached}; error |fitted - true| max {error.max():.1e}, "
        f"median {np.median(error):.1e} (start: max {np.abs(start - true).max():.2f}); loss "
        f"{result.losses[0]:.2e} -> {result.losses[-1]:.2e}"
    )
    return result, error


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--spheres", type=int, default=30)
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--max-steps", type=int, default=60)
    parser.add_argument(
        "--gradients", nargs="+", default=["edges", "auto"], choices=["edges", "auto", "plain"]
    )
    args = parser.parse_args()
    for mode in args.gradients:
        main(args.size, args.spheres, mode, args.spp, args.max_steps)
