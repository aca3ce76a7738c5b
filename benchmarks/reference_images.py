"""PSNR of the `ut2026` preset against the UT 2026 reference binary's images.

    python benchmarks/reference_images.py [NAME ...]

Renders every scene of ../shared/scenes/sbt/reference_ut2026 at its size (512x512), depth 5, in
float64, encodes raw 8-bit (truncation, no gamma) and prints a Markdown table row per scene.
"""

import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import raytrace_jax as rt  # noqa: E402

SBT = Path(__file__).resolve().parents[2] / "shared/scenes/sbt"


def compare(name: str) -> str:
    ref = rt.read_image(SBT / "reference_ut2026" / f"{name}.std.png", encoding="raw")[..., :3]
    t0 = time.perf_counter()
    scene = rt.load_scene(
        SBT / f"{name}.ray", compat="ut2026", width=ref.shape[1], height=ref.shape[0]
    )
    image = np.asarray(rt.render(scene, depth=5))
    seconds = time.perf_counter() - t0
    ours = np.floor(255 * np.clip(image, 0, 1)).astype(int)
    theirs = np.round(255 * ref).astype(int)
    diff = np.abs(ours - theirs).max(axis=-1)
    mse = np.mean((ours - theirs) ** 2.0)
    psnr = "exact" if mse == 0 else f"{10 * np.log10(255**2 / mse):.1f}"
    return (
        f"| {name} | {psnr} | {int((diff > 0).sum())} | {int((diff > 2).sum())} | "
        f"{int(diff.max())} | {seconds:.1f} |"
    )


if __name__ == "__main__":
    if not SBT.exists():
        sys.exit(f"{SBT} not found")
    names = sys.argv[1:] or sorted(
        p.name.removesuffix(".std.png") for p in (SBT / "reference_ut2026").glob("*.std.png")
    )
    print(
        "| scene | PSNR (dB) | pixels differing | by more than 2 levels | max difference | "
        "seconds (compile + render, 2 cores) |"
    )
    print("|---|---|---|---|---|---|")
    for name in names:
        print(compare(name), flush=True)
