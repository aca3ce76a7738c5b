"""The benchmarks a user or a GPU machine runs, run small on the CPU so that they keep working:
every one imports (what it reads of the package is there), some exit cleanly and print their
table; and the edge-gradient truth harness's rays are the camera's."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))


def test_every_benchmark_imports():
    """In one process: a name a benchmark imports at its top from the package (a private one
    included) that is gone or renamed fails here, not when someone next runs it. Names read
    later (inside functions, or by the scripts their child processes run) are not checked."""
    code = (
        "import pathlib, sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; import raytrace_jax; "
        "[__import__(p.stem) for p in sorted(pathlib.Path(sys.argv[1]).glob('*.py'))]"
    )
    examples = BENCHMARKS.parent / "examples"
    run = subprocess.run(
        [sys.executable, "-c", code, str(BENCHMARKS), str(examples)],
        capture_output=True, text=True, timeout=300, cwd=BENCHMARKS,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]


@pytest.mark.slow  # 1-2 minutes on 2 cores: each script compiles its own programs
@pytest.mark.parametrize(
    "script, arguments, printed",
    [
        ("gpu.py", ["--size", "16", "--depth", "2"], "render float32"),
        ("targets.py", ["--size", "24", "--depth", "2"], "capacity"),
        ("batches.py", ["--size", "16", "--batch", "2", "--rounds", "1"], "rt.render_batch"),
        ("roofline.py", ["--size", "16", "--depth", "1"], "kB moved a ray"),
        ("bvh_throughput.py", ["--subdivisions", "2", "--rays", "512"], "2 crossings on 100.00%"),
        (
            "solid_rims.py",
            ["--rays", "512", "--rounds", "1", "--size", "16"],
            "| interval | 0, 0 | 0, 0 |",
        ),
        (
            "triangle_tests.py",
            ["--subdivisions", "1", "--rays", "512", "--rounds", "1"],
            "| watertight | 0, 0 | 0 of 12,804 |",
        ),
        ("roofline.py", ["--gradient", "--size", "16", "--depth", "1"], "gradient / forward"),
        (
            "edge_truth.py",
            ["--scenes", "box", "mesh", "--size", "6", "4", "--samples", "16", "--seeds", "0"]
            + ["--steps", "0.02", "0.01", "--methods", "plain", "--depth", "2"],
            "scored rows pass",
        ),
    ],
)
def test_a_benchmark_runs_small_and_prints_its_table(script, arguments, printed):
    run = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *arguments],
        capture_output=True, text=True, timeout=600, cwd=BENCHMARKS,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert printed in run.stdout, run.stdout[-3000:]


def test_the_roofline_counts_the_bytes_each_thunk_touches():
    """A streaming fusion reads and writes its arrays; an in-place update (donated buffer) only
    its update, a copy of the buffer where it is not donated; a gather only the rows it takes
    (1,024 rows of 3 floats from a table of 2^20, and its indices)."""
    from roofline import computations, moved

    def thunks(fn, *args, **jit):
        with jax.debug_nans(False):  # which keeps a donated buffer's copy
            comps = computations(jax.jit(fn, **jit).lower(*args).compile().as_text())
        ops = {n: op for comp in comps.values() for n, op in comp.items() if n != "ROOT"}
        free = ("parameter", "tuple", "get-tuple-element", "bitcast", "constant")
        entry = comps["ENTRY"].items()
        return sorted(
            (op.opcode, moved(op, ops, comps))
            for n, op in entry
            if op.opcode not in free and n != "ROOT"
        )

    x, u = jnp.ones(2**20, jnp.float32), jnp.ones(1024, jnp.float32)
    assert thunks(lambda x: 2 * x + 1, x) == [("fusion", 8 * 2**20)]
    update = lambda b, u, i: jax.lax.dynamic_update_slice(b, 2 * u, (i,))
    assert thunks(update, x, u, 5, donate_argnums=0) == [("fusion", 8 * 1024 + 4)]
    assert thunks(update, x, u, 5) == [("copy", 8 * 2**20), ("fusion", 8 * 1024 + 4)]
    table, rows = jnp.ones((2**20, 3), jnp.float32), 7 * jnp.arange(1024)
    assert thunks(lambda t, i: 2 * t[i], table, rows) == [("fusion", 2 * 12 * 1024 + 4 * 1024)]


@pytest.mark.slow  # 10 s (the mirror mesh) and >= 15 s (the glass cylinder) on 2 cores
@pytest.mark.parametrize("name", ["cylinder", "mirror_mesh"])
def test_the_truth_harness_sees_what_the_camera_sees(x64, name):
    """`edge_truth.pixel_integral` at each pixel's centre is the camera's own render (centre
    sampling), on a non-square, off-axis view; its derivative images are of the scene as moved."""
    from edge_truth import moved, pixel_integral, suite

    scene, parameters = suite((7, 5))[name]
    centres = jnp.full((35, 1, 2), 0.5)
    np.testing.assert_allclose(
        pixel_integral(scene, centres, 3), rt.render(scene, depth=3), atol=1e-12
    )
    h = jnp.zeros(len(parameters)).at[-1].set(2.0)  # the fov
    wider = moved(scene, parameters, h)
    assert float(wider.camera.fov) == float(scene.camera.fov) + 2.0
    np.testing.assert_allclose(
        pixel_integral(wider, centres, 3), rt.render(wider, depth=3), atol=1e-12
    )
