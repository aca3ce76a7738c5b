"""Timing and memory helpers shared by the benchmarks (run as scripts from benchmarks/)."""

import time

import jax
import numpy as np


def first_and_median(fn, repeats: int = 3):
    """`(result, first call s, median s of `repeats` later calls)` of `fn()`, blocking on results."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    return out, first, float(np.median(runs))


def compiled_mb(compiled) -> float:
    """XLA's compiled-buffer size of a program in MiB: arguments, outputs and temporaries."""
    m = compiled.memory_analysis()
    return (m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes) / 2**20
