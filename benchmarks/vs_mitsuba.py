"""Against Mitsuba 3 on this machine, in one run: time to a given error, and ray-cast throughput.

    python benchmarks/vs_mitsuba.py [--size 256] [--out benchmarks/out]   (tables; vs_mitsuba.png)
    python benchmarks/vs_mitsuba.py --casts-only                          (part 2's table only)

Needs the `bench` extra plus Mitsuba (`pip install mitsuba`; its CPU variant `llvm_ad_rgb` needs
libLLVM >= 17, e.g. `apt-get install libllvm19`: DRJIT_LIBLLVM_PATH, else the newest in
/usr/lib/x86_64-linux-gnu. With LLVM 15 its path tracer stops in LLVM's instruction selection,
`fminimum`; its `ray_intersect` runs, as in `bvh_throughput.py`).

1. The showcase's geometry (ground, back wall, mirror, glass and diffuse spheres, a point light) in
   our Whitted tracer and in Mitsuba's path tracer (max_depth 6). The two solve different light
   transport, so each is measured against its own converged image: ours float64, depth 10, spp 64;
   Mitsuba's 1024 spp. For each, RMSE and steady-state time per sample count, and the time to
   reach a relative RMSE (RMSE / mean of the converged image) of 0.1, 0.05 and 0.02 (interpolated
   in log-log; '-' if not reached).
2. Closest-hit ray casts on a UV sphere of about 100k triangles: our BVH (packets of 8 rays, the
   default, and of 1: random rays share few nodes), Mitsuba's `ray_intersect` and Embree
   (embreex), Mrays/s on the same random rays, and how often their hits agree. A camera's rays:
   `bvh_throughput.py --coherent`.
"""

import argparse
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

from _plot import pyplot  # noqa: E402
from showcase import showcase_scene  # noqa: E402

import raytrace_jax as rt  # noqa: E402

TARGETS = (0.1, 0.05, 0.02)  # relative RMSE: the two images differ in overall brightness


def mitsuba():
    """Mitsuba 3 on its LLVM backend, with the newest libLLVM found unless DRJIT_LIBLLVM_PATH
    names one."""
    found = sorted(
        Path("/usr/lib/x86_64-linux-gnu").glob("libLLVM-*.so"),
        key=lambda p: int(p.name[len("libLLVM-") : -len(".so")].split(".")[0]),
    )
    if found:
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", str(found[-1]))
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    return mi


def median(fn, repeats=3):
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def sensor(mi, size: int, eye, target, fov: float, spp: int | None = None) -> dict:
    """A square pinhole camera of `size` pixels at `eye` looking at `target` (vertical `fov`
    degrees, up +y), a box-filtered float RGB film; `spp` samples a pixel (None: the
    sampler's default, set per render)."""
    sampler = {"type": "independent"} | ({} if spp is None else {"sample_count": spp})
    return {
        "type": "perspective",
        "fov": fov,
        "fov_axis": "y",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=list(eye), target=list(target), up=[0, 1, 0]
        ),
        "film": {
            "type": "hdrfilm",
            "width": size,
            "height": size,
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
            "component_format": "float32",
        },
        "sampler": sampler,
    }


def mitsuba_scene(mi, size: int):
    """The showcase in Mitsuba: rectangles span [-1, 1]^2, so half our squares' scales."""
    T = mi.ScalarTransform4f
    rgb = lambda *v: {"type": "rgb", "value": list(v)}
    return mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 6},
            "sensor": sensor(mi, size, (0, 1.3, 6), (0, -0.2, -0.5), 45),
            "ground": {
                "type": "rectangle",
                "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(12),
                "bsdf": {"type": "diffuse", "reflectance": rgb(0.6, 0.6, 0.6)},
            },
            "back": {
                "type": "rectangle",
                "to_world": T().translate([0, 5, -8]).scale([12, 6, 1]),
                "bsdf": {"type": "diffuse", "reflectance": rgb(0.25, 0.35, 0.55)},
            },
            "mirror": {
                "type": "sphere",
                "center": [-1.6, 0.0, -1.5],
                "radius": 1.0,
                "bsdf": {"type": "conductor"},
            },
            "glass": {
                "type": "sphere",
                "center": [0.55, -0.2, 0.4],
                "radius": 0.8,
                "bsdf": {"type": "dielectric", "int_ior": 1.5},
            },
            "diffuse": {
                "type": "sphere",
                "center": [1.9, -0.35, -1.6],
                "radius": 0.65,
                "bsdf": {"type": "diffuse", "reflectance": rgb(0.8, 0.2, 0.15)},
            },
            "light": {"type": "point", "position": [4, 6, 5], "intensity": rgb(30, 28, 26)},
        }
    )


def time_to(errors: dict[int, tuple[float, float]], target: float) -> str:
    """Seconds to reach `target` RMSE, interpolated in log-log between measured sample counts."""
    pts = sorted(errors.values())  # (seconds, rmse) by time
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if e0 <= target:
            return f"{t0:.3f}"
        if e1 <= target:
            a = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return f"{math.exp(math.log(t0) + a * (math.log(t1) - math.log(t0))):.3f}"
    return f"{pts[0][0]:.3f}" if pts and pts[0][1] <= target else "-"


def rmse(a, reference) -> float:
    """RMSE relative to the reference's mean value."""
    a, reference = np.asarray(a, np.float64), np.asarray(reference, np.float64)
    return float(np.sqrt(np.mean((a - reference) ** 2)) / np.mean(reference))


def convergence(size: int):
    mi = mitsuba()
    print(f"## Time to error, {size}x{size}, {os.cpu_count()} cores\n", flush=True)
    with jax.enable_x64(True):
        ours_ref = np.asarray(rt.render(showcase_scene(size, size), depth=10, spp=64))
    scene = showcase_scene(size, size)
    ours = {}
    for spp in (1, 4, 9, 16, 36):
        render = lambda spp=spp: jax.block_until_ready(rt.render(scene, depth=5, spp=spp))
        ours[spp] = (median(render), rmse(render(), ours_ref))
    mscene = mitsuba_scene(mi, size)
    theirs_ref = np.asarray(mi.render(mscene, spp=1024, seed=99))
    theirs = {}
    for spp in (1, 4, 16, 64, 256):
        render = lambda spp=spp: np.asarray(mi.render(mscene, spp=spp, seed=7))
        theirs[spp] = (median(render), rmse(render(), theirs_ref))
    print("| renderer | spp | steady s | relative RMSE vs own converged image |\n|---|---|---|---|")
    for name, table in (("raytrace_jax Whitted, depth 5, f32", ours), ("Mitsuba path", theirs)):
        for spp, (t, e) in table.items():
            print(f"| {name} | {spp} | {t:.3f} | {e:.2e} |")
    print("\n| renderer | " + " | ".join(f"s to rel. RMSE {x}" for x in TARGETS) + " |")
    print("|---|" + "---|" * len(TARGETS))
    for name, table in (("raytrace_jax", ours), ("Mitsuba path", theirs)):
        print(f"| {name} | " + " | ".join(time_to(table, x) for x in TARGETS) + " |")
    print(flush=True)
    return {"raytrace_jax (Whitted)": ours, "Mitsuba 3 (path)": theirs}


def ray_casts(n: int, n_ours: int):
    import trimesh

    from raytrace_jax._intersect import build_groups, intersect
    from raytrace_jax.geometry import _bvh

    ball = trimesh.creation.uv_sphere(radius=1.0, count=[160, 160])
    rng = np.random.default_rng(0)
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.normal(size=(n, 3)) * 0.5 - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    print(
        f"## Closest-hit ray casts: {len(ball.faces)} triangles, random rays (ours: the first "
        f"{n_ours} of them)\n"
    )
    print("| caster | Mrays/s | hits agree with Embree |\n|---|---|---|")

    mesh = rt.TriangleMesh(ball.vertices, ball.faces)
    groups = build_groups((mesh,), (rt.TriangleMesh,), accelerate=True)
    oj, dj = jnp.asarray(o[:n_ours], jnp.float32), jnp.asarray(d[:n_ours], jnp.float32)
    rows, default = [], _bvh.PACKET
    for packet in (8, 1):  # the default, and a ray per pair (random rays share few nodes)
        _bvh.PACKET = packet
        ours = jax.jit(lambda o, d: intersect(groups, o, d, 0.0).mask)
        seconds = median(lambda: jax.block_until_ready(ours(oj, dj))) * n / n_ours
        rows.append((f"raytrace_jax BVH, packets of {packet} (float32)", seconds, ours(oj, dj)))
    _bvh.PACKET = default

    from bvh_throughput import mitsuba_cast  # its mesh and rays in Mitsuba, median of 5

    mi_seconds, mi_t, _ = mitsuba_cast(ball, o, d)
    mi_hit = np.isfinite(mi_t)
    rows.append(("Mitsuba ray_intersect", mi_seconds, mi_hit))
    try:
        import embreex.rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh as EmbreeMesh

        scene = rtcs.EmbreeScene()
        EmbreeMesh(scene, np.asarray(ball.vertices[ball.faces], np.float32))
        o32, d32 = o.astype(np.float32), d.astype(np.float32)
        embree_seconds = median(lambda: scene.run(o32, d32))
        embree_hit = scene.run(o32, d32) >= 0
        rows.append(("Embree 4 (embreex)", embree_seconds, embree_hit))
    except ImportError:
        embree_hit = None
    for name, s, hit in rows:
        m = len(hit)
        agree = "-" if embree_hit is None else f"{np.mean(hit == embree_hit[:m]):.4%}"
        print(f"| {name} | {n / s / 1e6:.3f} | {agree} |")
    print(flush=True)
    return {name: n / s / 1e6 for name, s, _ in rows}


def plot(curves: dict, throughput: dict, path: Path):
    """Relative RMSE against time per renderer (log-log), and ray-cast throughput."""
    plt = pyplot()

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, table in curves.items():
        times, errors = zip(*table.values())
        a.plot(times, errors, "o-", label=name)
        for spp, (t, e) in table.items():
            a.annotate(f"{spp} spp", (t, e), fontsize=6, xytext=(3, 2), textcoords="offset points")
    a.set(
        xscale="log",
        yscale="log",
        xlabel="steady-state render (s)",
        ylabel="relative RMSE vs own converged image",
        title="time to error (showcase)",
    )
    a.legend(fontsize=7)
    b.barh(
        list(throughput),
        list(throughput.values()),
        color=["C3", "C1", "C0", "C2"][: len(throughput)],
    )
    b.set(
        xscale="log", xlabel="Mrays/s (closest hit, log scale)", title="ray casts, ~100k triangles"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    print(f"wrote {path}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--rays", type=int, default=1 << 20)
    parser.add_argument("--rays-ours", type=int, default=1 << 16)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out")
    parser.add_argument("--casts-only", action="store_true", help="part 2 only: no renders")
    args = parser.parse_args()
    if args.casts_only:
        ray_casts(args.rays, args.rays_ours)
    else:
        curves = convergence(args.size)
        plot(curves, ray_casts(args.rays, args.rays_ours), args.out / "vs_mitsuba.png")
