"""`import raytrace_jax` selects XLA:CPU's classic fusion emitters (the CLI's speed without flags)
and, on the jaxlib versions that know the flag, no YNNPACK fusions; leaves a user's own choice
alone, and warns when the backend started before the import."""

import os
import subprocess
import sys
from importlib import metadata

from raytrace_jax._xla_flags import NO_YNN_FUSIONS, YNN_JAXLIB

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


def test_no_ynnpack_fusions_where_the_flag_is_known():
    """The flag is added for the jaxlib versions it was measured on, and only there (XLA stops
    the process at a flag it does not know); where added, the gradient's program has no YNNPACK
    fusion, and the program jaxlib makes with that flag's own choice has some."""
    code = (
        "import os, re, raytrace_jax, jax, jax.numpy as jnp; print(os.environ['XLA_FLAGS']); "
        "m, v = jnp.ones((4096, 4, 4)), jnp.ones((4096, 3)); "
        "f = jax.grad(lambda v: jnp.sum(raytrace_jax._math.transform_point(m, v) ** 2)); "
        "print(len(re.findall('__ynn_fusion', jax.jit(f).lower(v).compile().as_text())))"
    )
    result = _python(code)
    assert result.returncode == 0, result.stderr
    flags, fusions = result.stdout.split("\n")[:2]
    known = metadata.version("jaxlib").startswith("0.10.")  # the versions it was measured on
    assert YNN_JAXLIB == ("0.10.",)  # a new version is added here once measured
    assert (NO_YNN_FUSIONS in flags) == known
    if known:
        assert int(fusions) == 0
        own = _python(code, XLA_FLAGS="--xla_cpu_experimental_ynn_fusion_type=reduce")
        assert own.returncode == 0 and int(own.stdout.split("\n")[1]) > 0


def test_a_users_choice_is_kept():
    code = "import os, raytrace_jax; print(os.environ['XLA_FLAGS'])"
    result = _python(code, XLA_FLAGS="--xla_cpu_use_fusion_emitters=true")
    assert result.returncode == 0
    assert result.stdout.split()[0] == "--xla_cpu_use_fusion_emitters=true"
    assert FLAG not in result.stdout


def test_warns_when_the_backend_started_first():
    result = _python("import jax; jax.devices(); import raytrace_jax")
    assert result.returncode != 0 and "RuntimeWarning" in result.stderr
    assert "Import raytrace_jax first" in result.stderr


def test_the_version_is_the_installed_distributions():
    from importlib import metadata

    import raytrace_jax as rt

    assert rt.__version__ == metadata.version("raytrace_jax")
