"""Library, CLI and XLA's default emitters side by side: steady-state render times in one run.

    python benchmarks/xla_cpu_flags.py
    python benchmarks/xla_cpu_flags.py --gradient [--rounds 3]

Three configurations, each in its own process (XLA_FLAGS is read when the backend starts):
- `library`: a script that imports raytrace_jax with no XLA_FLAGS set (the import selects
  XLA:CPU's classic fusion emitters, as the CLI does);
- `CLI`: `raytrace-jax render SCENE --time 5` (its printed median);
- `XLA default emitters`: the library with XLA_FLAGS=--xla_cpu_use_fusion_emitters=true, XLA's
  default, which the import leaves as it is when the flag is set.
Scenes: examples/scenes/showcase.ray at 512x512 and examples/scenes/mesh_and_quadrics.ray at
256x256, depth 5. Prints the median of 5 renders after a warm-up and the largest difference of
each image from the library's.

`--gradient`: the showcase at 256x256, depth 5: the forward render and the gradient of a squared
image loss in every float leaf, jitted, medians of 7 alternated calls in one process, under the
library's flags and with YNNPACK's reductions on (`--xla_cpu_experimental_ynn_fusion_type=reduce`,
XLA's choice without the library's flag), the two configurations' processes alternated `--rounds`
times; prints each process's medians, the gradient's ratio between the configurations per
round and the largest difference of the gradients.
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = {"showcase.ray": 512, "glass_slab.ray": 512, "mesh_and_quadrics.ray": 256}
CHILD = r"""
import sys, time, numpy as np, jax
import raytrace_jax as rt
path, width, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
scene = rt.load_scene(path, width=width)
image = jax.block_until_ready(rt.render(scene, depth=5))
runs = []
for _ in range(5):
    t0 = time.perf_counter()
    jax.block_until_ready(rt.render(scene, depth=5))
    runs.append(time.perf_counter() - t0)
np.save(out, np.asarray(image))
print(f"{np.median(runs):.4f}")
"""


def _env(flags: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    return env if flags is None else env | {"XLA_FLAGS": flags}


def library(path: Path, width: int, out: str, flags: str | None) -> float:
    result = subprocess.run(
        [sys.executable, "-c", CHILD, str(path), str(width), out],
        env=_env(flags),
        capture_output=True,
        text=True,
        check=True,
    )
    return float(result.stdout.split()[-1])


def cli(path: Path, width: int, out: str) -> float:
    script = Path(sys.executable).with_name("raytrace-jax")
    cmd = [str(script), "render", str(path), "-o", out, "--width", str(width), "--time", "5"]
    result = subprocess.run(cmd, env=_env(None), capture_output=True, text=True, check=True)
    return float(re.search(r"median of 5 more ([\d.]+) s", result.stdout).group(1))


GRADIENT_CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import jax, numpy as np
import raytrace_jax as rt
from gradients import squared_error
params, forward, loss = squared_error(rt.showcase_scene(256, 256), 5)
forward, gradient = jax.jit(forward), jax.jit(jax.grad(loss))
g = jax.block_until_ready(gradient(params))
jax.block_until_ready(forward(params))
runs = ([], [])
for _ in range(7):
    for f, times in zip((forward, gradient), runs):
        t0 = time.perf_counter()
        jax.block_until_ready(f(params))
        times.append(time.perf_counter() - t0)
np.save(sys.argv[2], np.concatenate([np.ravel(x) for x in jax.tree.leaves(g)]))
print(f"{np.median(runs[0]):.4f} {np.median(runs[1]):.4f}")
"""
YNN_REDUCTIONS = "--xla_cpu_experimental_ynn_fusion_type=reduce"


def gradient_rounds(rounds: int) -> None:
    """`--gradient`: see the module docstring."""
    print("| round | library: forward s, gradient s | YNNPACK reductions: forward s, gradient s "
          "| gradient, YNNPACK / library | max gradient diff (relative) |")  # fmt: skip
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            out = {}
            for name, flags in (("library", None), ("ynn", YNN_REDUCTIONS)):
                result = subprocess.run(
                    [sys.executable, "-c", GRADIENT_CHILD, str(ROOT / "benchmarks"),
                     f"{tmp}/{name}.npy"],
                    env=_env(flags), capture_output=True, text=True, check=True,
                )  # fmt: skip
                out[name] = [float(x) for x in result.stdout.split()[-2:]]
            a, b = np.load(f"{tmp}/library.npy"), np.load(f"{tmp}/ynn.npy")
            diff = np.abs(a - b).max() / np.abs(a).max()
            (f1, g1), (f2, g2) = out["library"], out["ynn"]
            print(f"| {r + 1} | {f1:.3f}, {g1:.3f} | {f2:.3f}, {g2:.3f} | {g2 / g1:.2f}x | "
                  f"{diff:.1e} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    import raytrace_jax as rt

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gradient", action="store_true")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    if args.gradient:
        gradient_rounds(args.rounds)
        sys.exit()

    print("| scene | library s | CLI s | XLA default emitters s | default / library | max diff |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, width in SCENES.items():
            path = ROOT / "examples" / "scenes" / name
            lib = library(path, width, f"{tmp}/lib.npy", None)
            slow = library(path, width, f"{tmp}/slow.npy", "--xla_cpu_use_fusion_emitters=true")
            fast_cli = cli(path, width, f"{tmp}/cli.exr")
            a = np.load(f"{tmp}/lib.npy")
            diff = max(
                np.abs(a - np.load(f"{tmp}/slow.npy")).max(),
                np.abs(a - rt.read_image(f"{tmp}/cli.exr")).max(),
            )
            print(
                f"| {name} {width}x{width} | {lib:.3f} | {fast_cli:.3f} | {slow:.3f} | "
                f"{slow / lib:.2f} | {diff:.1e} |"
            )
