"""Steady-state render time with XLA:CPU's default fusion emitters and with the classic ones.

    python benchmarks/xla_cpu_flags.py

Each configuration runs in its own process (XLA_FLAGS is read when the backend starts); prints the
median of 5 renders after a warm-up, for the showcase (512x512, depth 5) and for
examples/scenes/mesh_and_quadrics.ray (256x256, depth 5). The images are compared too.
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHILD = r"""
import sys, time, numpy as np, jax
sys.path.insert(0, sys.argv[1] + "/examples")
import raytrace_jax as rt
from showcase import showcase_scene
mesh = sys.argv[1] + "/examples/scenes/mesh_and_quadrics.ray"
scenes = {"showcase 512x512": showcase_scene(512, 512),
          "mesh_and_quadrics 256x256": rt.load_scene(mesh, width=256)}
out = {}
for name, scene in scenes.items():
    t0 = time.perf_counter()
    image = jax.block_until_ready(rt.render(scene, depth=5))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(rt.render(scene, depth=5))
        runs.append(time.perf_counter() - t0)
    print(f"{name}: first {first:.2f} s, median {np.median(runs):.3f} s")
    out[name] = np.asarray(image)
np.savez(sys.argv[2], **out)
"""


def run(flags: str, path: str) -> None:
    env = dict(os.environ, XLA_FLAGS=flags)
    subprocess.run([sys.executable, "-c", CHILD, str(ROOT), path], env=env, check=True)


if __name__ == "__main__":
    import numpy as np

    with tempfile.TemporaryDirectory() as tmp:
        for label, flags in (
            ("default emitters", ""),
            ("classic emitters", "--xla_cpu_use_fusion_emitters=false"),
        ):
            print(f"-- {label} (XLA_FLAGS={flags!r})", flush=True)
            run(flags, f"{tmp}/{label[0]}.npz")
        a, b = np.load(f"{tmp}/d.npz"), np.load(f"{tmp}/c.npz")
        for name in a.files:
            print(
                f"{name}: max |difference| between the two builds {np.abs(a[name] - b[name]).max():.2e}"
            )
