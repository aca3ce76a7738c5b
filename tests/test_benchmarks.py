"""The benchmarks a user or a GPU machine runs, run small on the CPU so that they keep working:
each exits cleanly and prints its table."""

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.mark.slow  # 1-2 minutes on 2 cores: each script compiles its own programs
@pytest.mark.parametrize(
    "script, arguments, printed",
    [
        ("gpu.py", ["--size", "16", "--depth", "2"], "render float32"),
        ("targets.py", ["--size", "24", "--depth", "2"], "capacity"),
        ("batches.py", ["--size", "16", "--batch", "2", "--rounds", "1"], "rt.render_batch"),
    ],
)
def test_a_benchmark_runs_small_and_prints_its_table(script, arguments, printed):
    run = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *arguments],
        capture_output=True, text=True, timeout=600, cwd=BENCHMARKS,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert printed in run.stdout, run.stdout[-3000:]
