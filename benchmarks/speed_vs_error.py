"""Speed against error: compile time, steady-state time, memory and error of each render setting.

    python benchmarks/speed_vs_error.py [--size 256] [--out benchmarks/out]

Scenes: the showcase, a corpus scene with refraction (aashish-sheshadri_sphere_refract.ray), a corpus
mesh (StormyEmery_dragon.ray; both skipped without ../shared) and 100 spheres. Around the default
setting (float32, depth 5, spp 1, capacity 1.0, BVH on) one knob at a time is swept: depth, spp,
precision, capacity (inf: the dense, uncompacted tree), BVH off. Each row: compile time, median of
3 steady renders, XLA's compiled-buffer size (arguments + outputs + temporaries), rays dropped by a
too small buffer (`render` would retry; here the loss shows as error), and the error against a
float64, depth-10, spp-16 reference: RMSE, PSNR (peak 1) and mean CIEDE2000 (colour-science, on the
image clipped to [0, 1] as linear sRGB). Writes a table (markdown) and the Pareto plot per scene.
"""

import argparse
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "scenes" / "sbt"
sys.path.insert(0, str(ROOT / "examples"))

import colour  # noqa: E402
from _plot import pyplot  # noqa: E402
from showcase import showcase_scene  # noqa: E402

import raytrace_jax as rt  # noqa: E402
from raytrace_jax._programs import TraceOptions, render_program  # noqa: E402
from raytrace_jax._scene import Features  # noqa: E402

DEFAULT = dict(depth=5, spp=1, precision="float32", capacity=1.0, bvh=True)
SWEEP = [
    {},
    dict(depth=1),
    dict(depth=2),
    dict(depth=3),
    dict(depth=8),
    dict(spp=4),
    dict(spp=9),
    dict(precision="float64"),
    dict(capacity=0.5),
    dict(capacity=0.35),
    dict(capacity=0.2),
    dict(capacity=math.inf),
    dict(bvh=False),
]
REFERENCE = dict(depth=10, spp=16, precision="float64", capacity=1.0, bvh=True)


def spheres_100(size: int) -> rt.Scene:
    """A 10 x 10 grid of spheres (a third mirror-like, a third glass) on a diffuse ground."""
    rng = np.random.default_rng(0)
    objects = [
        rt.Square(
            rt.Material(diffuse=0.6, ambient=0.6),
            rt.translate(0, -0.5, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(40),
        )
    ]
    for i in range(100):
        x, z = (i % 10 - 4.5) * 1.1, (i // 10 - 7.0) * 1.1
        colour_ = rng.uniform(0.2, 0.9, 3)
        kind = i % 3
        material = rt.Material(
            diffuse=colour_ * (kind != 2),
            ambient=colour_ * 0.3,
            specular=0.5,
            shininess=60,
            reflective=0.6 if kind == 1 else 0.05 * (kind == 2),
            transmissive=0.85 if kind == 2 else 0.0,
            index=1.5,
        )
        objects.append(rt.Sphere(material, center=(x, 0.0, z), radius=0.45))
    lights = (
        rt.PointLight((3.0, 8.0, 4.0), (0.9, 0.9, 0.85), constant=1.0, linear=0.0, quadratic=0.002),
        rt.DirectionalLight((-0.3, -1.0, -0.5), (0.3, 0.3, 0.35)),
    )
    cam = rt.Camera((0, 4.5, 5.0), look_at=(0, 0, -4.0), fov=50, width=size, height=size)
    return rt.Scene(cam, tuple(objects), lights, ambient=0.1)


def scenes(size: int) -> dict:
    """name -> function building the scene in the current precision."""
    out = {"showcase": lambda: showcase_scene(size, size)}
    for name, file in (
        ("sphere_refract", "aashish-sheshadri_sphere_refract"),
        ("dragon (mesh)", "StormyEmery_dragon"),
    ):
        path = CORPUS / f"{file}.ray"
        if path.exists():
            out[name] = lambda path=path: rt.load_scene(path, width=size, height=size)
    out["100 spheres"] = lambda: spheres_100(size)
    return out


def run(build, setting):
    """(image, compile s, steady s, compiled MB, dropped rays) of one setting."""
    with jax.enable_x64(setting["precision"] == "float64"):
        scene = build()
        options = TraceOptions(
            Features.of(scene), setting["depth"], setting["capacity"], 0.0, setting["bvh"]
        )
        t0 = time.perf_counter()
        compiled = render_program.lower(scene, options, setting["spp"], None).compile()
        compile_s = time.perf_counter() - t0
        mem = compiled.memory_analysis()
        mb = (
            mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
        ) / 2**20
        image, record = jax.block_until_ready(compiled(scene))
        dropped = record.dropped
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(scene))
            times.append(time.perf_counter() - t0)
        return np.asarray(image, np.float64), compile_s, float(np.median(times)), mb, int(dropped)


def errors(image, reference):
    """RMSE, PSNR (peak 1) and mean CIEDE2000 of a linear image against the reference."""
    rmse = float(np.sqrt(np.mean((image - reference) ** 2)))
    psnr = math.inf if rmse == 0 else 20 * math.log10(1.0 / rmse)

    def lab(x):
        xyz = colour.RGB_to_XYZ(np.clip(x, 0, 1), colour.RGB_COLOURSPACES["sRGB"])
        return colour.XYZ_to_Lab(xyz)

    de = float(np.mean(colour.delta_E(lab(image), lab(reference), method="CIE 2000")))
    return rmse, psnr, de


def pareto(points):
    """Indices of the points no other point beats in both time and error."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def label(change: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in change.items()) or "default"


def main(size: int, out: Path):
    plt = pyplot()

    out.mkdir(parents=True, exist_ok=True)
    built = scenes(size)
    fig, axes = plt.subplots(1, len(built), figsize=(5 * len(built), 4.2), squeeze=False)
    lines = [
        f"{size}x{size}, {jax.devices()[0].device_kind}, {len(jax.devices())} device(s); "
        "default: " + label(DEFAULT),
        "",
        "| scene | setting | compile s | steady s | MB | dropped | RMSE | PSNR dB | CIEDE2000 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    for ax, (name, build) in zip(axes[0], built.items()):
        reference = run(build, REFERENCE)[0]
        points, names = [], []
        for change in SWEEP:
            if change == dict(bvh=False) and "mesh" not in name:
                continue
            image, compile_s, steady, mb, dropped = run(build, {**DEFAULT, **change})
            rmse, psnr, de = errors(image, reference)
            row = (
                f"| {name} | {label(change)} | {compile_s:.1f} | {steady:.3f} | {mb:.0f} | "
                f"{dropped} | {rmse:.2e} | {psnr:.1f} | {de:.3f} |"
            )
            print(row, flush=True)
            lines.append(row)
            points.append((steady, max(rmse, 1e-9)))
            names.append(label(change))
        front = pareto(points)
        ax.scatter(*zip(*points), c="0.6", s=18)
        ax.plot(*zip(*(points[i] for i in front)), "o-", c="C3", ms=4, label="Pareto front")
        for (t, e), text in zip(points, names):
            ax.annotate(text, (t, e), fontsize=6, xytext=(3, 2), textcoords="offset points")
        ax.set(
            xscale="log", yscale="log", xlabel="steady-state render (s)", ylabel="RMSE", title=name
        )
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "speed_vs_error.png", dpi=130)
    (out / "speed_vs_error.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'speed_vs_error.png'} and {out / 'speed_vs_error.md'}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out")
    args = parser.parse_args()
    main(args.size, args.out)
