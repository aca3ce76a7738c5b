"""Host-side checks run when a scene is built: clear `ValueError`s instead of NaN images.

Values that are JAX tracers (inside `jit`, `grad`, `vmap`) cannot be inspected and are let through.
"""

import contextlib
import dataclasses
import functools
import math
import typing
import weakref

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._stacking import stack


def float_array(x, shape: tuple[int, ...] | None = None) -> jax.Array:
    """`x` as an array of JAX's default float dtype, broadcast to `shape` if given. Values too
    large for the dtype become inf (and are then refused by `check_finite`), without a warning."""
    dtype = jnp.result_type(float)
    if not isinstance(x, jax.Array | jax.core.Tracer):
        with np.errstate(over="ignore"):
            x = np.asarray(x, dtype=dtype)
        # broadcast on the host: a NaN then reaches `check_finite` even under jax_debug_nans
        x = x if shape is None else np.broadcast_to(x, shape)
    # a value known now stays known inside jit (jnp would stage it as a tracer there): what a
    # scene built inside a jitted function leaves out (a material that never reflects) is then
    # pruned from its program, as outside (`Features.of`)
    traced = isinstance(x, jax.core.Tracer)
    with contextlib.nullcontext() if traced else jax.ensure_compile_time_eval():
        a = jnp.asarray(x, dtype=dtype)
        return a if shape is None else jnp.broadcast_to(a, shape)


def concrete(x) -> np.ndarray | None:
    """`x` as a NumPy array, or None when it is a tracer."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def frozen(x, leaves=None) -> bool:
    """Whether `x` can never change: a concrete JAX array, or a module (frozen) whose leaves
    all are (`leaves`: its leaves, where already flattened)."""
    if isinstance(x, eqx.Module):
        return all(map(frozen, jax.tree.leaves(x) if leaves is None else leaves))
    return isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer)


class IdentityMemo:
    """Values remembered for frozen objects (`frozen`) by identity, an entry going when its
    object does: a scene of many objects rendered again is not walked, nor read back from the
    device, leaf by leaf again. Other objects are never remembered."""

    def __init__(self):
        self._seen: dict[int, tuple] = {}

    def get(self, x, default=None):
        entry = self._seen.get(id(x))
        return entry[1] if entry is not None and entry[0]() is x else default

    def put(self, x, value, is_frozen: bool | None = None) -> None:
        """Remember `value` for `x` if it is frozen (`is_frozen`, where known)."""
        if frozen(x) if is_frozen is None else is_frozen:
            forget = lambda _, key=id(x): self._seen.pop(key, None)
            self._seen[id(x)] = (weakref.ref(x, forget), value)


def memo_by_identity(fn):
    """`fn(x)`, remembered for each frozen x by identity (`IdentityMemo`)."""
    memo, missing = IdentityMemo(), object()

    @functools.wraps(fn)
    def remembered(x):
        result = memo.get(x, missing)
        if result is missing:
            result = fn(x)
            memo.put(x, result)
        return result

    return remembered


def check_finite(owner: str, field: str, x) -> None:
    """Raise ValueError when a concrete `x` holds NaN or inf."""
    a = concrete(x)
    if a is not None and not np.all(np.isfinite(a)):
        raise ValueError(f"{owner}.{field} must be finite, got {a.tolist()}")


def check_positive(owner: str, field: str, x) -> None:
    """Raise ValueError when a concrete `x` is not finite or not > 0."""
    check_finite(owner, field, x)
    a = concrete(x)
    if a is not None and not np.all(a > 0):
        raise ValueError(f"{owner}.{field} must be > 0, got {a.tolist()}")


def check_non_negative(owner: str, field: str, x) -> None:
    """Raise ValueError when a concrete `x` is not finite or not >= 0."""
    check_finite(owner, field, x)
    a = concrete(x)
    if a is not None and not np.all(a >= 0):
        raise ValueError(f"{owner}.{field} must be >= 0, got {a.tolist()}")


# Fields whose values must be > 0 (beyond being finite), by field name.
POSITIVE = {"index"}
# Fields whose values must be >= 0.
NON_NEGATIVE = {"constant", "linear", "quadratic", "absorption"}


def _expected_shape(annotation) -> tuple[int, ...] | None:
    """The fixed shape a jaxtyping annotation (or a union with one) names, e.g. (3,) for RGB."""
    for option in (annotation, *typing.get_args(annotation)):
        dims = getattr(option, "dim_str", None)
        if dims is not None:
            words = dims.split()
            return tuple(int(w) for w in words) if all(w.isdigit() for w in words) else None
    return None


@functools.cache
def _field_shapes(cls: type) -> dict:
    return {k: _expected_shape(v) for k, v in typing.get_type_hints(cls).items()}


@functools.cache
def _array_fields(cls: type) -> tuple[str, ...]:
    """The names of a module class's fields that are not static."""
    return tuple(f.name for f in dataclasses.fields(cls) if not f.metadata.get("static", False))


@functools.cache
def _is_float(dtype) -> bool:
    return bool(jnp.issubdtype(dtype, jnp.floating))


def _shapes(module: eqx.Module, path: str, batch: int, out: list, skip=frozenset()) -> None:
    """(path, name, leaf, expected shape, leading axes) of every array field below `module`;
    under a `vertex_materials` field each has one leading axis more (one row per vertex). The
    modules in tuples whose ids are in `skip` are left out."""
    shapes = _field_shapes(type(module))
    for name in _array_fields(type(module)):
        value = getattr(module, name)
        where = f"{path}.{name}"
        extra = batch + (name == "vertex_materials")
        if isinstance(value, eqx.Module):
            _shapes(value, where, extra, out)
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                if isinstance(item, eqx.Module) and id(item) not in skip:
                    _shapes(item, f"{where}[{i}]", extra, out)
        elif value is not None and hasattr(value, "shape"):
            out.append((where, name, value, shapes.get(name), extra))


# What each field's values must be, with the NumPy or jnp test of a bad value.
_RULES = {
    "finite": lambda a, xp: ~xp.isfinite(a),
    "finite and > 0": lambda a, xp: ~(a > 0) | ~xp.isfinite(a),
    "finite and >= 0": lambda a, xp: ~(a >= 0) | ~xp.isfinite(a),
}


def _rule(name: str) -> str:
    if name in POSITIVE:
        return "finite and > 0"
    return "finite and >= 0" if name in NON_NEGATIVE else "finite"


@memo_by_identity
def _breaks(value) -> tuple[bool, bool, bool]:
    """Whether a concrete float array breaks each rule of `_RULES`, in order."""
    a = np.asarray(value)
    return tuple(bool(np.any(bad(a, np))) for bad in _RULES.values())


def _check_concrete(where: str, rule: str, value) -> None:
    """Raise ValueError when a concrete float `value` breaks its rule."""
    if _breaks(value)[list(_RULES).index(rule)]:
        raise ValueError(f"{where} must be {rule}, got {np.asarray(value).tolist()}")


_passed = IdentityMemo()  # the objects and lights found good by `checked_scene`


def _flags(checks: list) -> tuple[jax.Array, list[str]]:
    """Whether each traced leaf breaks its rule, (n,), and the messages in that order, for
    `checks` of (value, rule, message): tested per (rule, shape, dtype) on the leaves stacked,
    a few operations per group instead of a few per leaf."""
    groups: dict[tuple, list] = {}
    for value, rule, message in checks:
        key = (rule, jnp.shape(value), jnp.result_type(value))
        groups.setdefault(key, []).append((value, message))
    flags, messages = [], []
    for (rule, shape, _), members in groups.items():
        bad = _RULES[rule](stack([v for v, _ in members]), jnp)
        flags.append(jnp.any(bad.reshape(len(members), math.prod(shape)), axis=1))
        messages += [m for _, m in members]
    return jnp.concatenate(flags), messages


def checked_scene(scene) -> tuple:
    """The scene, checked before tracing, and a `guard` for the outputs of programs that read it.
    Every leaf that has a fixed shape has it (else ValueError naming the leaf's path); concrete
    float leaves are finite, `index` > 0 and the attenuation coefficients >= 0 (ValueError).
    Traced ones get the same checks in the program: `guard(outputs)` attaches them to the
    outputs (one `eqx.branched_error_if`, naming the first bad leaf; the identity when no leaf
    is traced), so they run wherever the outputs are computed. Catches values set around the
    constructors, e.g. by `eqx.tree_at`."""
    # the objects and lights that passed before (frozen: they still do) are not walked again
    parts = (*scene.objects, *scene.lights)
    passed = {id(x) for x in parts if _passed.get(x, False)}
    leaves: list = []
    _shapes(scene, "Scene", 0, leaves, passed)
    checks = []  # (value, rule, message) of each traced float leaf
    for where, name, value, shape, batch in leaves:
        if shape is not None and jnp.shape(value)[batch:] != shape:
            raise ValueError(
                f"{where} must have shape {shape}, got {tuple(jnp.shape(value)[batch:])}"
                + (f" (after {batch} leading axis)" if batch else "")
            )
        if not _is_float(getattr(value, "dtype", None) or jnp.result_type(value)):
            continue
        if not isinstance(value, jax.core.Tracer):  # on the host: jnp would stage the check
            _check_concrete(where, _rule(name), value)
        else:
            checks.append((value, _rule(name), f"{where} must be {_rule(name)}"))
    if not checks:
        for x in parts:
            if id(x) not in passed:
                _passed.put(x, True)
        return scene, _unguarded
    # on the outputs, not on the leaves: a branch carrying every leaf of a scene of 1,000
    # objects doubled the program's compile (300 spheres under jit: 20.7 s against 9.7 s)
    flags, messages = _flags(checks)
    return scene, lambda out: eqx.branched_error_if(
        out, jnp.any(flags), jnp.argmax(flags), messages
    )


def _unguarded(out):
    return out
