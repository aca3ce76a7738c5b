"""What a scene of many objects pays to compile: the first three `rt.render` calls of
`many_spheres.spheres(count, 256)` at depth 3, each count in a fresh process.

    python benchmarks/many_objects_compile.py [--counts 10 100 1000] [--size 256]

The first render compiles the program at capacity 1.0 and remembers the buffer the scene needs;
the second compiles the program at that buffer; the third reuses it. The image's sum beside the
times shows that the programs compared agree (run this script against two trees to compare).
"""

import argparse
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
import raytrace_jax as rt
from many_spheres import spheres
scene = spheres(int(sys.argv[2]), int(sys.argv[3]))
times = []
for _ in range(3):
    t = time.perf_counter()
    image = np.asarray(rt.render(scene, depth=3))
    times.append(time.perf_counter() - t)
print(" | ".join(f"{x:.2f}" for x in times), "|", f"{float(image.sum()):.6f}")
"""


def main(counts: list[int], size: int) -> None:
    here = str(Path(__file__).resolve().parent)
    print(f"{size}x{size}, depth 3, float32; seconds; a fresh process per row")
    print("| spheres | first render | second render | third | image sum |")
    print("|---|---|---|---|---|")
    for count in counts:
        args = [sys.executable, "-c", CHILD, here, str(count), str(size)]
        out = subprocess.run(args, capture_output=True, text=True, check=True).stdout
        print(f"| {count} | {out.strip()} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 100, 1000])
    parser.add_argument("--size", type=int, default=256)
    args = parser.parse_args()
    main(args.counts, args.size)
