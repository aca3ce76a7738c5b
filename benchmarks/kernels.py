"""CPU-friendly kernels: what the component-wise layout and the pruned program save, end to end.

    python benchmarks/kernels.py [--size 512] [--depth 5]

Showcase renders (float32, median of 3 after compilation), in one run:
1. `dot` written x, y, z out (ours) against `jnp.sum(a * b, axis=-1)` over the size-3 axis,
   patched into every module that uses it;
2. the program compiled for what the scene needs against one with every branch compiled (as
   under `jit`/`grad`, where every coefficient may become non-zero), for the showcase with every
   k_t set to 0 (no refraction needed) and for the showcase itself. With every branch compiled,
   objects whose k_r or k_t is 0 spawn rays of weight 0, so the buffer must be larger: the
   capacity that `render`'s retries settle on is used and printed.
Each pair renders the same image (the difference is printed).
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from _timing import first_and_median  # noqa: E402
from showcase import showcase_scene  # noqa: E402

from raytrace_jax import _math, _shading, _tracer  # noqa: E402
from raytrace_jax._programs import TraceOptions, render_program  # noqa: E402
from raytrace_jax._scene import Features  # noqa: E402
from raytrace_jax.geometry import _mesh, _sphere  # noqa: E402

USERS = (_math, _shading, _tracer, _mesh, _sphere)


def steady(fn):
    """(image, median s) of `fn()` after a first call."""
    image, _, seconds = first_and_median(fn)
    return np.asarray(image), seconds


def render(scene, depth, features=None, capacity=1.0):
    options = TraceOptions(features or Features.of(scene), depth, capacity, 0.0)
    return render_program(scene, options, 1, None)[0]


def fitting_capacity(scene, depth, features) -> float:
    """The capacity `render`'s retries would settle on (doubling from 1.0)."""
    capacity = 1.0
    options = lambda c: TraceOptions(features, depth, c, 0.0)
    while int(render_program(scene, options(capacity), 1, None)[1].dropped) > 0:
        capacity *= 2
    return capacity


def main(size: int, depth: int):
    scene = showcase_scene(size, size)
    print(f"showcase {size}x{size}, depth {depth}, float32\n")
    print("| comparison | ours s | other s | other / ours | max image difference |")
    print("|---|---|---|---|---|")

    ours, t_ours = steady(lambda: render(scene, depth))
    originals = {module: module.dot for module in USERS}
    for module in USERS:
        module.dot = lambda a, b: jnp.sum(a * b, axis=-1)
    jax.clear_caches()
    other, t_other = steady(lambda: render(scene, depth))
    for module, dot in originals.items():
        module.dot = dot
    jax.clear_caches()
    print(
        f"| dot over xyz written out vs jnp.sum(a*b, -1) | {t_ours:.3f} | {t_other:.3f} | "
        f"{t_other / t_ours:.2f}x | {np.abs(ours - other).max():.1e} |"
    )

    kt = lambda s: [o.material.transmissive for o in s.objects]
    opaque = eqx.tree_at(kt, scene, [jnp.zeros(3)] * len(scene.objects))
    for name, s in (("showcase, every k_t = 0", opaque), ("showcase", scene)):
        features = Features.of(s)
        every = dataclasses.replace(
            features,
            may_reflect=(True,) * len(s.objects),
            may_transmit=(True,) * len(s.objects),
        )
        capacity = fitting_capacity(s, depth, every)
        pruned, t_pruned = steady(lambda s=s: render(s, depth))
        full, t_full = steady(lambda s=s, f=every, c=capacity: render(s, depth, f, c))
        print(
            f"| {name}: pruned vs every branch (capacity {capacity}) | {t_pruned:.3f} | {t_full:.3f} | "
            f"{t_full / t_pruned:.2f}x | {np.abs(pruned - full).max():.1e} |"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--depth", type=int, default=5)
    args = parser.parse_args()
    main(args.size, args.depth)
