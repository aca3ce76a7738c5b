"""The CLI as a user runs it: `raytrace-jax render` of a scene file, each run a fresh process,
the first compiling into an empty compile cache and the later ones reading it.

    python benchmarks/cli_runs.py [SCENE.ray] [--runs 4] [--width 512]

Prints each run's wall time (the process, from start to exit: Python's start, `import
raytrace_jax`, reading the file, tracing, the compile or the cache, the render, writing the
PNG) beside the CLI's own "compile + render" figure, and the time of `import raytrace_jax`
alone in a fresh process. The default scene is `examples/scenes/showcase.ray`.
"""

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "raytrace_jax.cli"]


def wall(command: list[str]) -> tuple[float, str]:
    """Seconds from start to exit of `command`, and its output."""
    t0 = time.perf_counter()
    run = subprocess.run(command, capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, run.stdout + run.stderr


def main(scene: Path, runs: int, width: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out, cache = Path(tmp) / "out.png", Path(tmp) / "cache"
        command = [*CLI, "render", str(scene), "-o", str(out), "--cache", str(cache)]
        command += ["--width", str(width)]
        rows = []
        for _ in range(runs):
            seconds, text = wall(command)
            inner = re.search(r"compile \+ render ([\d.]+) s", text)
            rows.append((seconds, float(inner.group(1)) if inner else float("nan")))
        imports = [wall([sys.executable, "-c", "import raytrace_jax"])[0] for _ in range(3)]
    print(f"`raytrace-jax render {scene.name} --width {width}`, fresh processes, one cache\n")
    print("| run | wall s | compile + render s (the CLI's figure) |\n|---|---|---|")
    for i, (seconds, inner) in enumerate(rows):
        what = "first (empty cache)" if i == 0 else f"{i + 1} (cached)"
        print(f"| {what} | {seconds:.2f} | {inner:.2f} |")
    later = [r[0] for r in rows[1:]]
    print(
        f"\ncached runs: median {np.median(later):.2f} s; `import raytrace_jax` alone: median "
        f"{np.median(imports):.2f} s ({' / '.join(f'{t:.2f}' for t in imports)})"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", default=str(ROOT / "examples/scenes/showcase.ray"))
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--width", type=int, default=512)
    args = parser.parse_args()
    main(Path(args.scene), args.runs, args.width)
