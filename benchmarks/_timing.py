"""Timing and memory helpers shared by the benchmarks (run as scripts from benchmarks/)."""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np


def seconds(fn):
    """`(result, seconds)` of one call of `fn()`, blocking on its result (JAX arrays and NumPy
    conversions alike)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t0


def median_seconds(fn, repeats: int = 3) -> float:
    """The median seconds of `repeats` calls of `fn()`."""
    return float(np.median([seconds(fn)[1] for _ in range(repeats)]))


def first_and_median(fn, repeats: int = 3):
    """`(result, first call s, median s of `repeats` later calls)` of `fn()`, blocking on results."""
    out, first = seconds(fn)
    return out, first, median_seconds(fn, repeats)


def variant_seconds(variants: dict, use, default, build, args: tuple, rounds: int) -> dict:
    """Each of `variants` (name: variant) made current by `use(variant)` and compiled by
    `build()`, `default` made current again after; then the programs' seconds on `args`, each
    after a warm-up call, in alternated rounds: name: [seconds per round]."""
    programs = {}
    for name, variant in variants.items():
        use(variant)
        programs[name] = build()
    use(default)
    times = {name: [] for name in programs}
    for _ in range(rounds):
        for name, program in programs.items():
            jax.block_until_ready(program(*args))
            start = time.perf_counter()
            jax.block_until_ready(program(*args))
            times[name].append(time.perf_counter() - start)
    return times


def compiled_mb(compiled) -> float:
    """XLA's compiled-buffer size of a program in MiB: arguments, outputs and temporaries."""
    m = compiled.memory_analysis()
    return (m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes) / 2**20


def child_json(code: str, args: list[str], tree: Path) -> dict:
    """The JSON that a fresh `python -c code *args` prints last, run on the checkout `tree`: its
    package first on the path, its folder the working directory."""
    path = os.pathsep.join(filter(None, [str(tree), os.environ.get("PYTHONPATH")]))
    env = dict(os.environ, PYTHONPATH=path)
    run = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, check=True,
        env=env, cwd=tree,
    )  # fmt: skip
    return json.loads(run.stdout.strip().splitlines()[-1])


def checkout(path: str) -> Path:
    """An `--against` argument: another checkout (`git worktree add TREE COMMIT`), resolved."""
    tree = Path(path).resolve()
    if not (tree / "raytrace_jax").is_dir():
        raise argparse.ArgumentTypeError(f"{path}: no raytrace_jax package in that folder")
    return tree
