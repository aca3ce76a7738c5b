"""The corpus's mesh scenes under the default preset and under another (`--compat`, e.g. UT 2026's
k_t^length shadow walk), in the same process.

    python benchmarks/compat_presets.py [--size 128] [--compat ut2026] [--min-triangles 1000]
                                        [--scenes NAME ...]   (needs ../shared/scenes/sbt)

Every corpus scene that loads and holds at least `--min-triangles` triangles (or the named ones),
read under each preset and rendered by `rt.render(scene)` as a user calls it, float32: the first
call (compile and run) and the steady median of 5 of each, the renders alternated, and the ratio
of the steady medians. The images differ by design (the presets' rules differ). A preset's camera
alone can change the image: UT 2026's takes `updir` and `look_at - position` as written, which
on some files frames the model larger (more pixels hit it). So the scene is also read under the
default rules with the preset's camera ("same camera"), and the last ratio is the preset's rules
alone at the same camera rays; "hit" is the fraction of pixels whose primary ray meets an object,
under the default camera and under the preset's.
"""

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
from mesh_renders import SBT, triangles

import raytrace_jax as rt
from raytrace_jax._intersect import build_groups, closest
from raytrace_jax.geometry._shape import kinds_of
from raytrace_jax.io import PRESETS


def steady_pair(scenes: list, repeats: int = 5) -> list[float]:
    """Medians of `repeats` renders of each scene, alternated (the machine's load hits all)."""
    runs = [[] for _ in scenes]
    for _ in range(repeats):
        for scene, times in zip(scenes, runs):
            t0 = time.perf_counter()
            jax.block_until_ready(rt.render(scene))
            times.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in runs]


def same_camera(compat: str) -> rt.Compat:
    """The default preset's rules with `compat`'s camera (its basis and sub-pixel sampling)."""
    preset = PRESETS[compat]
    return dataclasses.replace(
        PRESETS["default"],
        orthogonalize_updir=preset.orthogonalize_updir,
        sampling=preset.sampling,
    )


def hit_fraction(scene: rt.Scene) -> float:
    """The fraction of pixels whose primary ray meets an object."""
    o, d, _ = scene.camera.primary_rays()
    groups = build_groups(scene.objects, kinds_of(scene.objects), accelerate=True)
    return float(jnp.mean(closest(groups, o, d, 0.0)[0]))


def main(size: int, compat: str, least: int, names: list[str] | None):
    print(f"| scene | triangles | hit: default, {compat} | default first s | {compat} first s "
          f"| default steady s | same camera steady s | {compat} steady s | ratio "
          f"| ratio, same camera |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for path in sorted(SBT.glob("*.ray")) if not names else [SBT / n for n in names]:
        presets = ("default", same_camera(compat), compat)
        try:
            scenes = [rt.load_scene(path, compat=c, width=size) for c in presets]
        except rt.SceneError:
            continue
        if triangles(scenes[0]) < least:
            continue
        firsts = []
        for scene in scenes:
            t0 = time.perf_counter()
            jax.block_until_ready(rt.render(scene))
            firsts.append(time.perf_counter() - t0)
        steady = steady_pair(scenes)
        hits = f"{hit_fraction(scenes[0]):.2f}, {hit_fraction(scenes[2]):.2f}"
        print(f"| {path.name} | {triangles(scenes[0]):,} | {hits} | "
              f"{firsts[0]:.2f} | {firsts[2]:.2f} | {steady[0]:.3f} | {steady[1]:.3f} | "
              f"{steady[2]:.3f} | {steady[2] / steady[0]:.2f}x | {steady[2] / steady[1]:.2f}x |",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--compat", default="ut2026")
    parser.add_argument("--min-triangles", type=int, default=1000)
    parser.add_argument("--scenes", nargs="+")
    args = parser.parse_args()
    main(args.size, args.compat, args.min_triangles, args.scenes)
