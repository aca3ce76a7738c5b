"""The documentation site: it builds with `mkdocs build --strict` (every link, anchor and API
reference resolves), and the tutorial runs as written, its results what it says (`make
test-slow`: it compiles every kind of program the library has)."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt

ROOT = Path(__file__).resolve().parent.parent
TUTORIAL = ROOT / "docs" / "tutorial.md"


def test_site_builds_strict(tmp_path):
    pytest.importorskip("mkdocs", reason="the docs extra (`pip install -e .[docs]`)")
    pytest.importorskip("mkdocstrings")
    site = tmp_path / "site"
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (site / "api" / "rendering" / "index.html").exists()
    api = (site / "api" / "rendering" / "index.html").read_text()
    assert "render_batch" in api and "capacity" in api  # the docstrings, not just the headings
    shutil.rmtree(site)


def _run_tutorial(sections: int, tmp_path, monkeypatch) -> dict:
    """The namespace after the Python blocks of the tutorial's first `sections` numbered
    sections, run in order as a reader runs them."""
    text = TUTORIAL.read_text()
    cut = text.find(f"\n## {sections + 1}.")
    blocks = re.findall(r"```python\n(.*?)```", text if cut < 0 else text[:cut], re.S)
    assert blocks
    monkeypatch.chdir(tmp_path)
    ns = {}
    for block in blocks:
        exec(compile(block, str(TUTORIAL), "exec"), ns)
    return ns


@pytest.mark.slow  # 35-40 s of compiling on 2 cores (render, jit, batch, grad, fit programs)
def test_tutorial_runs_as_written(tmp_path, monkeypatch):
    ns = _run_tutorial(4, tmp_path, monkeypatch)
    image = np.asarray(ns["image"])
    assert image.shape == (48, 48, 3) and (tmp_path / "tutorial.png").exists()
    assert 0.05 < image.mean() < 0.9
    # the jitted render is the eager one; a batch is its scenes' renders
    np.testing.assert_allclose(ns["image_jit"], image, atol=1e-5)
    np.testing.assert_allclose(ns["images"][2], ns["image_17"], atol=1e-5)
    assert not np.allclose(ns["images"][0], ns["images"][3], atol=1e-3)  # the index shows
    # k_t is 0.8 against a target made at 0.6: lowering it lowers the loss
    assert np.all(np.isfinite(ns["dloss_dkt"])) and float(jnp.sum(ns["dloss_dkt"])) > 0
    np.testing.assert_allclose(ns["kt_fitted"], 0.6, atol=2e-3)
    assert isinstance(ns["result"], rt.FitResult) and ns["result"].converged


@pytest.mark.slow
def test_tutorial_edges_section_runs(tmp_path, monkeypatch):
    """The whole tutorial, its edge-aware gradient (a minute of compiling) included: finite,
    and not the plain one (the index moves the checker seen through the sphere)."""
    ns = _run_tutorial(5, tmp_path, monkeypatch)
    plain, edges = float(ns["plain"]), float(ns["edges"])
    assert np.isfinite(plain) and np.isfinite(edges) and abs(edges - plain) > 1e-4
