"""`import raytrace_jax` selects XLA:CPU's classic fusion emitters (the CLI's speed without flags),
leaves a user's own choice alone, and warns when the backend started before the import."""

import os
import subprocess
import sys

FLAG = "--xla_cpu_use_fusion_emitters=false"


def _python(code: str, **env) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | env
    return subprocess.run(
        [sys.executable, "-W", "error", "-c", code], env=environ, capture_output=True, text=True
    )


def test_import_selects_the_flag_before_the_backend_starts():
    code = "import os, raytrace_jax, jax; jax.devices(); print(os.environ['XLA_FLAGS'])"
    result = _python(code)
    assert result.returncode == 0, result.stderr
    assert FLAG in result.stdout


def test_a_users_choice_is_kept():
    code = "import os, raytrace_jax; print(os.environ['XLA_FLAGS'])"
    result = _python(code, XLA_FLAGS="--xla_cpu_use_fusion_emitters=true")
    assert result.returncode == 0 and result.stdout.strip() == "--xla_cpu_use_fusion_emitters=true"


def test_warns_when_the_backend_started_first():
    result = _python("import jax; jax.devices(); import raytrace_jax")
    assert result.returncode != 0 and "RuntimeWarning" in result.stderr
    assert "Import raytrace_jax first" in result.stderr


def test_the_version_is_the_installed_distributions():
    from importlib import metadata

    import raytrace_jax as rt

    assert rt.__version__ == metadata.version("raytrace_jax")
