"""Programs kept on disk between processes, as `jax.export` artefacts.

JAX's persistent compilation cache spares a later process the backend compile of a program,
but not the trace and the lowering before it (on the showcase at 512x512, about 1.3 s of a
1.9 s cached render). While `keep_programs(folder)` is in force (the command line's `--cache`),
`run` stores each program it traces as a serialised `jax.export.Exported`, named by a hash of
everything the trace depended on, and a later process calls the stored program instead of
tracing it. Only calls whose arguments are all concrete take this path: under `jit`, `grad` or
`vmap` the program is traced as usual.
"""

import functools
import hashlib
import os
import pickle
from pathlib import Path

import jax

SUFFIX = ".jaxexport"

_folder: list[Path] = []  # the folder programs are kept in, while they are


def keep_programs(folder: str | os.PathLike | None) -> None:
    """Keep the programs `run` traces in `folder` (made if absent), and call those kept there;
    None: stop."""
    _folder[:] = [] if folder is None else [Path(folder)]


def run(program, args: tuple, **static):
    """`program(*args, **static)`, for a `jax.jit` function whose static arguments are `static`
    and whose result holds arrays in tuples, lists, dicts and named tuples (not modules); from
    the program kept on disk for these arguments' structure, shapes and dtypes when programs are
    kept and every leaf of `args` is concrete."""
    leaves, treedef = jax.tree.flatten(args)
    key = _key(program, treedef, leaves, static) if _folder else None
    if key is None:
        return program(*args, **static)
    path = _folder[0] / f"{key}{SUFFIX}"
    kept = _load(path)
    if kept is None:
        kept = _export(program, treedef, leaves, static)
        _save(path, kept)
    exported, out_tree = kept
    return jax.tree.unflatten(out_tree, exported.call(*leaves))


def _key(program, treedef, leaves: list, static: dict) -> str | None:
    """The hash naming the program of `program(*unflatten(treedef, leaves), **static)`: the
    program's name, the pytree structure (static fields included), each leaf's type (shape, dtype, weak type), the
    static arguments, the JAX version and settings, and the package's own code. None where a
    leaf is traced, or a static argument is a device mesh or cannot be written down: such
    programs are not kept."""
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
        jax.__version__,
        jax.config.jax_enable_x64,
        [str(d) for d in jax.devices()],
        _code_hash(),
    )
    try:
        return hashlib.sha256(pickle.dumps(what)).hexdigest()
    except (pickle.PicklingError, TypeError, AttributeError):
        return None


@functools.cache
def _code_hash() -> str:
    """A hash of this package's source files: a program whose code changed is traced anew."""
    digest = hashlib.sha256()
    for file in sorted(Path(__file__).parent.rglob("*.py")):
        digest.update(file.read_bytes())
    return digest.hexdigest()


def _export(program, treedef, leaves: list, static: dict):
    """The `Exported` of `program` over the flat `leaves`, and the pytree structure of its
    result."""
    out_tree = []

    def flat(*leaves):
        flat_out, tree = jax.tree.flatten(program(*jax.tree.unflatten(treedef, leaves), **static))
        out_tree.append(tree)
        return flat_out

    flat.__name__ = program.__name__  # JAX's logs and cache entries name the program
    exported = jax.export.export(jax.jit(flat))(*leaves)
    return exported, out_tree[0]


def _save(path: Path, kept) -> None:
    """Write a kept program to `path` whole or not at all (a process reading it meanwhile sees
    the old file or none); a folder that cannot be written keeps nothing."""
    exported, out_tree = kept
    blob = pickle.dumps((exported.serialize(), out_tree))
    part = path.with_name(f"{path.name}.{os.getpid()}.part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    try:
        part.write_bytes(blob)
        os.replace(part, path)
    except OSError:
        part.unlink(missing_ok=True)


def _load(path: Path):
    """The program kept at `path`, or None where there is none or it cannot be read."""
    if not path.is_file():
        return None
    try:
        blob, out_tree = pickle.loads(path.read_bytes())
        return jax.export.deserialize(blob), out_tree
    except Exception:  # a damaged or foreign file: the program is traced and kept anew
        return None
