"""Closest-hit throughput of the mesh BVH and, where installed, of Embree and Mitsuba 3.

    python benchmarks/bvh_throughput.py [--subdivisions 6] [--rays 65536] [--coherent]
        [--packets 8 1]

Random rays (origins on a sphere of radius 3, aimed near the centre) against a trimesh icosphere
(subdivisions 6: 81,920 triangles); with `--coherent`, a
pinhole camera's rays instead (one eye at distance 3, a square grid of sqrt(rays) x sqrt(rays)
pixels in scanline order over a 45-degree field, 57% of which the sphere covers). Prints build time,
Mrays/s (median of 5, float32, this machine) for each packet width (`geometry/_bvh.py`'s `PACKET`: 8,
the default, and 1, a ray per pair), and, in the same process, Embree's (embreex through
trimesh, `bench` extra) and Mitsuba 3's (`ray_intersect`, LLVM backend) where importable, with
the time ratios and how often the hits agree. Then the every-hit search of UT 2026 shadow rays
(`bvh_crossings`: one traversal collecting each triangle a ray meets, up to `CROSSING_SLOTS`) on
the same rays, against the closest-hit search at the default packet width, and how often it
finds the sphere's two crossings where the closest-hit search hits.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import trimesh
from _timing import first_and_median

import raytrace_jax as rt
from raytrace_jax._intersect import CROSSING_SLOTS, _crossing_items, build_groups, intersect
from raytrace_jax.geometry import _bvh


def random_rays(n: int) -> tuple[np.ndarray, np.ndarray]:
    """n rays (origins, unit directions; float64) from a sphere of radius 3, aimed near the
    centre."""
    rng = np.random.default_rng(0)
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.normal(size=(n, 3)) * 0.5 - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def camera_rays(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A pinhole camera's rays (origins, unit directions; float64): the eye at (0, 0, 3) looking
    at the centre, a side x side grid of pixel centres (side = floor(sqrt(n))), 45-degree field."""
    side = int(np.sqrt(n))
    half = np.tan(np.radians(45) / 2)
    u = (np.arange(side) + 0.5) / side * 2 - 1
    x, y = np.meshgrid(u * half, -u * half)
    d = np.stack([x, y, -np.ones_like(x)], -1).reshape(-1, 3)
    o = np.broadcast_to([0.0, 0.0, 3.0], d.shape).copy()
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def caster(mesh: rt.TriangleMesh):
    """The jitted closest-hit distance (inf for a miss) of rays (n, 3) against `mesh`."""
    groups = build_groups((mesh,), (rt.TriangleMesh,), accelerate=True)

    def nearest_t(o, d):
        hit = intersect(groups, o, d, 0.0)
        return jnp.where(hit.mask, hit.t, jnp.inf)

    return jax.jit(nearest_t)


def crossings_caster(mesh: rt.TriangleMesh):
    """The jitted count of triangles each ray (n, 3) meets beyond 0 (`bvh_crossings`)."""
    (group,) = build_groups((mesh,), (rt.TriangleMesh,), accelerate=True)
    far = lambda o: jnp.full(o.shape[0], jnp.inf, o.dtype)
    return jax.jit(lambda o, d: _crossing_items(group, o, d, 0.0, far(o), CROSSING_SLOTS)[0])


def main(subdivisions: int, n: int, coherent: bool = False, packets=(8, 1)):
    ball = trimesh.creation.icosphere(subdivisions=subdivisions)
    t0 = time.perf_counter()
    mesh = rt.TriangleMesh(ball.vertices, ball.faces)  # builds the BVH layout
    build = time.perf_counter() - t0
    o, d = camera_rays(n) if coherent else random_rays(n)
    n = len(o)
    oj, dj = jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32)
    print(
        f"{len(ball.faces)} triangles, {n} {'camera' if coherent else 'random'} rays: "
        f"BVH build {build:.1f} s"
    )
    ours, default_packet = [], _bvh.PACKET
    for packet in packets:
        _bvh.PACKET = packet
        closest = caster(mesh)
        _, _, seconds = first_and_median(lambda: closest(oj, dj), repeats=5)
        t = np.asarray(closest(oj, dj))
        print(
            f"packets of {packet}: {n / seconds / 1e6:.3f} Mrays/s (median of 5), "
            f"{np.isfinite(t).mean():.1%} hit"
        )
        ours.append((packet, seconds, t))
    _bvh.PACKET = default_packet
    crossings = crossings_caster(mesh)
    _, _, every = first_and_median(lambda: crossings(oj, dj), repeats=5)
    count = np.asarray(crossings(oj, dj))
    line = f"every hit (bvh_crossings): {n / every / 1e6:.3f} Mrays/s (median of 5)"
    nearest = {packet: (seconds, t) for packet, seconds, t in ours}.get(default_packet)
    if nearest is not None:  # against the closest hit at the default packet width
        two = np.mean(count[np.isfinite(nearest[1])] == 2)
        line += f", {every / nearest[0]:.2f}x the closest hit's time, 2 crossings on {two:.2%}"
    print(line)
    for name, cast in (("Embree", embree_cast), ("Mitsuba", mitsuba_cast)):
        try:
            their_seconds, t_theirs, how = cast(ball, o, d)
        except ImportError as e:
            print(f"{name} not available ({e}): no comparison")
            continue
        print(f"{name} ({how}; median of 5 after its build): {n / their_seconds / 1e6:.3f} Mrays/s")
        for packet, seconds, t in ours:
            same = np.isfinite(t) == np.isfinite(t_theirs)
            both = np.isfinite(t) & np.isfinite(t_theirs)
            worst = np.max(np.abs(t[both] - t_theirs[both]) / t_theirs[both])
            print(
                f"packets of {packet} against {name}: time ratio {their_seconds / seconds:.3f}, "
                f"same hit/miss on {same.mean():.4%}, max relative t difference {worst:.1e}"
            )


def embree_cast(ball, o, d):
    """Embree's median seconds and hit distances (inf for a miss) of the rays, through trimesh."""
    import embreex  # noqa: F401
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    embree = RayMeshIntersector(ball)  # its first call builds Embree's scene: not counted
    hits, _, seconds = first_and_median(
        lambda: embree.intersects_location(o, d, multiple_hits=False), repeats=5
    )
    locations, index_ray, _ = hits
    t = np.full(len(o), np.inf)
    t[index_ray] = np.linalg.norm(locations - o[index_ray], axis=1)
    return seconds, t, "trimesh's wrapper, its Python overhead included"


def mitsuba_cast(ball, o, d):
    """Mitsuba 3's median seconds and hit distances of the rays (`ray_intersect`, float32)."""
    from vs_mitsuba import mitsuba

    try:
        mi = mitsuba()
    except (ImportError, AttributeError) as e:  # no libLLVM: the variant does not start
        raise ImportError(str(e).splitlines()[0]) from e
    mesh = mi.Mesh("ball", len(ball.vertices), len(ball.faces))
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.asarray(ball.vertices, np.float32).ravel())
    params["faces"] = mi.UInt32(np.asarray(ball.faces, np.uint32).ravel())
    params.update()
    scene = mi.load_dict({"type": "scene", "ball": mesh})
    rays = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))

    def cast():
        si = scene.ray_intersect(rays)
        return np.where(np.asarray(si.is_valid()), np.asarray(si.t), np.inf)

    t, _, seconds = first_and_median(cast, repeats=5)
    return seconds, t, "ray_intersect, LLVM backend, the copy of its t to NumPy included"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--subdivisions", type=int, default=6)
    parser.add_argument("--rays", type=int, default=65536)
    parser.add_argument("--coherent", action="store_true", help="a camera's rays, not random")
    parser.add_argument("--packets", type=int, nargs="+", default=[8, 1], help="packet widths")
    args = parser.parse_args()
    main(args.subdivisions, args.rays, args.coherent, args.packets)
