"""Whole renders of the corpus's mesh scenes with the BVH traversal's packets of 8 rays (the
default) and of 1, in the same process.

    python benchmarks/mesh_renders.py [--size 256] [--min-triangles 1000] [--packets 8 1]
                                      [--scenes NAME ...]   (needs ../shared/scenes/sbt)

Every corpus scene that loads and holds at least `--min-triangles` triangles (or the named ones),
rendered by `rt.render(scene)` as a user calls it, float32: the first call (compile and run) and
the steady median of 5 for each packet width (`geometry/_bvh.py`'s `PACKET`), the
ratio of each median to the first width's, and the largest pixel difference from it. A render's
rays come in pixel order, so a packet's rays are neighbours at every level.
"""

import argparse
from pathlib import Path

import jax
import numpy as np
from _timing import first_and_median

import raytrace_jax as rt
from raytrace_jax.geometry import _bvh

SBT = Path(__file__).resolve().parents[2] / "shared" / "scenes" / "sbt"


def triangles(scene: rt.Scene) -> int:
    return sum(o.faces.shape[0] for o in scene.objects if isinstance(o, rt.TriangleMesh))


def mesh_scenes(size: int, least: int, names: list[str] | None):
    """(name, scene, triangles) of the corpus scenes with at least `least` triangles."""
    for path in sorted(SBT.glob("*.ray")) if not names else [SBT / n for n in names]:
        try:
            scene = rt.load_scene(path, width=size)
        except rt.SceneError:
            continue
        count = triangles(scene)
        if count >= least:
            yield path.name, scene, count


def main(size: int, least: int, packets: list[int], names: list[str] | None):
    print(
        f"| scene | triangles | {' | '.join(f'packets of {p}: first s, steady s' for p in packets)} "
        f"| steady ratio to packets of {packets[0]} | max pixel difference |"
    )
    print("|---|---|" + "---|" * (len(packets) + 2))
    for name, scene, count in mesh_scenes(size, least, names):
        cells, images, steady = [], [], []
        for packet in packets:
            _bvh.PACKET = packet
            jax.clear_caches()  # a new program for each width
            image, first, seconds = first_and_median(lambda: rt.render(scene), repeats=5)
            cells.append(f"{first:.2f}, {seconds:.3f}")
            images.append(np.asarray(image))
            steady.append(seconds)
        ratios = " / ".join(f"{s / steady[0]:.2f}" for s in steady[1:])
        worst = max(float(np.max(np.abs(i - images[0]))) for i in images)
        print(f"| {name} | {count:,} | {' | '.join(cells)} | {ratios} | {worst:.1e} |", flush=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--min-triangles", type=int, default=1000)
    parser.add_argument("--packets", type=int, nargs="+", default=[8, 1])
    parser.add_argument("--scenes", nargs="+")
    args = parser.parse_args()
    main(args.size, args.min_triangles, args.packets, args.scenes)
