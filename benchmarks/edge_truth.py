"""Edge-aware gradients and plain AD against a truth that shares none of their assumptions, on a
suite of scenes built for breadth.

**The truth.** Each pixel's value is the integral of the radiance over the pixel, estimated from
`--samples` = k^2 jittered random points in it: one uniformly random point in each cell of a
k x k grid over the pixel, drawn anew for every pixel (camera rays through `rt.trace_rays`, none
of the library's sample patterns). Jittering keeps the estimate unbiased and makes the error
of a pixel an edge crosses fall as samples^-3/4 rather than samples^-1/2. d(loss)/d(theta) is
the central difference of the loss of those estimates at theta + h and theta - h, *the same
rays* at both, at each of `--steps` (times the parameter's scale) and for each of `--seeds`. A
row reports the mean of these and their spread, (max - min) / |mean|; a row whose spread exceeds
`--max-spread` (2%) is reported, not scored.
"truth cos" is the cosine of the two seeds' derivative images with each other: the most a
method's cosine with the truth's can show.

**The methods.** `render(..., spp=--spp, gradients=g)` for g = "edges" and "plain": the
derivative images dI/dtheta (`jax.jacfwd` over every parameter of the scene at once), and from
them the derivative of each loss, its outer derivative taken at the truth's image (the pixel
integral at theta), so that what is scored is the derivative image, not the sampling error of
the method's own image (the same for every method). A scored row passes where the method is
within `--tolerance` (5%) of the truth, with its sign, and the cosine of its derivative image
with the truth's (the differences of the middle step, mean over the seeds) is at least 0.9.

**The losses.** "L2": the mean squared difference to a target, the scene with every parameter
moved by its offset (estimated as the truth is, from seed 99); "mean": the image's mean; "weighted":
the mean of the image times fixed random weights in [-1, 1].

**The scenes** (non-square images, cameras off the scenes' axes, float64):

- `sphere`: a glass sphere before a tilted checkered wall (its rim and the wall seen through it);
- `cylinder`: a capped glass cylinder on a checkered floor, from above and aside (the cap's rim, a
  crease, seen through the glass);
- `tube`: an open glass cylinder and a red box behind it;
- `cone`: a glass cone on a floor beside a mirror cylinder;
- `box`: a turned glass box before a checkered wall (its edges seen through itself);
- `mesh`: a closed glass mesh (an icosphere of 80 triangles) before a checkered wall;
- `mirror_mesh`: a mirror octahedron of 8 triangles, two coloured boxes on a floor, from above;
- `tir`: a glass box of index 2.4 seen at grazing angles (its total internal reflection
  boundaries), over stripes;
- `shadow`: a glass sphere and an opaque box casting shadows on a floor, lit close by.

Parameters: the glass's `index`, an analytic object's x, a mesh's y (where there is one), the
point light's x and the camera's fov.

    python benchmarks/edge_truth.py [--scenes sphere box ...] [--size 32 24] [--samples 576]
        [--seeds 0 1] [--steps 0.02 0.01 0.005] [--spp 16] [--depth 5] [--methods edges plain]
"""

import argparse
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import trimesh

import raytrace_jax as rt

LOSSES = ("L2", "mean", "weighted")
# How far the solids that stand on a floor stand above it. A face on the floor's plane (a
# cylinder's cap) would meet the rays that leave the glass where the floor does: which of the two
# a ray meets first is then decided by rounding, a speckle that no method's derivative follows.
GAP = 0.01
RAYS_PER_CALL = 1 << 17  # trace_rays' batch: one program, bounded memory


def _glass(index: float) -> rt.Material:
    return rt.Material(diffuse=0.05, specular=0.3, shininess=40.0, transmissive=0.9, index=index)


# ----------------------------------------------------------------------------- the scenes


def _checker(z: float, n: int = 4, turn: float = 0.3, facing_y: bool = False) -> tuple:
    """n x n unit tiles of two brightnesses, turned off the image's axes: a wall at depth z, or
    (facing_y) a floor at height z."""
    place = rt.rotate((1, 0, 0), -np.pi / 2) if facing_y else jnp.eye(4)
    tiles = []
    for i in range(n):
        for j in range(n):
            bright = 0.2 + 0.6 * ((i + j) % 2)
            material = rt.Material(diffuse=(0.3, 0.3, 0.25), ambient=(bright, bright, 0.9 * bright))
            at = rt.rotate((0, 0, 1), turn) @ rt.translate(i - n / 2 + 0.5, j - n / 2 + 0.5, 0.0)
            tiles.append(
                rt.Square(
                    material,
                    rt.translate(0.0, z if facing_y else 0.0, 0.0 if facing_y else z) @ place @ at,
                )
            )
    return tuple(tiles)


def _icosphere(subdivisions: int = 1):
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(ico.vertices), np.asarray(ico.faces)


def _octahedron():
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    return v, np.array(f)


def suite(size) -> dict:
    """name -> (scene, parameters): each parameter (name, leaf getter, index in the leaf or
    None, scale of its steps, offset of the L2 loss's target)."""
    glass, mirror = _glass(1.5), rt.Material(diffuse=0.05, reflective=0.9)
    light = rt.PointLight((1.5, 2.5, 3.0), 1.0)
    index = lambda k: ("index", lambda s: s.objects[k].material.index, None, 1.0, 0.03)
    x_of = lambda k: ("x", lambda s: s.objects[k].transform, (0, 3), 1.0, 0.05)
    y_of_mesh = lambda k: ("mesh y", lambda s: s.objects[k].transform, (1, 3), 1.0, 0.05)
    light_x = ("light x", lambda s: s.lights[0].position, (0,), 1.0, 0.1)
    fov = ("fov", lambda s: s.camera.fov, None, 10.0, 1.0)

    def view(eye, look_at, objects, ambient=1.0, lights=(light,)):
        camera = rt.Camera(eye, look_at=look_at, width=size[0], height=size[1], fov=40.0)
        return rt.Scene(camera, objects, lights, ambient=ambient)

    scenes = {}

    sphere = rt.Sphere(glass, center=(0.1, 0.0, 0.5), radius=0.5)
    scenes["sphere"] = (
        view((0.4, 0.3, 3.0), (0, 0, 0), (sphere, *_checker(-1.0))),
        (index(0), x_of(0), light_x, fov),
    )
    cylinder = rt.Cylinder(
        glass,
        rt.translate(0.1, -0.5 + GAP, 0.0)
        @ rt.rotate((1, 0, 0), -np.pi / 2)
        @ rt.scale(0.5, 0.5, 0.8),
    )
    scenes["cylinder"] = (
        view((0.8, 1.8, 2.4), (0, -0.2, 0), (cylinder, *_checker(-0.5, facing_y=True))),
        (index(0), x_of(0), light_x, fov),
    )
    tube = rt.Cylinder(
        glass,
        rt.translate(-0.2, 0.0, 0.3) @ rt.rotate((0, 1, 0), 0.4) @ rt.scale(0.4, 0.4, 1.0),
        capped=False,
    )
    red = rt.Box(
        rt.Material(diffuse=(0.8, 0.1, 0.1), ambient=(0.3, 0.05, 0.05)),
        center=(0.3, 0.0, -0.6),
        size=(0.6, 0.8, 0.6),
    )
    floor = rt.Square(
        rt.Material(diffuse=0.5, ambient=0.3),
        rt.translate(0, -0.6, 0) @ rt.rotate((1, 0, 0), -np.pi / 2) @ rt.scale(6.0),
    )
    scenes["tube"] = (
        view((0.5, 0.6, 3.0), (0, 0, 0), (tube, red, floor), ambient=0.5),
        (index(0), x_of(1), light_x, fov),
    )
    cone = rt.Cone(
        glass,
        rt.translate(-0.4, -0.6 + GAP, 0.0) @ rt.rotate((1, 0, 0), -np.pi / 2),
        height=1.0,
        bottom_radius=0.5,
        top_radius=0.1,
    )
    mirror_cylinder = rt.Cylinder(
        mirror,
        rt.translate(0.6, -0.6 + GAP, -0.3)
        @ rt.rotate((1, 0, 0), -np.pi / 2)
        @ rt.scale(0.3, 0.3, 0.9),
    )
    scenes["cone"] = (
        view(
            (0.3, 0.9, 3.0), (0, -0.2, 0), (cone, mirror_cylinder, *_checker(-0.6, facing_y=True))
        ),
        (index(0), x_of(0), light_x, fov),
    )
    box = rt.Box(
        glass, rt.translate(0.0, 0.0, 0.3) @ rt.rotate((0.3, 1.0, 0.2), 0.6) @ rt.scale(0.8)
    )
    scenes["box"] = (
        view((0.3, 0.4, 3.0), (0, 0, 0), (box, *_checker(-1.0))),
        (index(0), x_of(0), light_x, fov),
    )
    v, f = _icosphere()
    glass_mesh = rt.TriangleMesh(
        v, f, material=glass, transform=rt.translate(0.1, 0.0, 0.3) @ rt.scale(0.5)
    )
    scenes["mesh"] = (
        view((0.4, 0.3, 3.0), (0, 0, 0), (glass_mesh, *_checker(-1.0))),
        (index(0), y_of_mesh(0), light_x, fov),
    )
    v, f = _octahedron()
    mirror_mesh = rt.TriangleMesh(
        v,
        f,
        material=mirror,
        transform=rt.rotate((0, 1, 0), 0.4) @ rt.scale(0.5),
    )
    green = rt.Box(
        rt.Material(diffuse=(0.1, 0.7, 0.2), ambient=(0.05, 0.3, 0.1)),
        center=(-0.9, -0.3, 0.2),
        size=(0.5, 0.6, 0.5),
    )
    blue = rt.Box(
        rt.Material(diffuse=(0.1, 0.2, 0.8), ambient=(0.05, 0.1, 0.3)),
        center=(0.9, -0.3, -0.2),
        size=(0.5, 0.6, 0.5),
    )
    scenes["mirror_mesh"] = (
        view((0.6, 2.2, 2.2), (0, -0.2, 0), (mirror_mesh, green, blue, floor), ambient=0.5),
        (y_of_mesh(0), x_of(1), light_x, fov),
    )
    diamond = rt.Box(
        _glass(2.4),
        rt.rotate((1.0, 0.5, 0.0), 0.7) @ rt.scale(0.9, 0.9, 0.5),
    )
    stripes = tuple(
        rt.Square(
            rt.Material(ambient=0.2 + 0.6 * (i % 2), diffuse=0.2),
            rt.translate(-1.5 + 0.5 * i, 0.0, -1.0)
            @ rt.rotate((0, 0, 1), 0.2)
            @ rt.scale(0.5, 4.0, 1.0),
        )
        for i in range(7)
    )
    scenes["tir"] = (
        view((0.2, 0.3, 3.0), (0, 0, 0), (diamond, *stripes)),
        (index(0), x_of(0), light_x, fov),
    )
    glass_ball = rt.Sphere(glass, center=(-0.3, 0.0, 0.2), radius=0.4)
    blocker = rt.Box(
        rt.Material(diffuse=(0.7, 0.6, 0.2), ambient=0.05),
        center=(0.5, -0.1, -0.2),
        size=(0.3, 0.8, 0.3),
    )
    ground = rt.Square(
        rt.Material(diffuse=0.8),
        rt.translate(0, -0.5, 0) @ rt.rotate((1, 0, 0), -np.pi / 2) @ rt.scale(6.0),
    )
    near_light = rt.PointLight((0.3, 1.5, 0.8), 1.0)
    scenes["shadow"] = (
        view(
            (0.2, 1.6, 2.6),
            (0, -0.3, 0),
            (glass_ball, blocker, ground),
            ambient=0.2,
            lights=(near_light,),
        ),
        (index(0), x_of(1), light_x, fov),
    )
    return scenes


# ------------------------------------------------------------------------ moving parameters


def moved(scene, parameters, h):
    """The scene with parameter i moved by h[i] (h: (P,))."""
    for i, (_, get, index, _, _) in enumerate(parameters):
        leaf = get(scene)
        new = leaf + h[i] if index is None else leaf.at[index].add(h[i])
        scene = eqx.tree_at(get, scene, new)
    return scene


# ---------------------------------------------------------------------------------- the truth


def jittered(key, pixels: int, samples: int):
    """Offsets (pixels, samples, 2) in [0, 1)^2: one uniformly random point in each cell of a
    k x k grid (samples = k^2), drawn anew for each pixel."""
    k = math.isqrt(samples)
    cells = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), -1).reshape(-1, 2)
    return (cells + jax.random.uniform(key, (pixels, samples, 2), jnp.float64)) / k


def pixel_integral(scene, offsets, depth):
    """Each pixel's radiance (H, W, 3) averaged over rays through its points `offsets`
    (H * W, S, 2) in [0, 1)^2 (x right, y up; `jittered`), through `trace_rays`."""
    camera = scene.camera
    width, height = camera.width, camera.height
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    x = (cols.reshape(-1, 1) + offsets[..., 0]) / width
    y = (height - 1 - rows.reshape(-1, 1) + offsets[..., 1]) / height
    look, u, v = camera.frame()
    d = (look + (x[..., None] - 0.5) * u + (y[..., None] - 0.5) * v).reshape(-1, 3)
    o = jnp.broadcast_to(camera.position, d.shape)
    colours = [
        rt.trace_rays(scene, o[i : i + RAYS_PER_CALL], d[i : i + RAYS_PER_CALL], depth=depth)
        for i in range(0, d.shape[0], RAYS_PER_CALL)
    ]
    return jnp.concatenate(colours).reshape(height, width, -1, 3).mean(axis=2)


def losses(target, weights):
    """name -> loss of an image (H, W, 3)."""
    return {
        "L2": lambda image: jnp.mean((image - target) ** 2),
        "mean": lambda image: jnp.mean(image),
        "weighted": lambda image: jnp.mean(weights * image),
    }


def truth(scene, parameters, depth, samples, seeds, steps, loss_of):
    """Per parameter and loss, the central differences (seeds, steps); per seed and parameter,
    the difference image of the middle step; and the image at theta (the mean of the smallest
    step's two images, over the seeds)."""
    n_pixels = scene.camera.width * scene.camera.height
    diffs = np.zeros((len(parameters), len(LOSSES), len(seeds), len(steps)))
    images = np.zeros((len(seeds), len(parameters), scene.camera.height, scene.camera.width, 3))
    at_theta = np.zeros(images.shape[2:])
    for s, seed in enumerate(seeds):
        offsets = jittered(jax.random.key(seed), n_pixels, samples)
        for i, p in enumerate(parameters):
            for k, rel in enumerate(steps):
                h = jnp.zeros(len(parameters)).at[i].set(rel * p[3])
                up = pixel_integral(moved(scene, parameters, h), offsets, depth)
                down = pixel_integral(moved(scene, parameters, -h), offsets, depth)
                for j, name in enumerate(LOSSES):
                    diffs[i, j, s, k] = (loss_of[name](up) - loss_of[name](down)) / (2 * h[i])
                if k == len(steps) // 2:
                    images[s, i] = np.asarray((up - down) / (2 * h[i]))
                if i == 0 and k == len(steps) - 1:
                    at_theta += np.asarray(up + down) / (2 * len(seeds))
    return diffs, images, at_theta


# -------------------------------------------------------------------------------- the methods


def method(scene, parameters, depth, spp, gradients, loss_of, image):
    """The method's loss derivatives (P, losses) (outer derivatives at `image`), its derivative
    images (P, H, W, 3) and the seconds of its first (trace and compile) and second
    `jax.jacfwd`."""
    render = lambda h: rt.render(
        moved(scene, parameters, h), depth=depth, spp=spp, gradients=gradients
    )
    zero = jnp.zeros(len(parameters))
    seconds = []
    for _ in range(2):
        t0 = time.perf_counter()
        jacobian = jax.block_until_ready(jax.jacfwd(render)(zero))  # (H, W, 3, P)
        seconds.append(time.perf_counter() - t0)
    d_images = jnp.moveaxis(jacobian, -1, 0)
    grads = np.zeros((len(parameters), len(LOSSES)))
    for j, name in enumerate(LOSSES):
        d_loss = jax.grad(loss_of[name])(image)
        grads[:, j] = np.asarray(jnp.sum(d_loss * d_images, axis=(1, 2, 3)))
    return grads, np.asarray(d_images), seconds


def cosine(a, b) -> float:
    return float(np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b) + 1e-300))


# ------------------------------------------------------------------------------------ report


def main(args):
    scenes = suite(tuple(args.size))
    print(
        f"{args.size[0]}x{args.size[1]}, depth {args.depth}, float64; truth: {args.samples} "
        f"jittered random rays a pixel, seeds {args.seeds}, steps {args.steps} x scale; methods "
        f"at spp {args.spp}"
    )
    print(
        "| scene | parameter | loss | truth | spread | truth cos | scored | "
        + " | ".join(f"{m} | error | cosine" for m in args.methods)
        + " |"
    )
    print("|---|---|---|---|---|---|---|" + "---|---|---|" * len(args.methods))
    rows = []  # per row: the truth's spread, and per method (error, cosine, whether it meets all)
    for name in args.scenes:
        scene, parameters = scenes[name]
        t0 = time.perf_counter()
        n_pixels = scene.camera.width * scene.camera.height
        target_offsets = jittered(jax.random.key(99), n_pixels, args.samples)
        target = pixel_integral(
            moved(scene, parameters, jnp.asarray([p[4] for p in parameters])),
            target_offsets,
            args.depth,
        )
        weights = jax.random.uniform(jax.random.key(7), target.shape, jnp.float64, -1.0, 1.0)
        loss_of = losses(target, weights)
        diffs, seed_images, at_theta = truth(
            scene, parameters, args.depth, args.samples, args.seeds, args.steps, loss_of
        )
        truth_seconds = time.perf_counter() - t0
        image = jnp.asarray(at_theta)
        results = {
            m: method(scene, parameters, args.depth, args.spp, m, loss_of, image)
            for m in args.methods
        }
        rows += _rows(name, parameters, diffs, seed_images, results, args)
        timing = "; ".join(
            f"{m} jacfwd first {results[m][2][0]:.1f} s, second {results[m][2][1]:.2f} s"
            for m in args.methods
        )
        print(f"| {name} | seconds | | truth {truth_seconds:.0f} s | | | | {timing} |", flush=True)
    summarise(rows, args)


def _rows(name, parameters, diffs, seed_images, results, args) -> list:
    """Print a scene's rows, and return each row's truth spread and, per method, its (error,
    cosine, whether it meets the targets), for `summarise`."""
    fd_images, rows = seed_images.mean(axis=0), []
    for i, p in enumerate(parameters):
        for j, loss in enumerate(LOSSES):
            d = diffs[i, j].ravel()
            mean = float(np.mean(d))
            spread = float((d.max() - d.min()) / max(abs(mean), 1e-300))
            scored = spread <= args.max_spread
            own = cosine(*seed_images[:2, i]) if len(args.seeds) > 1 else float("nan")
            cells, row = [], {}
            for m in args.methods:
                grads, d_images, _ = results[m]
                g = grads[i, j]
                cos = cosine(d_images[i], fd_images[i])
                ok = (
                    abs(g - mean) <= args.tolerance * abs(mean)
                    and np.sign(g) == np.sign(mean)
                    and cos >= 0.9
                )
                row[m] = (g / mean - 1, cos, ok)
                mark = ("pass" if ok else "FAIL") if scored else "-"
                cells.append(f"{g:.4g} | {100 * row[m][0]:+.1f}% {mark} | {cos:.3f}")
            rows.append((spread, row))
            scored_cell = "yes" if scored else "no"
            print(
                f"| {name} | {p[0]} | {loss} | {mean:.4g} | {100 * spread:.1f}% | {own:.3f} | "
                f"{scored_cell} | " + " | ".join(cells) + " |"
            )
    return rows


def summarise(rows: list, args) -> None:
    """Per method: the scored rows that pass; the rows whose truth spreads by at most 10% that
    would; over all rows, the median error and cosine."""
    meets = f"within {100 * args.tolerance:g}%, the sign, cosine >= 0.9"
    for m in args.methods:
        scored = [row[m][2] for spread, row in rows if spread <= args.max_spread]
        settled = [row[m][2] for spread, row in rows if spread <= 0.1]
        error = np.nanmedian([abs(row[m][0]) for _, row in rows])  # inf, nan: a truth of 0
        cosines = np.array([row[m][1] for _, row in rows])
        print(f"{m}: {sum(scored)} of {len(scored)} scored rows pass ({meets})")
        print(f"{m}: {sum(settled)} of {len(settled)} rows whose truth spreads by <= 10% meet it")
        print(
            f"{m}: all {len(rows)} rows: median error {100 * error:.1f}%, median cosine "
            f"{np.median(cosines):.3f} ({np.sum(cosines >= 0.9)} at least 0.9)"
        )


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=list(suite((4, 3))))
    ap.add_argument("--size", type=int, nargs=2, default=[32, 24], metavar=("W", "H"))
    ap.add_argument("--samples", type=int, default=576, help="a perfect square")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--steps", type=float, nargs="+", default=[0.02, 0.01, 0.005])
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--depth", type=int, default=5)
    ap.add_argument("--methods", nargs="+", default=["edges", "plain"])
    ap.add_argument("--max-spread", type=float, default=0.02)
    ap.add_argument("--tolerance", type=float, default=0.05)
    arguments = ap.parse_args()
    if math.isqrt(arguments.samples) ** 2 != arguments.samples:
        ap.error(
            f"--samples must be a perfect square (k x k jittered cells), got {arguments.samples}"
        )
    jax.config.update("jax_enable_x64", True)
    main(arguments)
