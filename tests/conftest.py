import collections
import os
import sys
from pathlib import Path

# LLVM's cheapest optimisation level for the tests' many small programs: they compile faster
# and run the same XLA programs (set the flag in XLA_FLAGS yourself to test another level)
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    ).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

import raytrace_jax  # noqa: E402, F401  (selects the recommended XLA:CPU flags before any work)

jax.config.update("jax_debug_nans", True)
ROOT = Path(__file__).resolve().parent.parent
# compiled programs kept on disk, shared by the xdist workers and by the next run (in the
# checkout, safe to delete; RAYTRACE_JAX_TEST_CACHE=off for none)
if os.environ.get("RAYTRACE_JAX_TEST_CACHE") != "off":
    jax.config.update("jax_compilation_cache_dir", str(ROOT / ".cache" / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
# the CLI's compile cache stays off in-process (tests/test_cli.py turns it on in subprocesses)
os.environ["RAYTRACE_JAX_CACHE"] = "off"
# four host devices, as XLA_FLAGS=--xla_force_host_platform_device_count=4, for the sharding tests
jax.config.update("jax_num_cpu_devices", 4)

SHARED = ROOT.parent / "shared"
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "tests"))


@pytest.fixture
def x64():
    """Run the test body with float64 as the default float type."""
    with jax.enable_x64(True):
        yield


def shared_path(*parts) -> Path:
    """A path under ../shared, skipping the test where it is absent (a user's clone)."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} not present")
    return path


# The order the workers take files in (`make test` passes --no-loadscope-reorder to
# pytest-xdist, whose own order is by count of tests, most first): those in FIRST, whose tests
# are few and long, then the rest most tests first. Last in xdist's order, test_readme.py's one
# test (about 30 s) ended 43 s after the other worker's last test.
FIRST = ("test_readme.py", "test_cli.py")


def pytest_collection_modifyitems(config, items):
    count = collections.Counter(item.path for item in items)
    items.sort(key=lambda item: (item.path.name not in FIRST, -count[item.path]))
