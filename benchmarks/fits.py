"""Fits: steps, wall time and parameter error of each solver and gradient mode, with a plot.

Problems (float32, this machine): the glass sphere of examples/fit_glass.py (index 1.52 and k_t
0.8 from 1.3 and 0.5: the index moves edges) and the mirrors of examples/fit_mirror.py (two k_r
and a light colour, all shading). Solvers: Levenberg-Marquardt, Gauss-Newton, Dogleg, BFGS and
gradient descent (`--solvers` picks some); gradients: plain AD and the default (central
differences for values that move edges). Each fit reports its steps, wall time (compiles
included, and apart: the first step), the parameter error (max |fitted - true|) and the step
where it first fell below 1e-3.

    python benchmarks/fits.py [--size 32] [--out docs/fits.png] [--solvers dogleg ...]
        [--modes plain auto edges]
"""

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import optimistix as optx

import raytrace_jax as rt

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))
import fit_glass  # noqa: E402
import fit_mirror  # noqa: E402
from _plot import pyplot  # noqa: E402

from raytrace_jax._dogleg import StableDogleg  # noqa: E402

SOLVERS = {
    "levenberg-marquardt": lambda: optx.LevenbergMarquardt(rtol=1e-6, atol=1e-8),
    "gauss-newton": lambda: optx.GaussNewton(rtol=1e-6, atol=1e-8),
    "dogleg": lambda: StableDogleg(rtol=1e-6, atol=1e-8),  # as `rt.fit(solver="dogleg")` builds it
    "bfgs": lambda: optx.BFGS(rtol=1e-6, atol=1e-8),
    "gradient-descent": lambda: optx.GradientDescent(learning_rate=1.0, rtol=1e-6, atol=1e-8),
}


def problems(size: int):
    glass_true = (fit_glass.TRUE[0], *(fit_glass.TRUE[1],) * 3)
    mirror_true = (
        *(fit_mirror.TRUE["kr"][0],) * 3,
        *(fit_mirror.TRUE["kr"][1],) * 3,
        *fit_mirror.TRUE["color"],
    )
    return {
        "glass": (
            fit_glass.scene(*fit_glass.TRUE, size),
            fit_glass.scene(*fit_glass.START, size),
            fit_glass.where,
            glass_true,
            2,
        ),
        "mirror": (
            fit_mirror.scene(**fit_mirror.TRUE, size=size),
            fit_mirror.scene(**fit_mirror.START, size=size),
            fit_mirror.where,
            mirror_true,
            2,
        ),
    }


def run(true_scene, start, where, truth, depth, solver, gradients, max_steps):
    target = rt.render(true_scene, depth=depth)
    errors, times = [], []
    t0 = time.perf_counter()

    def record(step):
        flat = np.concatenate([np.ravel(v) for v in step.values.values()])
        errors.append(float(np.max(np.abs(flat - truth))))
        times.append(time.perf_counter() - t0)

    result = rt.fit(
        start,
        target,
        where,
        solver=SOLVERS[solver](),
        gradients=gradients,
        depth=depth,
        max_steps=max_steps,
        progress=record,
    )
    flat = np.concatenate([np.ravel(v) for v in result.values.values()])
    reached = next((i + 1 for i, e in enumerate(errors) if e < 1e-3), None)
    return dict(
        steps=result.steps,
        seconds=result.seconds,
        first=times[0] if times else 0.0,
        error=float(np.max(np.abs(flat - truth))),
        reached=reached,
        at=times[reached - 1] if reached else None,
        converged=result.converged,
        errors=errors,
        times=times,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=32)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--out", default="docs/fits.png")
    parser.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=list(SOLVERS))
    parser.add_argument(
        "--modes", nargs="+", default=["plain", "auto"], choices=["plain", "auto", "edges"],
        help="gradient modes of the glass problem (the mirrors, all shading: plain only)",
    )  # fmt: skip
    args = parser.parse_args()
    print(f"{platform.processor() or platform.machine()}, {args.size}x{args.size}, float32")
    print(
        "| problem | solver | gradients | steps | s (first step) | error | steps to 1e-3 (s) | verdict |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for name, (true_scene, start, where, truth, depth) in problems(args.size).items():
        modes = args.modes if name == "glass" else ("plain",)
        for solver in args.solvers:
            for mode in modes:
                try:
                    r = run(
                        true_scene, start, where, np.asarray(truth), depth, solver, mode,
                        args.max_steps,
                    )  # fmt: skip
                except Exception as error:  # a solver that fails is a row of the table too
                    lines = str(error).strip().splitlines()
                    message = next((m for m in lines if " must " in m), lines[0])[-80:]
                    print(f"| {name} | {solver} | {mode} | failed: {message} | | | | |", flush=True)
                    continue
                rows.append((name, solver, mode, r))
                reach = f"{r['reached']} ({r['at']:.1f})" if r["reached"] else "never"
                print(
                    f"| {name} | {solver} | {mode} | {r['steps']} | {r['seconds']:.1f} ({r['first']:.1f}) | "
                    f"{r['error']:.1e} | {reach} | {'converged' if r['converged'] else 'not converged'} |",
                    flush=True,
                )
    if args.out:
        plt = pyplot()

        fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
        colour = {s: f"C{i}" for i, s in enumerate(SOLVERS)}  # a colour per solver
        style = {"plain": ":", "auto": "-", "edges": "--"}  # a line style per gradient mode
        for ax, problem in zip(axes, ("glass", "mirror")):
            for name, solver, mode, r in rows:
                if name == problem and r["times"]:
                    t = np.asarray(r["times"]) - r["times"][0]
                    ax.loglog(
                        np.maximum(t, 1e-3),  # the first step at 1 ms: the axis is logarithmic
                        np.maximum(r["errors"], 1e-7),
                        label=f"{solver}, {mode}",
                        color=colour[solver],
                        ls=style[mode],
                    )
            ax.axhline(1e-3, color="k", lw=0.5)
            ax.set(
                title=f"{problem} ({args.size}x{args.size})",
                xlabel="seconds after the first step (the first at 1e-3)",
                ylabel="parameter error",
            )
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.out, dpi=110)
        print(f"-> {args.out}")


if __name__ == "__main__":
    main()
