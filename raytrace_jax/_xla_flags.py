"""XLA:CPU's classic fusion emitters, selected when `raytrace_jax` is imported.

The newer emitters compile this tracer's kernels into code that ran 1.4x (showcase) to 9x (a scene
with every primitive kind) slower (`python benchmarks/xla_cpu_flags.py`). XLA reads `XLA_FLAGS`
once, when the first backend starts, so the flag is added to the environment at import; if a
backend has started already (JAX ran something before the import), a warning says so once.
"""

import os
import warnings

CPU_FLAGS = "--xla_cpu_use_fusion_emitters=false"
_FLAG = "xla_cpu_use_fusion_emitters"


def _backends_started() -> bool:
    """Whether JAX has started a backend (JAX has no public query that does not start one)."""
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # pragma: no cover - a JAX without it: assume not started
        return False
    return backends_are_initialized()


def use_recommended_cpu_flags() -> None:
    """Add CPU_FLAGS to XLA_FLAGS unless the user chose a value for that flag; warn once when
    the CPU backend has started already and so will not read it."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG in flags:
        return
    os.environ["XLA_FLAGS"] = f"{flags} {CPU_FLAGS}".strip()
    if _backends_started():
        warnings.warn(
            "raytrace_jax was imported after JAX started its backend, so XLA:CPU keeps its "
            f"default fusion emitters (renders up to several times slower on the CPU). Import "
            f"raytrace_jax first, or set XLA_FLAGS={CPU_FLAGS} before starting Python.",
            RuntimeWarning,
            stacklevel=3,
        )


use_recommended_cpu_flags()  # on import: `raytrace_jax/__init__.py` imports this module first
