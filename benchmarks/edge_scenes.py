"""d(whole-image L2 loss)/d(parameter) on three scenes: edge-aware gradients and plain AD
against central finite differences of the pixel integral.

Scenes: a glass sphere before a checkered wall (`benchmarks/edges.py`'s), the showcase, and the
corpus's `aashish-sheshadri_sphere_refract.ray` (a glass lens before two cylinders; skipped
without `../shared`). Parameters: a glass object's index, an object's translation across the
view (x; y for the corpus scene, whose camera looks along -x), a light's position (a directional
light's direction) in x, the camera's fov. The target is the scene with each parameter moved by
`OFFSET`, rendered at `--fd-spp`; the loss is the mean squared difference.

- finite differences: of the loss of `--fd-spp` renders, steps `--steps` (default 2e-2 / 1e-2 /
  5e-3, times the parameter's scale), each reported; the truth is the last step's. The samples
  are the camera's `sampling="rotated"` (`--fd-sampling`): no two share a column or a row, so an
  edge along the image's axes crosses one every 1/fd-spp px (on the "center" grid, every
  1/sqrt(fd-spp) px: a step that moves an edge by less crosses no sample and misses its boundary
  term, as the corpus scene's fov does there, docs/edges.md);
- edge-aware gradients and plain AD: `jax.jacfwd` of the image (spp `--spp`) over all four
  parameters at once; their loss derivative is sum(2 r dI) / n with r the residual of the
  `--fd-spp` image, which is what the differences differentiate;
- cosine: of each per-pixel derivative image with the differences' at the middle step.

    python benchmarks/edge_scenes.py [--size 24] [--spp 16] [--fd-spp 256] [--scenes glass ...]
                                     [--steps 2e-2 1e-2 5e-3] [--fd-sampling rotated] [--warp 6]
"""

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import raytrace_jax as rt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from edges import glass  # noqa: E402

CORPUS = Path(__file__).resolve().parents[2] / "shared" / "scenes" / "sbt"
# a flattened glass sphere (a lens) before two cylinders 1.5 px wide at 24x24 (those of
# chipbuster_sphere_refract2.ray, 3.5x as far, are 0.4 px wide: differences of 256-spp renders
# of it changed by 2x between steps)
CORPUS_SCENE = "aashish-sheshadri_sphere_refract.ray"
STEPS = (2e-2, 1e-2, 5e-3)
PARAMETERS = ("index", "object x", "light x", "fov")
# how far the target's parameters are from the scene's, and the scale of each parameter's steps
OFFSET = {"index": 0.03, "object x": 0.05, "light x": 0.1, "fov": 1.0}
SCALE = {"index": 1.0, "object x": 1.0, "light x": 1.0, "fov": 10.0}


def _add(scene, where, h):
    return eqx.tree_at(where, scene, where(scene) + h)


def mover(glass_object: int, moved_object: int, axis: int = 0):
    """scene, h (4,) -> the scene with the four parameters moved by h (the object along the
    world `axis`)."""

    def move(scene, h):
        scene = _add(scene, lambda s: s.objects[glass_object].material.index, h[0])
        place = lambda s: s.objects[moved_object].transform
        scene = eqx.tree_at(place, scene, place(scene).at[axis, 3].add(h[1]))
        point = isinstance(scene.lights[0], rt.PointLight)  # else directional
        at = lambda s: s.lights[0].position if point else s.lights[0].direction
        scene = eqx.tree_at(at, scene, at(scene).at[0].add(h[2]))
        return _add(scene, lambda s: s.camera.fov, h[3])

    return move


def scenes(size, names):
    """(name, scene, depth, move) of each scene asked for that is here."""
    if "glass" in names:
        yield "glass sphere, checkered wall", glass(jnp.asarray([0.1, 1.5]), size), 2, mover(0, 0)
    if "showcase" in names:
        scene = rt.showcase_scene(size, size)
        yield "showcase", scene, 3, mover(3, 2)
    if "corpus" in names and CORPUS.is_dir():
        scene = rt.load_scene(CORPUS / CORPUS_SCENE, width=size)
        # the file gives no fov: the SBT default's (an image plane of height 1 at distance 1)
        fov = jnp.asarray(np.degrees(2 * np.arctan(0.5)))
        scene = eqx.tree_at(lambda s: s.camera.fov, scene, fov, is_leaf=lambda x: x is None)
        yield CORPUS_SCENE, scene, 3, mover(0, 1, axis=1)  # y: across the view


def measure(scene, depth, move, spp, fd_spp, steps=STEPS, fd_sampling="rotated", edges=None):
    """Per parameter: the differences at each step, edges' and plain AD's loss derivatives and
    the cosines of their per-pixel images with the differences'; and the seconds of each
    method's derivative images (first call, which compiles, and a second). `edges`: the
    edge-aware mode's settings (default `EdgeGradients()`)."""
    modes = {"plain": "plain", "edges": edges or rt.EdgeGradients()}
    offset = jnp.asarray([OFFSET[p] for p in PARAMETERS])
    sampled = dataclasses.replace(scene.camera, sampling=fd_sampling)
    reference = eqx.tree_at(lambda s: s.camera, scene, sampled)  # the truth's samples
    target = rt.render(move(reference, offset), depth=depth, spp=fd_spp)
    zero = jnp.zeros(4)
    integral = lambda h: rt.render(move(reference, h), depth=depth, spp=fd_spp)
    image = integral(zero)
    loss = lambda img: float(jnp.mean((img - target) ** 2))
    residual = 2 * (image - target) / image.size
    rows = {p: {"fd": [], "edges": None, "plain": None} for p in PARAMETERS}
    fd_images = {}
    for i, p in enumerate(PARAMETERS):
        for rel in steps:
            h = zero.at[i].set(rel * SCALE[p])
            up, down = integral(h), integral(-h)
            rows[p]["fd"].append((loss(up) - loss(down)) / (2 * h[i]))
            if rel == steps[len(steps) // 2]:
                fd_images[p] = (up - down) / (2 * h[i])
    seconds = {}
    for mode, gradients in modes.items():
        jac = lambda h, g=gradients: rt.render(move(scene, h), depth=depth, spp=spp, gradients=g)
        t = time.perf_counter()
        jacobian = jax.jacfwd(jac)(zero)  # (H, W, 3, 4)
        first = time.perf_counter() - t
        t = time.perf_counter()
        jax.block_until_ready(jax.jacfwd(jac)(zero))
        seconds[mode] = (first, time.perf_counter() - t)
        for i, p in enumerate(PARAMETERS):
            d = jacobian[..., i]
            f = fd_images[p]
            cos = float(jnp.sum(d * f) / jnp.sqrt(jnp.sum(d * d) * jnp.sum(f * f) + 1e-300))
            rows[p][mode] = (float(jnp.sum(residual * d)), cos)
    return rows, seconds


def main(size, spp, fd_spp, names, steps=STEPS, fd_sampling="rotated", warp=None):
    edges = rt.EdgeGradients() if warp is None else rt.EdgeGradients(warp=warp)
    print(
        f"{size}x{size}, image spp {spp}, differences of {fd_spp}-spp renders "
        f"({fd_sampling} samples), float64, {edges}"
    )
    print(
        f"| scene | parameter | FD h = {' / '.join(f'{h:g}' for h in steps)} | edges | error | cosine "
        "| plain AD | error | cosine |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, scene, depth, move in scenes(size, names):
        rows, seconds = measure(scene, depth, move, spp, fd_spp, steps, fd_sampling, edges)
        for p in PARAMETERS:
            r = rows[p]
            truth = r["fd"][-1]
            fd = " / ".join(f"{x:.4g}" for x in r["fd"])
            cells = []
            for mode in ("edges", "plain"):
                g, cos = r[mode]
                cells.append(f"{g:.4g} | {100 * (g / truth - 1):+.1f}% | {cos:.3f}")
            print(f"| {name} (depth {depth}) | {p} | {fd} | " + " | ".join(cells) + " |")
        print(
            f"| {name} | seconds (first / second jacfwd of the image) | | "
            f"edges {seconds['edges'][0]:.1f} / {seconds['edges'][1]:.2f} | | | "
            f"plain {seconds['plain'][0]:.1f} / {seconds['plain'][1]:.2f} | | |",
            flush=True,
        )


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=24)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--fd-spp", type=int, default=256)
    ap.add_argument("--scenes", nargs="+", default=["glass", "showcase", "corpus"])
    ap.add_argument("--steps", type=float, nargs="+", default=list(STEPS))
    ap.add_argument("--fd-sampling", default="rotated", choices=["rotated", "center"])
    ap.add_argument("--warp", type=int, help="EdgeGradients.warp (0: the frame by the edges)")
    a = ap.parse_args()
    main(a.size, a.spp, a.fd_spp, a.scenes, tuple(a.steps), a.fd_sampling, a.warp)
