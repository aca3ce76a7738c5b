"""The README's Python, run as written: the quickstart scene is well exposed and the fitting
snippet recovers the values it claims."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_code_runs_as_written(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)
    namespace = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
    image = np.asarray(namespace["image"])
    assert image.shape == (256, 256, 3) and (tmp_path / "glass.exr").exists()
    assert 0.2 < image.mean() < 0.8 and np.percentile(image, 99) > 0.6  # well exposed
    np.testing.assert_allclose(
        [float(namespace["kr"]), float(namespace["kt"])], [0.1, 0.9], atol=1e-4
    )
