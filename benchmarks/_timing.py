"""Timing and memory helpers shared by the benchmarks (run as scripts from benchmarks/)."""

import time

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


def compiled_mb(compiled) -> float:
    """XLA's compiled-buffer size of a program in MiB: arguments, outputs and temporaries."""
    m = compiled.memory_analysis()
    return (m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes) / 2**20
