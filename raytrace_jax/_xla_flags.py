"""XLA:CPU settings selected when `raytrace_jax` is imported: its classic fusion emitters, and
(on the jaxlib versions where the flag is known to exist) no YNNPACK fusions.

The newer emitters compile this tracer's kernels into code that ran 1.4x (showcase) to 9x (a scene
with every primitive kind) slower (`python benchmarks/xla_cpu_flags.py`). YNNPACK takes the
backward pass's sums over an axis of 3 or 4 (the transposes of the 4x4 transforms' products)
and ran them slower than XLA's own loops: the showcase's gradient took 1.17x to 1.28x the time
(`python benchmarks/xla_cpu_flags.py --gradient`). XLA reads `XLA_FLAGS` once, when the first
backend starts, so the flags are added to the environment at import; a flag the user set is left
as it is; if a backend has started already (JAX ran something before the import), a warning says
so once. XLA refuses a flag it does not know, so YNNPACK's is added only for the jaxlib versions
it was measured on (`YNN_JAXLIB`).
"""

import os
import warnings
from importlib import metadata

FUSION_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
NO_YNN_FUSIONS = "--xla_cpu_experimental_ynn_fusion_type="  # an empty list: no YNNPACK fusion
YNN_JAXLIB = ("0.10.",)  # the jaxlib releases (prefixes) that know NO_YNN_FUSIONS' flag


def recommended_flags() -> tuple[str, ...]:
    """The flags `import raytrace_jax` adds, for the installed jaxlib."""
    try:
        jaxlib = metadata.version("jaxlib")
    except metadata.PackageNotFoundError:  # pragma: no cover - jax always brings jaxlib
        jaxlib = ""
    return (FUSION_EMITTERS,) + ((NO_YNN_FUSIONS,) if jaxlib.startswith(YNN_JAXLIB) else ())


def _name(flag: str) -> str:
    return flag.lstrip("-").split("=")[0]


def _backends_started() -> bool:
    """Whether JAX has started a backend (JAX has no public query that does not start one)."""
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # pragma: no cover - a JAX without it: assume not started
        return False
    return backends_are_initialized()


def use_recommended_cpu_flags() -> None:
    """Add each of `recommended_flags()` to XLA_FLAGS unless the user chose a value for it; warn
    once when the CPU backend has started already and so will not read them."""
    flags = os.environ.get("XLA_FLAGS", "")
    added = [f for f in recommended_flags() if _name(f) not in flags]
    if not added:
        return
    os.environ["XLA_FLAGS"] = " ".join([flags, *added]).strip()
    if _backends_started():
        warnings.warn(
            "raytrace_jax was imported after JAX started its backend, so XLA:CPU does not read "
            f"{' '.join(added)} (renders and gradients slower on the CPU). Import raytrace_jax "
            f"first, or set XLA_FLAGS='{' '.join(added)}' before starting Python.",
            RuntimeWarning,
            stacklevel=3,
        )


use_recommended_cpu_flags()  # on import: `raytrace_jax/__init__.py` imports this module first
