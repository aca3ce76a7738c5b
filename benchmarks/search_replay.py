"""The two passes of a render, and the default ray buffer against the best fixed one.

    python benchmarks/search_replay.py [--size 256] [--out benchmarks/out]

1. Default `capacity` against fixed ones: steady time (median of 3 after the first call) of
   `rt.render` per scene (showcase, glass slab, mesh and quadrics at half size), float32, depth 5,
   with the largest difference from the default image. An explicit capacity that overflows is
   retried (doubled) on every call, so its time includes the retries.
2. Time per level, from the difference of consecutive depths (showcase): the search, the replay's
   forward pass, and its backward pass (gradient of a squared-error loss with respect to every
   float leaf, minus the forward), each jitted alone at the capacity the default render used.
   Writes search_replay.png.
"""

import argparse
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _plot import pyplot  # noqa: E402
from _timing import first_and_median  # noqa: E402

import raytrace_jax as rt  # noqa: E402
from raytrace_jax import _programs, _sizing  # noqa: E402
from raytrace_jax._scene import Features  # noqa: E402
from raytrace_jax._tracer import remembered_capacity  # noqa: E402

CAPACITIES = (0.25, 0.5, 1.0, 2.0)


def capacities(name: str, scene: rt.Scene):
    """Rows of part 1 for one scene."""
    _sizing.needed_capacity.clear()
    default, _, t_default = first_and_median(lambda: rt.render(scene))
    chosen = remembered_capacity(scene)
    rows = [(f"default (chose {chosen:g})", t_default, 0.0)]
    for c in CAPACITIES:
        image, _, t = first_and_median(lambda c=c: rt.render(scene, capacity=c))
        rows.append((f"capacity={c:g}", t, float(np.abs(np.asarray(image - default)).max())))
    best = min(t for _, t, _ in rows[1:])
    for label, t, err in rows:
        print(f"| {name} | {label} | {t:.3f} | {t / best:.2f} | {err:.1e} |", flush=True)


def per_depth(scene: rt.Scene, depth: int, capacity: float) -> tuple[float, float, float]:
    """Steady seconds of the search, the replay, and the replay's gradient at `depth`."""
    options = _programs.trace_options(
        Features.of(scene), rt.RenderOptions(depth=depth, capacity=capacity)
    )
    search = jax.jit(lambda s: _programs.search_image(s, options, 1))
    record, _, t_search = first_and_median(lambda: search(scene))
    params, static = eqx.partition(scene, eqx.is_inexact_array)
    replay = jax.jit(lambda p: _programs.replay_image(eqx.combine(p, static), record, options, 1))
    image, _, t_replay = first_and_median(lambda: replay(params))
    loss = lambda p: jnp.sum(
        (_programs.replay_image(eqx.combine(p, static), record, options, 1) - 0.9 * image) ** 2
    )
    grad = jax.jit(jax.grad(loss))
    _, _, t_grad = first_and_median(lambda: grad(params))
    return t_search, t_replay, t_grad


def levels(scene: rt.Scene, out: Path, max_depth: int = 5):
    _sizing.needed_capacity.clear()
    rt.render(scene, depth=max_depth)
    capacity = remembered_capacity(scene, depth=max_depth)
    totals = np.array([per_depth(scene, d, capacity) for d in range(max_depth + 1)])
    per_level = np.diff(totals, axis=0, prepend=0.0)
    print("| level | search s | replay forward s | replay backward s |")
    print("|---|---|---|---|")
    for level, (s, f, g) in enumerate(per_level):
        print(f"| {level} | {s:.3f} | {f:.3f} | {g - f:.3f} |")
    s, f, g = totals[-1]
    print(f"| all (depth {max_depth}) | {s:.3f} | {f:.3f} | {g - f:.3f} |")
    print(
        f"gradient (search + replay gradient) / forward (search + replay): {(s + g) / (s + f):.2f}"
    )
    plot(per_level, out / "search_replay.png", capacity)


def plot(per_level, path: Path, capacity: float):
    plt = pyplot()

    x = np.arange(per_level.shape[0])
    search, forward, backward = per_level[:, 0], per_level[:, 1], per_level[:, 2] - per_level[:, 1]
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    ax.bar(x, search, 0.6, label="search (no gradient)")
    ax.bar(x, forward, 0.6, bottom=search, label="replay, forward")
    ax.bar(x, backward, 0.6, bottom=search + forward, label="replay, backward")
    ax.set(xlabel="level (0: primary rays)", ylabel="seconds (difference of depths)", xticks=x)
    ax.set_title(f"showcase, time per level (capacity {capacity:g})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    print(f"wrote {path}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    args = parser.parse_args()
    size = args.size
    print(f"jax {jax.__version__}, {jax.devices()[0].device_kind}, {size}x{size}, float32, depth 5")
    print("| scene | capacity | steady s | / best fixed | max diff |")
    print("|---|---|---|---|---|")
    scenes = {
        "showcase": rt.showcase_scene(size, size),
        "glass_slab": rt.load_scene(ROOT / "examples/scenes/glass_slab.ray", width=size),
        "mesh_and_quadrics": rt.load_scene(
            ROOT / "examples/scenes/mesh_and_quadrics.ray", width=size // 2
        ),
    }
    for name, scene in scenes.items():
        capacities(name, scene)
    levels(scenes["showcase"], args.out)
