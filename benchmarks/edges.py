"""Edge-aware gradients: speed against error, and the picture of docs/edges.md.

For each problem, the derivative of a loss (the image weighed by a column ramp) by plain AD and
by `gradients=EdgeGradients(...)` for a few settings of its lattices, against the truth: analytic
for an emissive square (seen directly, in a mirror, and under a change of the fov), central finite
differences of 4,096-spp renders for a glass sphere before a checkered wall (the index, and the
sphere's x). Times are medians of one run (float64, this machine): forward, plain gradient, edge
gradient; compile = first - median.

    python benchmarks/edges.py [--size 16] [--settings 16,1 16 64,1024 16,1024,1,0] [--out docs]

A setting is `spp[,refine[,crowded[,warp]]]` (EdgeGradients' fields; refine 1: no refinement;
warp 0: the camera frame's derivative by the edges, not `_warp.py`'s divergence theorem).
"""

import argparse
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _timing import first_and_median  # noqa: E402

import raytrace_jax as rt  # noqa: E402
from raytrace_jax._edges import refinement  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import test_edges as T  # noqa: E402
from _plot import pyplot  # noqa: E402


def glass(p, size):
    """A glass sphere (x = p[0], index = p[1]) before a checkered wall, `size` pixels."""
    scene = T._glass_scene(p[1], p[0])
    camera = rt.Camera((0, 0, 3), look_at=(0, 0, 0), width=size, height=size, fov=40.0)
    return rt.Scene(camera, scene.objects, scene.lights, ambient=scene.ambient)


def problems(size):
    ramp = jnp.asarray(np.broadcast_to((np.arange(size) / size)[None, :, None], (size, size, 3)))
    square = lambda x: T._moving_square(x)
    mirror = lambda x: T._moving_square(
        x, z=1.5, others=(rt.Square(rt.Material(reflective=1.0), rt.scale(6.0)),)
    )
    yield "square x (analytic)", square, 0, 0.13, T._ramp_derivative(0.13, T.DIST), T.RAMP
    yield "mirror x (analytic)", mirror, 1, 1.0, T._ramp_derivative(1.0, T.DIST + 1.5), T.RAMP
    fov = lambda v: eqx.tree_at(lambda s: s.camera.fov, T._moving_square(0.13), v)
    yield "square fov (analytic)", fov, 0, T.FOV, float(jax.grad(T._fov_ramp_loss)(T.FOV)), T.RAMP
    for k, name in ((1, "glass index"), (0, "glass sphere x")):
        p0 = jnp.asarray([0.1, 1.5])
        at = lambda v, k=k, p0=p0: glass(p0.at[k].set(v), size)
        loss = lambda v, at=at: jnp.sum(rt.render(at(v), depth=2, spp=4096) * ramp)
        fd = {h: float((loss(p0[k] + h) - loss(p0[k] - h)) / (2 * h)) for h in (0.01, 0.005)}
        label = f"{name} (FD, spp 4096: h 0.01 {fd[0.01]:.4g}, h 0.005)"
        yield label, at, 2, float(p0[k]), fd[0.005], ramp


def setting(text):
    """The `EdgeGradients` of "spp[,refine[,crowded[,warp]]]"."""
    fields = zip(("spp", "refine", "crowded", "warp"), (int, int, float, int), text.split(","))
    return rt.EdgeGradients(**{name: kind(value) for name, kind, value in fields})


def main(size, settings, out):
    rows = []
    for name, scene_of, depth, x, truth, weight in problems(size):
        x = jnp.asarray(x)
        _, _, forward = first_and_median(lambda: rt.render(scene_of(x), depth=depth))
        g, _, plain = first_and_median(
            lambda: jax.grad(lambda v: jnp.sum(rt.render(scene_of(v), depth=depth) * weight))(x)
        )
        rows.append((name, "plain", float(g), truth, plain, forward, 0.0))
        for edges in settings:
            fn = lambda: jax.grad(
                lambda v: jnp.sum(rt.render(scene_of(v), depth=depth, gradients=edges) * weight)
            )(x)
            g, first, median = first_and_median(fn)
            label = (
                f"edges {edges.spp}"
                + (
                    f", {refine} in {edges.crowded:.3g} (w + h) pixels"
                    if (refine := refinement(scene_of(x).camera, edges)) > edges.spp
                    else ""
                )
                + (f", warp {edges.warp}" if edges.warp != rt.EdgeGradients().warp else "")
            )
            rows.append((name, label, float(g), truth, median, forward, first - median))
    print("| problem | gradients | value | truth | error | gradient s | / forward | compile s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, mode, g, truth, t, fwd, comp in rows:
        print(
            f"| {name} | {mode} | {g:.4g} | {truth:.4g} | {100 * (g / truth - 1):+.1f}% "
            f"| {t:.3f} | {t / fwd:.1f}x | {comp:.1f} |"
        )
    if out:
        picture(size, Path(out))


def picture(size, out):
    """Per-pixel d(image)/d(index) of the glass problem: finite differences of a 256-spp render,
    edge-aware gradients, plain AD."""
    plt = pyplot()

    p0 = jnp.asarray([0.1, 1.5])
    at = lambda v: glass(p0.at[1].set(v), size)
    h = 0.01
    fd = (rt.render(at(1.5 + h), depth=2, spp=1024) - rt.render(at(1.5 - h), depth=2, spp=1024)) / (
        2 * h
    )
    jvp = lambda g: jax.jvp(
        lambda v: rt.render(at(v), depth=2, spp=16, gradients=g), (1.5,), (1.0,)
    )[1]
    images = [
        ("finite differences (spp 1024)", fd),
        ("edges (spp 16, default lattices)", jvp("edges")),
        ("plain AD (spp 16)", jvp("plain")),
    ]
    scale = float(jnp.max(jnp.abs(fd.mean(-1))))
    fig, axes = plt.subplots(1, 3, figsize=(9, 3.3))
    for ax, (title, img) in zip(axes, images):
        ax.imshow(np.asarray(img.mean(-1)), cmap="RdBu", vmin=-scale, vmax=scale)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle("d(image)/d(index), glass sphere before a checkered wall", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "edges.png", dpi=110)
    cos = lambda a, b: float(jnp.sum(a * b) / jnp.sqrt(jnp.sum(a * a) * jnp.sum(b * b)))
    edges, plain = cos(images[1][1], fd), cos(images[2][1], fd)
    print(f"per-pixel cosine similarity with FD: edges {edges:.3f}, plain {plain:.3f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=16)
    ap.add_argument(
        "--settings", nargs="+", default=["16,1", "16", "64,1024", "16,1024,1,0", "16,1024,1,3"]
    )
    ap.add_argument("--out", default="")
    a = ap.parse_args()
    main(a.size, [setting(t) for t in a.settings], a.out)
