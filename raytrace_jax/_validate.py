"""Host-side checks run when a scene is built: clear `ValueError`s instead of NaN images.

Values that are JAX tracers (inside `jit`, `grad`, `vmap`) cannot be inspected and are let through.
"""

import contextlib
import dataclasses
import functools
import math
import typing
import weakref
from typing import NamedTuple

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


def is_count(x, least: int = 1, square: bool = False) -> bool:
    """Whether `x` is a Python or NumPy integer (not a bool) >= `least`, and a perfect square
    when `square` (a count of samples on a k x k grid)."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)) or x < least:
        return False
    return not square or (x >= 0 and math.isqrt(int(x)) ** 2 == x)  # least may be < 0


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


def remember(memo: dict, key, value, limit: int = 256) -> None:
    """memo[key] = value; past `limit` entries (a sweep over sizes) the memo starts afresh."""
    if len(memo) > limit:
        memo.clear()
    memo[key] = value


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


class FieldError(ValueError):
    """A value refused for one field of a constructor: "`owner`.`field` `problem`". Who reports
    it where the field was written (a scene file's line) reads `field`, not the message."""

    def __init__(self, owner: str, field: str, problem: str):
        super().__init__(f"{owner}.{field} {problem}")
        self.owner, self.field = owner, field


def check_finite(owner: str, field: str, x) -> None:
    """Raise FieldError when a concrete `x` holds NaN or inf."""
    a = concrete(x)
    if a is not None and not np.all(np.isfinite(a)):
        raise FieldError(owner, field, f"must be finite, got {a.tolist()}")


class Bound(NamedTuple):
    """The values a float field admits beyond being finite: lo < x (lo <= x where `closed_lo`),
    x < hi (x <= hi where `closed_hi`)."""

    lo: float = -math.inf
    hi: float = math.inf
    closed_lo: bool = True
    closed_hi: bool = True
    finite: bool = True  # False: +-inf admitted where the bounds admit it (never NaN)

    def describe(self) -> str:
        if not self.finite:  # "finite and > 0" -> "> 0 or inf"
            return Bound(*self[:4]).describe().removeprefix("finite and ") + " or inf"
        if self.hi == math.inf:
            return (
                "finite"
                if self.lo == -math.inf
                else f"finite and {'>=' if self.closed_lo else '>'} {self.lo:g}"
            )
        left, right = "[("[not self.closed_lo], "])"[not self.closed_hi]
        return f"finite and in {left}{self.lo:g}, {self.hi:g}{right}"

    def breaks(self, a, xp):
        """Where a value of `a` breaks the bound (NumPy or jnp as `xp`)."""
        below = (a < self.lo) if self.closed_lo else (a <= self.lo)
        above = (a > self.hi) if self.closed_hi else (a >= self.hi)
        return below | above | (~xp.isfinite(a) if self.finite else xp.isnan(a))


FINITE = Bound()
POSITIVE = Bound(0.0, closed_lo=False)
NON_NEGATIVE = Bound(0.0)
# What each float field admits, by (class, field) or by field name; finite elsewhere. The
# constructors check the same bounds, so values set around them (`eqx.tree_at`) meet them too.
BOUNDS = {
    "index": POSITIVE,
    "absorption": NON_NEGATIVE,
    "constant": NON_NEGATIVE,
    "linear": NON_NEGATIVE,
    "quadratic": NON_NEGATIVE,
    ("Camera", "fov"): Bound(0.0, 180.0, False, False),
    ("Camera", "aspect"): POSITIVE,
    ("SpotLight", "angle"): Bound(0.0, 180.0, False, True),
    ("SpotLight", "blend"): Bound(0.0, 1.0),
    ("SpotLight", "exponent"): NON_NEGATIVE,
    ("SpotLight", "cutoff"): Bound(0.0, closed_lo=False, finite=False),
    ("DiscLight", "radius"): NON_NEGATIVE,
    ("SphereLight", "radius"): NON_NEGATIVE,
    ("Cone", "height"): POSITIVE,
    ("Sphere", "radius"): POSITIVE,  # constructor arguments, kept in the transform
    ("Box", "size"): POSITIVE,
    ("Cone", "bottom_radius"): NON_NEGATIVE,
    ("Cone", "top_radius"): NON_NEGATIVE,
}


def bound_of(owner: str, field: str) -> Bound:
    return BOUNDS.get((owner, field), BOUNDS.get(field, FINITE))


def check_bound(owner: str, field: str, x) -> None:
    """Raise FieldError when a concrete `x` breaks the bound of `owner.field` (`BOUNDS`): the
    constructors' check, the same as `checked_scene`'s of values set around them."""
    a = concrete(x)
    bound = bound_of(owner, field)
    if a is not None and np.any(bound.breaks(a, np)):
        raise FieldError(owner, field, f"must be {bound.describe()}, got {a.tolist()}")


class _Spec(NamedTuple):
    """What a field's annotation says of its values: a fixed shape (None: any) and whether
    they are floats."""

    shape: tuple[int, ...] | None
    is_float: bool


def _spec(annotation) -> _Spec:
    """The `_Spec` of a jaxtyping annotation (or of a union with one), e.g. (3,) for RGB."""
    for option in (annotation, *typing.get_args(annotation)):
        dims = getattr(option, "dim_str", None)
        if dims is not None:
            words = dims.split()
            shape = tuple(int(w) for w in words) if all(w.isdigit() for w in words) else None
            return _Spec(shape, "float32" in getattr(option, "dtypes", ()))
    return _Spec(None, False)


@functools.cache
def _field_specs(cls: type) -> dict:
    return {k: _spec(v) for k, v in typing.get_type_hints(cls).items()}


@functools.cache
def _array_fields(cls: type) -> tuple[str, ...]:
    """The names of a module class's fields that are not static."""
    return tuple(f.name for f in dataclasses.fields(cls) if not f.metadata.get("static", False))


@functools.cache
def _is_float(dtype) -> bool:
    return bool(jnp.issubdtype(dtype, jnp.floating))


class _Leaf(NamedTuple):
    """An array field below the scene: where it is (`path` for messages, `keys` to reach it),
    its value, what it admits, and its leading axes (one per `vertex_materials` above it)."""

    path: str
    keys: tuple
    value: object
    bound: Bound
    spec: _Spec
    batch: int


def _leaves(module, path: str, keys: tuple, batch: int, out: list, skip=frozenset()) -> None:
    """Every array field below `module` as a `_Leaf` (in `out`); the modules in tuples whose
    ids are in `skip` are left out."""
    specs, owner = _field_specs(type(module)), type(module).__name__
    for name in _array_fields(type(module)):
        value = getattr(module, name)
        where, at = f"{path}.{name}", (*keys, name)
        extra = batch + (name == "vertex_materials")
        if isinstance(value, eqx.Module):
            _leaves(value, where, at, extra, out)
        elif isinstance(value, tuple) and all(isinstance(v, eqx.Module) for v in value):
            for i, item in enumerate(value):
                if id(item) not in skip:
                    _leaves(item, f"{where}[{i}]", (*at, i), extra, out)
        elif value is not None:
            spec = specs.get(name, _Spec(None, False))
            out.append(_Leaf(where, at, value, bound_of(owner, name), spec, extra))


def _as_array(leaf: _Leaf):
    """The leaf's value as the constructors make it: a float field's Python or NumPy number,
    int, list or weakly typed array as an array of the default float dtype, a scalar broadcast
    to an (n,) shape.
    ValueError naming the leaf for a value of another shape, or not a number."""
    value, spec = leaf.value, leaf.spec
    is_jax = isinstance(value, jax.Array | jax.core.Tracer)
    # a weakly typed array (`jnp.full(3, 0.3)`) is made strong: it would compile apart
    as_built = is_jax and value.dtype == jnp.result_type(float) and not jax.typeof(value).weak_type
    if spec.is_float and not as_built:
        try:
            value = (
                float_array(value)
                if not _has_tracer(value)
                else jnp.asarray(value, jnp.result_type(float))
            )
        except (TypeError, ValueError):
            raise ValueError(
                f"{leaf.path} must be a number or an array of numbers, got {leaf.value!r}"
            ) from None
    shape = jnp.shape(value)[leaf.batch :]
    if spec.shape is None or shape == spec.shape:
        return value
    scalar_ok = len(spec.shape) == 1 and not leaf.batch
    if scalar_ok and shape == ():
        return float_array(value, spec.shape)
    allowed = f"{spec.shape}" + (" or ()" if scalar_ok else "")
    axes = f" (after {leaf.batch} leading axis)" if leaf.batch else ""
    raise ValueError(f"{leaf.path} must have shape {allowed}, got {shape}{axes}")


def _has_tracer(value) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(value))


def _with_leaves(scene, changed: list):
    """The scene with the leaf at each `keys` of `changed` (keys, value) replaced; an object or
    light none of whose leaves changed keeps its identity (what is remembered of it, by it)."""
    parts = {"objects": list(scene.objects), "lights": list(scene.lights)}
    inner: dict[tuple, list] = {}  # (part, index) -> [(keys within it, value)]
    own = []  # the scene's own leaves and its camera's
    for keys, value in changed:
        if keys[0] in parts:
            inner.setdefault(keys[:2], []).append((keys[2:], value))
        else:
            own.append((keys, value))
    for (part, i), items in inner.items():
        where = lambda x, items=items: [_get(x, keys) for keys, _ in items]
        parts[part][i] = eqx.tree_at(where, parts[part][i], [v for _, v in items])
    if own:
        scene = eqx.tree_at(lambda s: [_get(s, k) for k, _ in own], scene, [v for _, v in own])
    return dataclasses.replace(
        scene, objects=tuple(parts["objects"]), lights=tuple(parts["lights"])
    )


def _get(tree, keys: tuple):
    for key in keys:
        tree = tree[key] if isinstance(key, int) else getattr(tree, key)
    return tree


_verdicts = IdentityMemo()  # per frozen array: {bound: whether it breaks it}


def _breaks(value, bound: Bound) -> bool:
    """Whether a concrete float array breaks `bound` (remembered per frozen array)."""
    verdicts = _verdicts.get(value)
    if verdicts is None:
        verdicts = {}
        _verdicts.put(value, verdicts)
    if bound not in verdicts:
        verdicts[bound] = bool(np.any(bound.breaks(np.asarray(value), np)))
    return verdicts[bound]


def _check_concrete(leaf: _Leaf, value) -> None:
    """Raise ValueError when a concrete float `value` breaks its bound."""
    if _breaks(value, leaf.bound):
        got = np.asarray(value).tolist()
        raise ValueError(f"{leaf.path} must be {leaf.bound.describe()}, got {got}")


_passed = IdentityMemo()  # the objects and lights found good by `checked_scene`


def _flags(checks: list) -> tuple[jax.Array, list[str]]:
    """Whether each traced leaf breaks its bound, (n,), and the messages in that order, for
    `checks` of (value, bound, message): tested per (bound, shape, dtype) on the leaves stacked,
    a few operations per group instead of a few per leaf."""
    groups: dict[tuple, list] = {}
    for value, bound, message in checks:
        key = (bound, jnp.shape(value), jnp.result_type(value))
        groups.setdefault(key, []).append((value, message))
    flags, messages = [], []
    for (bound, shape, _), members in groups.items():
        bad = bound.breaks(stack([v for v, _ in members]), jnp)
        flags.append(jnp.any(bad.reshape(len(members), math.prod(shape)), axis=1))
        messages += [m for _, m in members]
    return jnp.concatenate(flags), messages


def checked_scene(scene) -> tuple:
    """The scene, checked and normalised before tracing, and a `guard` for the outputs of
    programs that read it. Every float leaf is made what its constructor makes (a Python or
    NumPy number, an int or a list becomes a float array; a scalar in an RGB or 3-vector field
    broadcasts to (3,)); a leaf of another shape, or not a number, is a ValueError naming its
    path. Concrete float leaves are checked against `BOUNDS` (finite, `index` > 0, ...:
    ValueError). Traced ones get the same checks in the program: `guard(outputs)` attaches them
    to the outputs (one `eqx.branched_error_if`, naming the first bad leaf; the identity when no
    leaf is traced), so they run wherever the outputs are computed. Catches values set around
    the constructors, e.g. by `eqx.tree_at`."""
    # the objects and lights that passed before (frozen: they still do) are not walked again
    parts = (*scene.objects, *scene.lights)
    passed = {id(x) for x in parts if _passed.get(x, False)}
    leaves: list = []
    _leaves(scene, "Scene", (), 0, leaves, passed)
    checks, changed = [], []  # (value, bound, message) of each traced float leaf; new leaves
    for leaf in leaves:
        value = _as_array(leaf)
        if value is not leaf.value:
            changed.append((leaf.keys, value))
        if not leaf.spec.is_float and not _is_float(
            getattr(value, "dtype", None) or jnp.result_type(value)
        ):
            continue
        if not isinstance(value, jax.core.Tracer):  # on the host: jnp would stage the check
            _check_concrete(leaf, value)
        else:
            checks.append((value, leaf.bound, f"{leaf.path} must be {leaf.bound.describe()}"))
    if changed:
        scene = _with_leaves(scene, changed)
        parts = (*scene.objects, *scene.lights)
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
