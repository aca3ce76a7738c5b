"""Repeated fits of one problem: what the second and later fits of a structure pay.

    python benchmarks/repeated_fits.py [--size 32] [--starts 3]

`rt.fit` compiles its solver step once per scene structure (the scene's values but the fitted
ones, the parameters, solver, mode and render options): a sweep over starts or targets, a test
suite, or a user fitting again pays the compile once. For the mirrors of examples/fit_mirror.py
(k_r and a light colour: plain AD) and the glass of examples/fit_glass.py (index and k_t: central
differences for the index), each from `--starts` starts (the example's first, then others), the
fit's wall time, its first step (compile included) and the parameter error (max |fitted - true|).
"""

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

import raytrace_jax as rt

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))
import fit_glass  # noqa: E402
import fit_mirror  # noqa: E402


def problems(size: int, starts: int):
    """name -> (target scene, start scenes, where, true values flattened, depth)."""
    kr = [fit_mirror.START["kr"], (0.5, 0.5), (0.9, 0.2), (0.3, 0.3)][:starts]
    glass = [fit_glass.START, (1.4, 0.6), (1.6, 0.9), (1.35, 0.7)][:starts]
    mirror_true = (*(0.7,) * 3, *(0.4,) * 3, *fit_mirror.TRUE["color"])
    return {
        "mirror": (
            fit_mirror.scene(**fit_mirror.TRUE, size=size),
            [fit_mirror.scene(k, fit_mirror.START["color"], size) for k in kr],
            fit_mirror.where,
            np.asarray(mirror_true),
            2,
        ),
        "glass": (
            fit_glass.scene(*fit_glass.TRUE, size),
            [fit_glass.scene(*s, size) for s in glass],
            fit_glass.where,
            np.asarray((fit_glass.TRUE[0], *(fit_glass.TRUE[1],) * 3)),
            2,
        ),
    }


def main(size: int, starts: int) -> None:
    print(f"{platform.processor() or platform.machine()}, {size}x{size}, float32")
    print("| problem | fit | steps | s | first step s | error |")
    print("|---|---|---|---|---|---|")
    for name, (true_scene, starts_, where, truth, depth) in problems(size, starts).items():
        target = rt.render(true_scene, depth=depth)
        for i, start in enumerate(starts_):
            times = []
            t0 = time.perf_counter()
            result = rt.fit(
                start,
                target,
                where,
                depth=depth,
                progress=lambda s: times.append(time.perf_counter() - t0),
            )
            flat = np.concatenate([np.ravel(v) for v in result.values.values()])
            print(
                f"| {name} | {i + 1} | {result.steps} | {result.seconds:.1f} | "
                f"{times[0]:.2f} | {np.max(np.abs(flat - truth)):.1e} |",
                flush=True,
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=32)
    parser.add_argument("--starts", type=int, default=3)
    args = parser.parse_args()
    main(args.size, args.starts)
