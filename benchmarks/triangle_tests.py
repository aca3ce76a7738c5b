"""The watertight ray-triangle test against Moller-Trumbore's own: rays that see through a mesh,
and the closest-hit time of each, in the same process.

    python benchmarks/triangle_tests.py [--subdivisions 6 0] [--rays 65536] [--rounds 7] [--size 256]

The error: float32 rays aimed at a mesh's edges and corners, where a test that is not watertight
lets some through. (1) Camera rays (48x32) through the edges or through the corners of a bumpy
screen of triangles whose corners lie on the lines through the image plane's pixel corners, or
its pixel centres, at random depths (`rt.render`, the pencil of camera rays). (2) Rays from two
points inside a rotated icosphere of 1,280 faces (with its BVH) at each corner and at three
points along each edge (`intersect`). Each is a count of the rays that miss.

The time: closest hits of random rays (`bvh_throughput.py`'s) on icospheres of each
`--subdivisions` (6: 81,920 triangles, through the BVH; 0: 20, every triangle tested), the two
tests compiled apart and called in alternated rounds: medians, and the per-round ratio. And
the same for `rt.render` of a mirror icosphere of 5,120 faces over a floor (`--size`, depth 3).
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import trimesh
from _timing import variant_seconds
from bvh_throughput import random_rays

import raytrace_jax as rt
from raytrace_jax._intersect import build_groups, intersect
from raytrace_jax._math import safe_div
from raytrace_jax.geometry import _mesh
from raytrace_jax.geometry._bvh import BVH_MIN_TRIANGLES
from raytrace_jax.geometry._shape import INF, first_valid

WATERTIGHT = _mesh.barycentric_hit


def moller_trumbore(v, o, d):
    """Moller-Trumbore (1997) with its own inside test, by the signs of Cramer's numerators."""
    u_det, w_det, t_det, det = _mesh._cramer(v, o, d)
    flip = jnp.where(det < 0, -1.0, 1.0).astype(det.dtype)
    inside = (u_det * flip >= 0) & (w_det * flip >= 0) & ((u_det + w_det) * flip <= det * flip)
    u, w = safe_div(u_det, det), safe_div(w_det, det)
    t = first_valid((det != 0) & inside, safe_div(t_det, det, INF))
    return t, jnp.stack([1 - u - w, u, w])


TESTS = {"watertight": WATERTIGHT, "Moller-Trumbore": moller_trumbore}


def using(test):
    """Make `test` the meshes' triangle test for the programs traced next."""
    _mesh.barycentric_hit = test
    jax.clear_caches()


def bumpy_screen(camera: rt.Camera, shift: float) -> rt.TriangleMesh:
    """A mesh before `camera` whose corners lie on the lines through its image plane's points
    (i + shift, j + shift) / (width, height), one pixel beyond the image all round, at random
    depths; each cell cut by its rising diagonal (shift 0: pixel-centre rays cross its edges;
    1/2: its corners)."""
    look, u, v = (np.asarray(a, np.float64) for a in camera.frame())
    w, h = camera.width, camera.height
    x, y = np.meshgrid(np.arange(-1, w + 2) + shift, np.arange(-1, h + 2) + shift)
    d = look + (x[..., None] / w - 0.5) * u + (y[..., None] / h - 0.5) * v
    depth = np.random.default_rng(0).uniform(2.0, 3.0, x.shape)[..., None]
    corners = np.asarray(camera.position, np.float64) + depth * d
    i = np.arange(x.size).reshape(x.shape)
    a, b, c, e = i[:-1, :-1], i[:-1, 1:], i[1:, :-1], i[1:, 1:]
    faces = np.concatenate([np.stack(f, -1).reshape(-1, 3) for f in ([a, b, e], [a, e, c])])
    return rt.TriangleMesh(corners.reshape(-1, 3), faces, material=rt.Material(ambient=1.0))


def screen_misses() -> dict[str, int]:
    """Camera rays that see the background through the bumpy screen, through edges and corners."""
    camera = rt.Camera((0.2, -0.1, 4.0), viewdir=(0.1, 0.05, -1.0), width=48, height=32, fov=50.0)
    misses = {}
    for through, shift in (("edges", 0.0), ("corners", 0.5)):
        scene = rt.Scene(
            camera=camera, objects=(bumpy_screen(camera, shift),), lights=(), ambient=1.0
        )
        misses[through] = int(np.sum(np.asarray(rt.render(scene, depth=1)).max(-1) < 1.0))
    return misses


def ball_misses() -> tuple[int, int, bool]:
    """Rays from two points inside a rotated icosphere of 1,280 faces at each of its corners and
    at three points along each edge that meet nothing, the rays cast, and whether they were
    searched through a BVH."""
    ball = trimesh.creation.icosphere(subdivisions=3)
    rotation = trimesh.transformations.random_rotation_matrix(np.random.default_rng(0).random(3))
    corners = ball.vertices @ rotation[:3, :3].T * 1.7 + np.array([0.3, -0.2, 0.1])
    mesh = rt.TriangleMesh(corners.astype(np.float32), ball.faces)
    groups = build_groups((mesh,), (rt.TriangleMesh,), accelerate=True)
    a, b = corners[ball.edges_unique[:, 0]], corners[ball.edges_unique[:, 1]]
    targets = np.concatenate([corners] + [w * a + (1 - w) * b for w in (0.5, 0.37, 0.123)])
    o = np.repeat([[0.3, -0.2, 0.1], [0.5, 0.1, -0.3]], len(targets), axis=0)
    d = np.tile(targets, (2, 1)) - o
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    met = jax.jit(lambda o, d: intersect(groups, o, d, 0.0).mask)(*jnp.asarray((o, d), jnp.float32))
    return int(np.sum(~np.asarray(met))), len(o), groups[0].bvh is not None


def closest_hit_seconds(subdivisions: int, rays: int, rounds: int) -> dict[str, list[float]]:
    """Each test's closest-hit seconds on random rays, per alternated round."""
    ball = trimesh.creation.icosphere(subdivisions=subdivisions)
    mesh = rt.TriangleMesh(ball.vertices.astype(np.float32), ball.faces)
    groups = build_groups((mesh,), (rt.TriangleMesh,), accelerate=True)
    o, d = (jnp.asarray(x, jnp.float32) for x in random_rays(rays))
    closest_t = lambda g, o, d: intersect(g, o, d, 0.0).t
    build = lambda: jax.jit(closest_t).lower(groups, o, d).compile()
    return variant_seconds(TESTS, using, WATERTIGHT, build, (groups, o, d), rounds)


def render_seconds(size: int, rounds: int) -> dict[str, list[float]]:
    """Each test's seconds for `rt.render` of a mirror icosphere of 5,120 faces over a floor
    under a point light (size x size, depth 3), per alternated round."""
    ball = trimesh.creation.icosphere(subdivisions=4)
    mirror = rt.Material(diffuse=0.2, specular=0.5, shininess=40.0, reflective=0.6)
    floor = rt.Material(diffuse=(0.8, 0.7, 0.5), ambient=(0.8, 0.7, 0.5))
    scene = rt.Scene(
        camera=rt.Camera(
            (0.3, 1.5, 4.5), look_at=(0.0, 0.0, 0.0), fov=45.0, width=size, height=size
        ),
        objects=(
            rt.TriangleMesh(ball.vertices, ball.faces, material=mirror),
            rt.Square(
                floor,
                rt.translate(0.0, -1.0, 0.0)
                @ rt.rotate((1.0, 0.0, 0.0), -np.pi / 2)
                @ rt.scale(8.0),
            ),
        ),
        lights=(rt.PointLight((3.0, 4.0, 3.0), constant=1.0, quadratic=0.0),),
        ambient=0.1,
    )
    build = lambda: jax.jit(lambda s: rt.render(s, depth=3)).lower(scene).compile()
    return variant_seconds(TESTS, using, WATERTIGHT, build, (scene,), rounds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--subdivisions", type=int, nargs="+", default=[6, 0])
    parser.add_argument("--rays", type=int, default=65536)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--size", type=int, default=256, help="the render's width and height")
    args = parser.parse_args()
    print("| test | screen: edges, corners (of 1,536 rays) | icosphere | ", end="")
    print(" | ".join(f"{20 * 4**s:,} triangles: Mrays/s" for s in args.subdivisions), "|")
    print("|---|---|---|" + "---|" * len(args.subdivisions))
    times = [closest_hit_seconds(s, args.rays, args.rounds) for s in args.subdivisions]
    for name, test in TESTS.items():
        using(test)
        screen, (ball, of, _) = screen_misses(), ball_misses()
        rates = [f"{args.rays / np.median(t[name]) / 1e6:.3f}" for t in times]
        print(f"| {name} | {screen['edges']}, {screen['corners']} | {ball} of {of:,} | ", end="")
        print(" | ".join(rates), "|")
    using(WATERTIGHT)
    renders = render_seconds(args.size, args.rounds)
    for s, t in [*zip(args.subdivisions, times), (None, renders)]:
        ratio = np.asarray(t["watertight"]) / np.asarray(t["Moller-Trumbore"])
        if s is None:
            what = f"render, {args.size}x{args.size}, depth 3, 5,120 triangles"
            what += f" ({np.median(t['watertight']):.3f} s)"
        else:
            how = "through the BVH" if 20 * 4**s >= BVH_MIN_TRIANGLES else "every triangle"
            what = f"closest hits, {20 * 4**s:,} triangles ({how})"
        print(
            f"{what}: watertight / Moller-Trumbore time, per round "
            f"{ratio.min():.2f} to {ratio.max():.2f}, median {np.median(ratio):.2f}"
        )


if __name__ == "__main__":
    main()
