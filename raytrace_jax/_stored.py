"""Programs kept on disk between processes, as `jax.export` artefacts.

JAX's persistent compilation cache spares a later process the backend compile of a program,
but not the trace and the lowering before it, which are most of a cached render's time
(docs/speed.md, "First render"). While `keep_programs(folder)` is in force (the command line's `--cache`),
`run` keeps each program it traces as a serialised `export.Exported`, named by a hash of
everything the trace depended on, and a later process calls the kept program instead of
tracing it. Only calls whose arguments are all concrete take this path (a call with a traced
leaf, as under `grad` or `vmap` or with arguments of `jit`, runs the program as usual).
"""

import hashlib
import importlib.metadata
import os
import pickle
import threading
from pathlib import Path

import jax
from jax import export

from ._validate import remember

SUFFIX = ".jaxexport"

# The packages whose code or constants a traced render reads (colour-science: the dispersion's
# colour matching functions).
PACKAGES = ("jax", "jaxlib", "equinox", "numpy", "colour-science")

# while programs are kept: the folder, and the versions they are keyed by (`_versions`)
_kept: list[tuple[Path, tuple[str, ...]]] = []
_loaded: dict[Path, export.Exported | None] = {}  # this process's; None: export failed


def keep_programs(folder: str | os.PathLike | None) -> None:
    """Keep the programs `run` traces in `folder` (made if absent), and call those kept there;
    None: stop. The package's source is hashed here, so call it before the source can change
    (the command line does, at its start)."""
    _kept[:] = [] if folder is None else [(Path(folder), _versions())]


def run(program, args: tuple, **static):
    """`program(*args, **static)`, for a `jax.jit` function whose static arguments are `static`
    and whose result holds arrays in tuples, lists, dicts and named tuples registered with
    `export.register_namedtuple_serialization`; from the program kept on disk for these
    arguments' structure, shapes and dtypes when programs are kept and every leaf of `args` is
    concrete."""
    if not _kept:  # the default: nothing on the render's path but this test
        return program(*args, **static)
    leaves, treedef = jax.tree.flatten(args)
    key = _key(program, treedef, leaves, static)
    if key is None:
        return program(*args, **static)
    path = _kept[0][0] / f"{key}{SUFFIX}"
    if path not in _loaded:
        exported = _read(path)
        if exported is None:
            exported = _exported(program, treedef, leaves, static, path)
        remember(_loaded, path, exported)  # one object a program: its call compiles once a process
    if _loaded[path] is None:
        return program(*args, **static)
    return _loaded[path].call(*leaves)


def _exported(program, treedef, leaves: list, static: dict, path: Path):
    """The `Exported` of `program` over the flat `leaves`, also written to `path`; None where
    `jax.export` cannot serialise the program (it then runs as usual, and any error of its
    own is raised there)."""
    flat = lambda *leaves: program(*jax.tree.unflatten(treedef, leaves), **static)
    flat.__name__ = program.__name__  # JAX's logs and cache entries name the program
    try:
        blob = export.export(jax.jit(flat))(*leaves).serialize()
    except Exception:  # what export refuses: host callbacks, effects, custom calls
        return None
    _write(path, blob)
    return export.deserialize(blob)


def _key(program, treedef, leaves: list, static: dict) -> str | None:
    """The hash naming the program of `program(*unflatten(treedef, leaves), **static)`: the
    program's name, the pytree structure (static fields included), each leaf's type (shape,
    dtype, weak type), the static arguments, the devices, the precision settings (x64, the
    default matmul precision), the versions of the packages a render reads and this package's
    code. None where a leaf is traced, or a static argument is a device mesh or cannot be
    written down: such programs are not kept."""
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        return None
    if any(isinstance(v, jax.sharding.Mesh) for v in static.values()):
        return None
    what = (
        program.__module__,
        program.__qualname__,
        treedef,
        [str(jax.typeof(x)) for x in leaves],
        sorted(static.items()),
        [str(d) for d in jax.devices()],
        jax.config.jax_enable_x64,
        jax.config.jax_default_matmul_precision,
        _kept[0][1],
    )
    try:
        return hashlib.sha256(pickle.dumps(what)).hexdigest()
    except (pickle.PicklingError, TypeError, AttributeError):
        return None


def _versions() -> tuple[str, ...]:
    """The versions of `PACKAGES` and a hash of this package's source files: a program whose
    code changed is traced anew."""
    digest = hashlib.sha256()
    for file in sorted(Path(__file__).parent.rglob("*.py")):
        digest.update(file.read_bytes())
    return (*map(importlib.metadata.version, PACKAGES), digest.hexdigest())


def _write(path: Path, blob: bytes) -> None:
    """Write a kept program to `path` whole or not at all (a process reading it meanwhile sees
    the old file or none); a folder that cannot be written keeps nothing."""
    part = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    try:
        part.write_bytes(blob)
        os.replace(part, path)
    except OSError:
        pass
    finally:
        part.unlink(missing_ok=True)


def _read(path: Path) -> export.Exported | None:
    """The program kept at `path`, or None where there is none or it cannot be read (a
    damaged or foreign file: the program is then traced and kept anew)."""
    try:
        return export.deserialize(path.read_bytes())
    except Exception:  # deserialising raises whatever a damaged file makes its parser raise
        return None
