"""Two processes on the loopback address with `jax.distributed`, as `examples/across_processes.py`
runs them, give the images, gradient and fit of one process."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from across_processes import batch_and_gradient, fitted_kr

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "across_processes.py"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # about 90 s on 2 cores: each process compiles the batch, its gradient and a fit
def test_two_processes_give_the_images_gradient_and_fit_of_one(tmp_path):
    coordinator, out = f"127.0.0.1:{_free_port()}", tmp_path / "results.npz"
    command = [sys.executable, str(EXAMPLE), "--coordinator", coordinator, "--processes", "2"]
    env = {k: v for k, v in os.environ.items() if k != "JAX_NUM_CPU_DEVICES"}
    runs = [
        subprocess.Popen(
            [*command, "--id", str(i), *(["--out", str(out)] if i == 0 else [])],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        for i in range(2)
    ]  # fmt: skip
    try:
        logs = [run.communicate(timeout=600)[0] for run in runs]
    finally:  # one process failing leaves the other waiting for it: end both
        for run in runs:
            run.kill()
    assert [run.returncode for run in runs] == [0, 0], logs[0][-2000:] + logs[1][-2000:]
    assert "2 processes, 2 devices" in logs[0]
    got = np.load(out)
    images, gradient = batch_and_gradient(None)
    # different programs (sharded over processes or not): float32 round-off apart
    np.testing.assert_allclose(got["images"], images, rtol=0, atol=3e-5)
    np.testing.assert_allclose(got["gradient"], gradient, rtol=1e-5)
    assert np.ptp(got["images"], axis=0).max() > 0.01  # the four scenes differ
    np.testing.assert_allclose(got["kr"], fitted_kr(None), atol=1e-5)
    np.testing.assert_allclose(got["kr"], 0.5, atol=1e-3)
