"""The corpus's mesh scenes under the default preset and under another (`--compat`, e.g. UT 2026's
k_t^length shadow walk), in the same process.

    python benchmarks/compat_presets.py [--size 128] [--compat ut2026] [--min-triangles 1000]
                                        [--scenes NAME ...]   (needs ../shared/scenes/sbt)

Every corpus scene that loads and holds at least `--min-triangles` triangles (or the named ones),
read under each preset and rendered by `rt.render(scene)` as a user calls it, float32: the first
call (compile and run) and the steady median of 5 of each, the presets' renders alternated, and
the ratio of the steady medians. The images differ by design (the presets' rules differ).
"""

import argparse
import time

import jax
import numpy as np
from mesh_renders import SBT, triangles

import raytrace_jax as rt


def steady_pair(scenes: list, repeats: int = 5) -> list[float]:
    """Medians of `repeats` renders of each scene, alternated (the machine's load hits both)."""
    runs = [[] for _ in scenes]
    for _ in range(repeats):
        for scene, times in zip(scenes, runs):
            t0 = time.perf_counter()
            jax.block_until_ready(rt.render(scene))
            times.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in runs]


def main(size: int, compat: str, least: int, names: list[str] | None):
    print(f"| scene | triangles | default first s | {compat} first s | default steady s "
          f"| {compat} steady s | ratio |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for path in sorted(SBT.glob("*.ray")) if not names else [SBT / n for n in names]:
        try:
            scenes = [rt.load_scene(path, compat=c, width=size) for c in ("default", compat)]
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
        print(f"| {path.name} | {triangles(scenes[0]):,} | {firsts[0]:.2f} | {firsts[1]:.2f} | "
              f"{steady[0]:.3f} | {steady[1]:.3f} | {steady[1] / steady[0]:.2f}x |", flush=True)  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--compat", default="ut2026")
    parser.add_argument("--min-triangles", type=int, default=1000)
    parser.add_argument("--scenes", nargs="+")
    args = parser.parse_args()
    main(args.size, args.compat, args.min_triangles, args.scenes)
