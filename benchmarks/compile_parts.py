"""What the gradient's compile is made of: the trace-and-lowering and the XLA compile of the
forward render, its gradient and their parts, one program at a time.

    python benchmarks/compile_parts.py [--scene showcase|w] [--size 512] [--rounds 2]

Five programs of one scene, each `jax.jit(f).lower(params)` then `.compile()` on a fresh
function (no cache reuse), params the scene's float leaves, after one eager render has sized
the ray buffer (as a user's first call does):
- forward: `rt.render` (the search and the replay in one program);
- gradient: `jax.grad` of a squared-error loss of that render (`gradients.squared_error`);
- search: `rt.search` alone (integers, no gradient);
- replay: `rt.replay` along a kept search (the paths are constants);
- replay gradient: the gradient of the loss of that replay (its forward, the checkpointed
  recompute of each level and the transpose).
The gradient's program holds the search and the replay's gradient, so its compile is about the
sum of theirs. Each round compiles all five; the table gives the medians over rounds, and the
error figure beside them is the largest difference between the forward render's image and the
replay's (the same values by two programs).
"""

import argparse
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from gradients import SCENES, squared_error  # noqa: E402

import raytrace_jax as rt  # noqa: E402


def programs(scene: rt.Scene, depth: int) -> tuple[dict, object]:
    """The five functions of the module docstring, by name, and the params they take."""
    params, forward, loss = squared_error(scene, depth)
    paths = rt.search(scene, depth=depth)
    _, replay, replay_loss = squared_error(scene, depth, paths)
    static = eqx.partition(scene, eqx.is_inexact_array)[1]
    functions = {
        "forward": forward,
        "gradient": lambda p: jax.grad(loss)(p),
        "search": lambda p: rt.search(eqx.combine(p, static), depth=depth),
        "replay": replay,
        "replay gradient": lambda p: jax.grad(replay_loss)(p),
    }
    return functions, params


def compile_seconds(fn, params) -> tuple[float, float]:
    """(trace and lowering s, XLA compile s) of a fresh `jax.jit(fn)` at `params`."""
    t0 = time.perf_counter()
    lowered = jax.jit(lambda p: fn(p)).lower(params)
    t1 = time.perf_counter()
    lowered.compile()
    return t1 - t0, time.perf_counter() - t1


def main(scene_name: str, size: int, rounds: int) -> None:
    depth = 5 if scene_name == "showcase" else 4
    scene = SCENES[scene_name](size)
    functions, params = programs(scene, depth)
    times = {name: [] for name in functions}
    for _ in range(rounds):
        for name, fn in functions.items():
            times[name].append(compile_seconds(fn, params))
    error = float(jnp.max(jnp.abs(functions["forward"](params) - functions["replay"](params))))
    print(f"{jax.devices()[0].device_kind}; {scene_name}, {size}x{size}, depth {depth}, float32")
    print(f"{rounds} rounds, medians; max |forward - replay| {error:.1e}\n")
    print("| program | trace and lowering s | XLA compile s | compile / forward's |")
    print("|---|---|---|---|")
    med = {name: np.median(np.asarray(t), axis=0) for name, t in times.items()}
    for name, (lowering, compile_s) in med.items():
        print(
            f"| {name} | {lowering:.2f} | {compile_s:.2f} | {compile_s / med['forward'][1]:.2f}x |"
        )
    parts = med["search"][1] + med["replay gradient"][1]
    print(f"\nsearch + replay gradient: {parts:.2f} s (the gradient's {med['gradient'][1]:.2f} s)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=sorted(SCENES), default="showcase")
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    main(args.scene, args.size, args.rounds)
