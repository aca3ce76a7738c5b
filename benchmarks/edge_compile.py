"""What the edge-aware gradient costs to compile: `jax.jit(jax.grad(loss))` of benchmarks/edges.py's
glass sphere before a checkered wall (the index; float64, depth 2), each setting in a fresh
process, split into trace + lowering and XLA's backend compile, with the StableHLO size, the
median of 3 later calls and the gradient's value (the error figure: equal values, equal maths).

    python benchmarks/edge_compile.py [--size 16] [--settings 16 16,1] [--against TREE] [--processes 2]

`--against TREE` runs the same children on another checkout (`git worktree add TREE COMMIT`),
alternating with this one, so that both columns share the machine's load.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from _timing import checkout, child_json

HERE = Path(__file__).resolve().parent

CHILD = r"""
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
import raytrace_jax as rt
sys.path.insert(0, sys.argv[3])
from edges import glass, setting
from _timing import first_and_median
size, edges = int(sys.argv[1]), setting(sys.argv[2])
ramp = jnp.asarray(np.broadcast_to((np.arange(size) / size)[None, :, None], (size, size, 3)))
p0 = jnp.asarray([0.1, 1.5])
scene = lambda v: glass(p0.at[1].set(v), size)
rt.render(scene(1.5), depth=2)  # sizes the ray buffer, as a user's first render does
loss = lambda v: jnp.sum(rt.render(scene(v), depth=2, gradients=edges) * ramp)
t0 = time.perf_counter()
lowered = jax.jit(jax.grad(loss)).lower(jnp.asarray(1.5))
t1 = time.perf_counter()
compiled = lowered.compile()
t2 = time.perf_counter()
value, _, run = first_and_median(lambda: compiled(jnp.asarray(1.5)))
ops = sum(line.strip().startswith("%") for line in lowered.as_text().splitlines())
out = dict(trace=t1 - t0, compile=t2 - t1, run=run, ops=ops, value=float(value))
print(json.dumps(out))
"""


def measure(tree: Path, size: int, text: str) -> dict:
    """One fresh process's figures on the checkout `tree` (see CHILD)."""
    return child_json(CHILD, [str(size), text, str(tree / "benchmarks")], tree)


def main(size: int, settings: list[str], against: Path | None, processes: int):
    trees = {"this tree": HERE.parent} | ({f"{against}": against} if against else {})
    print(f"glass sphere, {size}x{size}, depth 2, float64, d/d(index), {processes} processes\n")
    print("| setting | tree | trace s | compile s | StableHLO ops | later call s | value |")
    print("|---|---|---|---|---|---|---|")
    for text in settings:
        runs = {name: [] for name in trees}
        for _ in range(processes):  # alternated, so both trees share the load
            for name, tree in trees.items():
                runs[name].append(measure(tree, size, text))
        for name, rs in runs.items():
            med = lambda key, rs=rs: float(np.median([r[key] for r in rs]))
            spread = lambda key, rs=rs: " / ".join(f"{r[key]:.1f}" for r in rs)
            print(
                f"| {text} | {name} | {spread('trace')} | {spread('compile')} | {rs[0]['ops']} "
                f"| {med('run'):.2f} | {rs[0]['value']:.6g} |",
                flush=True,
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=16)
    parser.add_argument("--settings", nargs="+", default=["16", "16,1"])
    parser.add_argument("--against", type=checkout, default=None)
    parser.add_argument("--processes", type=int, default=2)
    args = parser.parse_args()
    t = time.perf_counter()
    main(args.size, args.settings, args.against, args.processes)
    print(f"\n({time.perf_counter() - t:.0f} s)")
