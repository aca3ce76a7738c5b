"""What a new user waits for: the first, second and steady `rt.render` of the showcase or of
scene W (`scene_w.py`), each measured in a fresh process, with XLA's compile split into trace,
lowering and backend.

    python benchmarks/first_render.py [--scene showcase|w] [--sizes 64 512] [--processes 3]
                                      [--depth 5] [--against TREE]

The first render compiles the program at the default buffer (`_sizing.run_with_retry`; one
that overflows is grown inside the first call); later ones reuse it. The error figure beside
the times: the largest difference between the third render's image and the dense tree's
(`capacity=inf`, which drops no ray). Medians over the processes.

`--against TREE` runs the same processes on another checkout (`git worktree add TREE COMMIT`),
alternating with this one, so that both share the machine's load; its rows follow this tree's.
"""

import argparse
from pathlib import Path

import numpy as np
from _timing import checkout, child_json

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import collections, json, math, sys, time
t0 = time.perf_counter()
import jax, numpy as np
from jax import monitoring
import raytrace_jax as rt
from raytrace_jax._tracer import remembered_capacity
imported = time.perf_counter() - t0
events = collections.defaultdict(float)
monitoring.register_event_duration_secs_listener(
    lambda name, s, **kw: events.__setitem__(name, events[name] + s)
)
size, depth, which = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
if which == "w":
    sys.path.insert(0, sys.argv[4])
    from scene_w import scene_w
    scene = scene_w(size)
else:
    scene = rt.showcase_scene(size, size)
out = {"import": imported}
for call in ("first", "second", "third"):
    events.clear()
    t = time.perf_counter()
    image = np.asarray(rt.render(scene, depth=depth))
    out[call] = time.perf_counter() - t
    for stage in ("jaxpr_trace", "jaxpr_to_mlir_module", "backend_compile"):
        out[f"{call} {stage}"] = events[f"/jax/core/compile/{stage}_duration"]
out["capacity"] = remembered_capacity(scene, depth=depth)
dense = np.asarray(rt.render(scene, depth=depth, capacity=math.inf))
out["error"] = float(np.abs(image - dense).max())
print(json.dumps(out))
"""


def measure(size: int, depth: int, scene: str, tree: Path = ROOT) -> dict:
    """One fresh process's figures (seconds; see CHILD) on the checkout `tree`."""
    return child_json(CHILD, [str(size), str(depth), scene, str(tree / "benchmarks")], tree)


def main(sizes, processes: int, depth: int, scene: str, against: Path | None = None):
    import jax

    trees = {"": ROOT} | ({f"{against} ": against} if against else {})
    name = {"showcase": "showcase", "w": "scene W"}[scene]
    print(
        f"{name}, depth {depth}, float32, {jax.devices()[0].device_kind}, {processes} processes\n"
    )
    print(
        "| size | call | wall s | trace s | lowering s | backend compile s |\n"
        "|---|---|---|---|---|---|"
    )
    for size in sizes:
        runs = {label: [] for label in trees}
        for _ in range(processes):  # alternated, so that the trees share the machine's load
            for label, tree in trees.items():
                runs[label].append(measure(size, depth, scene, tree))
        for label, rs in runs.items():
            _rows(size, label, rs)


def _rows(size: int, label: str, runs: list[dict]) -> None:
    """The table's rows of one size on one tree (`label` before each call's name)."""
    med = lambda key: float(np.median([r[key] for r in runs]))
    for call in ("first", "second", "third"):
        stages = [
            med(f"{call} {s}") for s in ("jaxpr_trace", "jaxpr_to_mlir_module", "backend_compile")
        ]
        print(
            f"| {size} | {label}{call} | {med(call):.2f} | "
            + " | ".join(f"{s:.2f}" for s in stages)
            + " |"
        )
    capacity = runs[0]["capacity"]
    error = max(r["error"] for r in runs)
    print(
        f"| {size} | {label}import raytrace_jax | {med('import'):.2f} | | | |\n"
        f"\n{label}{size}x{size}: remembered capacity {capacity:.4f}; max |third - dense tree| "
        f"{error:.1e}; each process's wall times: "
        + ", ".join(f"{r['first']:.2f}/{r['second']:.2f}" for r in runs)
        + "\n",
        flush=True,
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 512])
    parser.add_argument("--processes", type=int, default=3)
    parser.add_argument("--depth", type=int, default=None, help="5 (showcase), 4 (scene W)")
    parser.add_argument("--scene", choices=["showcase", "w"], default="showcase")
    parser.add_argument("--against", type=checkout, default=None, help="another checkout")
    args = parser.parse_args()
    depth = args.depth if args.depth is not None else {"showcase": 5, "w": 4}[args.scene]
    main(args.sizes, args.processes, depth, args.scene, args.against)
