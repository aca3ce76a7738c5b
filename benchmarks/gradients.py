"""Forward and forward+backward cost of a render: time and compiled memory, as ratios.

    python benchmarks/gradients.py [--sizes 256 512] [--depth 5] [--scene showcase|w] [--out DIR]

For the showcase scene, or scene W (`scene_w.py`, depth 4 by default): the gradient of a
squared-error image loss with respect to every float leaf (materials, lights, camera,
transforms: the search, then the backward pass of the replay), the same gradient along a kept
search (`rt.replay`), and the forward-mode derivative of the image along one direction in every
leaf (`jax.jvp`). Memory is XLA's compiled-buffer analysis of each program (arguments, outputs
and temporaries: the peak the program needs), time the median of 3 runs after compilation,
compile the first call's time minus a run. Prints a table and writes the ratios as
a bar plot (gradients.png; gradients_w.png for scene W).
"""

import argparse
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from _plot import pyplot  # noqa: E402
from _timing import compiled_mb, first_and_median  # noqa: E402
from scene_w import scene_w  # noqa: E402
from showcase import showcase_scene  # noqa: E402

import raytrace_jax as rt  # noqa: E402


def plot(rows, scene: str, path: Path):
    """Time and memory ratios per image size, against the targets (2x time, 3x memory)."""
    try:
        plt = pyplot()
    except SystemExit as e:  # the table is printed already
        print(f"no plot: {e}")
        return

    sizes = [str(r[0]) for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r[1] for r in rows], 0.4, label="time: gradient / forward")
    ax.bar(x + 0.2, [r[2] for r in rows], 0.4, label="memory: gradient / forward")
    ax.axhline(2, c="C0", ls=":", label="time target 2x")
    ax.axhline(3, c="C1", ls=":", label="memory target 3x")
    ax.set(xticks=x, xticklabels=sizes, xlabel="image size (pixels per side)", ylabel="ratio")
    ax.set_title(f"{scene} gradient, every parameter", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    print(f"wrote {path}")


def squared_error(scene: rt.Scene, depth: int, paths: rt.Paths | None = None):
    """`(params, forward, loss)`: the scene's float leaves, its render of them (`rt.replay` along
    `paths` if given) and a squared-error loss against 0.9 x the scene's image (a target the
    gradient moves every leaf towards)."""
    target = rt.render(scene, depth=depth) * 0.9
    params, static = eqx.partition(scene, eqx.is_inexact_array)

    def forward(p):
        if paths is not None:
            return rt.replay(eqx.combine(p, static), paths)
        return rt.render(eqx.combine(p, static), depth=depth)

    return params, forward, lambda p: jnp.sum((forward(p) - target) ** 2)


def forward_and_gradient(scene: rt.Scene, depth: int) -> dict:
    """Median seconds, first-call seconds and compiled MB of the forward render, of the gradient
    of a squared-error loss with respect to every float leaf, and of that gradient along a kept
    search (`rt.replay` of `rt.search`'s paths: what a fit of shading coefficients pays per
    step). Default options, after one eager render has sized the ray buffer (as a user's first
    call does)."""
    params, forward, loss = squared_error(scene, depth)
    replay_loss = squared_error(scene, depth, rt.search(scene, depth=depth))[2]

    along = jax.tree.map(jnp.ones_like, params)  # forward mode: one direction, every leaf
    out = {}
    for name, fn in [
        ("forward", forward),
        ("gradient", jax.grad(loss)),
        ("replay gradient", jax.grad(replay_loss)),
        ("jvp", lambda p: jax.jvp(forward, (p,), (along,))[1]),
    ]:
        h = jax.jit(fn)
        _, first, median = first_and_median(lambda h=h: h(params))
        out[name] = (median, first - median, compiled_mb(h.lower(params).compile()))
    return out


SCENES = {"showcase": lambda size: showcase_scene(size, size), "w": scene_w}


def main(sizes, depth, scene: str, out: Path):
    rows = []
    print(f"{jax.devices()[0].device_kind}, {jax.device_count()} device(s); {scene}, depth {depth}")
    print(
        "| size | forward s | gradient s (ratio) | gradient on a kept search s (ratio) | "
        "forward mode (jvp) s (ratio) | compile s: forward / gradient | "
        "MB: forward / gradient (ratio) |"
    )
    print("|---|---|---|---|---|---|---|")
    for size in sizes:
        r = forward_and_gradient(SCENES[scene](size), depth)
        (t_f, c_f, m_f), (t_g, c_g, m_g) = r["forward"], r["gradient"]
        t_r, t_j = r["replay gradient"][0], r["jvp"][0]
        print(
            f"| {size} | {t_f:.3f} | {t_g:.3f} ({t_g / t_f:.2f}x) | {t_r:.3f} ({t_r / t_f:.2f}x) | "
            f"{t_j:.3f} ({t_j / t_f:.2f}x) | {c_f:.1f} / {c_g:.1f} | "
            f"{m_f:.0f} / {m_g:.0f} ({m_g / m_f:.2f}x) |",
            flush=True,
        )
        rows.append((size, t_g / t_f, m_g / m_f))
    plot(rows, scene, out / ("gradients.png" if scene == "showcase" else f"gradients_{scene}.png"))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--depth", type=int, help="default: 5 (showcase), 4 (scene W)")
    parser.add_argument("--scene", choices=sorted(SCENES), default="showcase")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    args = parser.parse_args()
    depth = args.depth if args.depth is not None else (5 if args.scene == "showcase" else 4)
    main(args.sizes, depth, args.scene, args.out)
