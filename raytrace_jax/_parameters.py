"""The parameters of a fit: which scene values are free, their bounds, and the map to free space.

A `Parameter` reads and writes one value of a `Scene` (a leaf, a translation, or a material
shared by the objects of one `.ray` name). `select` builds them from `eqx.tree_at`-style
functions or from names (`"glass.index"`, `"camera.fov"`, `"lights[0].position"`,
`"objects[2].translation"`). Bounds are kept by reparameterisation: the solver moves a free
u in R and the scene sees x = lo + (hi - lo) sigmoid(u), lo + softplus(u) or hi - softplus(u).
"""

import math
import re
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._dispersion import Cauchy
from ._scene import Scene
from ._textures import Texture

_COEFFICIENTS = ("emissive", "ambient", "diffuse", "specular", "reflective", "transmissive")
MATERIAL_FIELDS = (*_COEFFICIENTS, "shininess", "index", "absorption")

# Default bounds by field name: Material coefficients in [0, 1], index above 1.
_BOUNDS = {f: (0.0, 1.0) for f in _COEFFICIENTS} | {
    "index": (1.0, math.inf),
    "shininess": (0.0, math.inf),
    "absorption": (0.0, math.inf),
    "color": (0.0, math.inf),
    "constant": (0.0, math.inf),
    "linear": (0.0, math.inf),
    "quadratic": (0.0, math.inf),
    "fov": (0.0, 180.0),
    "radius": (0.0, math.inf),
    "angle": (0.0, 180.0),  # a spot light's cone
    "blend": (0.0, 1.0),
    "exponent": (0.0, math.inf),
}
# Fields whose change moves no edge in the image: plain AD is their exact gradient.
_SHADING = {*MATERIAL_FIELDS} - {"index"} | {"color", "constant", "linear", "quadratic"}
_SCENE_SHADING = {"ambient", "background"}

# A start on a bound is moved inside by this fraction of the range (or of max(1, |bound|)).
INSIDE = 1e-3


class _Path(NamedTuple):
    """One leaf of the scene, at a `jax.tree_util` key path."""

    path: tuple

    def get(self, scene: Scene) -> jax.Array:
        for key in self.path:
            scene = _step(scene, key)
        return scene

    def set(self, scene: Scene, value) -> Scene:
        return eqx.tree_at(self.get, scene, value)


class _ObjectField(NamedTuple):
    """A field of objects `indices`, set together: `part` "material" (a material field),
    "texels" (a mapped material field's texels), "translation" (the transform's last column) or
    "geometry" (a leaf of the object itself)."""

    indices: tuple[int, ...]
    field: str
    part: str

    def _of(self, scene: Scene, i: int):
        obj = scene.objects[i]
        if self.part == "translation":
            return obj.transform[:3, 3]
        if self.part == "geometry":
            return getattr(obj, self.field)
        value = getattr(obj.material, self.field)
        return value.texels if self.part == "texels" else value

    def get(self, scene: Scene) -> jax.Array:
        return self._of(scene, self.indices[0])

    def set(self, scene: Scene, value) -> Scene:
        if self.part == "translation":
            where = lambda t: [t.objects[i].transform for i in self.indices]
            moved = [scene.objects[i].transform.at[:3, 3].set(value) for i in self.indices]
            return eqx.tree_at(where, scene, moved)
        where = lambda t: [self._of(t, i) for i in self.indices]
        return eqx.tree_at(where, scene, [value] * len(self.indices))


class Parameter(NamedTuple):
    """One fitted value: where it is in a scene (`get(scene)`, `set(scene, value) -> scene`),
    its `bounds` (lo, hi) and whether changing it moves edges in the image (`moves_edges`).
    Compared by value, so that fits of the same parameters share their compiled step."""

    name: str
    at: _Path | _ObjectField
    bounds: tuple[float, float]
    moves_edges: bool

    def get(self, scene: Scene) -> jax.Array:
        return self.at.get(scene)

    def set(self, scene: Scene, value) -> Scene:
        return self.at.set(scene, value)


def select(
    scene: Scene,
    where: str | Sequence[str] | Callable,
    bounds: Mapping[str, tuple[float, float]] | None = None,
) -> tuple[Parameter, ...]:
    """The parameters `where` names: a function of the scene returning leaves (as
    `eqx.tree_at` takes it), a name, or a sequence of names. `bounds` overrides the default
    bounds by parameter name."""
    if callable(where):
        params = _from_function(scene, where)
    else:
        names = [where] if isinstance(where, str) else list(where)
        if not names or not all(isinstance(n, str) for n in names):
            raise ValueError(f"where must be a function of the scene or names, got {where!r}")
        params = tuple(_from_name(scene, n) for n in names)
    if not params:
        raise ValueError("where selects no parameter")
    seen = [p.name for p in params]
    if len(set(seen)) != len(seen):
        raise ValueError(f"where selects a parameter twice: {seen}")
    bounds = dict(bounds or {})
    for name, (lo, hi) in bounds.items():
        if name not in seen:
            raise ValueError(f"bounds name {name!r}, which is not fitted (fitted: {seen})")
        if not lo < hi:
            raise ValueError(f"bounds of {name!r} must have lo < hi, got ({lo}, {hi})")
    return tuple(p._replace(bounds=bounds.get(p.name, p.bounds)) for p in params)


def _leaf(path: tuple, field: str, scene_level: bool) -> Parameter:
    """A parameter that is one leaf of the scene, at a `jax.tree_util` key path."""
    name = jax.tree_util.keystr(path).lstrip(".")
    shading = field in (_SCENE_SHADING if scene_level else _SHADING)
    return Parameter(name, _Path(path), _BOUNDS.get(field, (-math.inf, math.inf)), not shading)


def _step(node, key):
    if isinstance(key, jax.tree_util.GetAttrKey):
        return getattr(node, key.name)
    if isinstance(key, jax.tree_util.SequenceKey):
        return node[key.idx]
    raise ValueError(f"cannot follow {key!r}")


def _from_function(scene: Scene, where: Callable) -> tuple[Parameter, ...]:
    """Parameters for the leaves that `where(scene)` returns, found by their key paths."""
    paths = jax.tree_util.tree_flatten_with_path(scene)[0]
    treedef = jax.tree.structure(scene)
    marked = jax.tree.unflatten(treedef, [_Mark(i) for i in range(len(paths))])
    try:
        chosen = where(marked)
    except Exception as e:
        raise ValueError(f"where(scene) failed: {type(e).__name__}: {e}") from None
    chosen = chosen if isinstance(chosen, (tuple, list)) else (chosen,)
    params = []
    for c in chosen:
        if not isinstance(c, _Mark):
            raise ValueError(
                "where must return leaves of the scene (float arrays, as eqx.tree_at takes "
                f"them), got {type(c).__name__}"
            )
        path, leaf = paths[c.i]
        if not jnp.issubdtype(jnp.result_type(leaf), jnp.floating):
            raise ValueError(f"{jax.tree_util.keystr(path)} is not a float: not differentiable")
        last = path[-1]
        field = last.name if isinstance(last, jax.tree_util.GetAttrKey) else ""
        params.append(_leaf(path, field, scene_level=len(path) == 1))
    return tuple(params)


class _Mark:
    """Stands for leaf `i` while `where` runs, so that its choice can be traced to a path."""

    def __init__(self, i: int):
        self.i = i


_NAME = re.compile(
    r"^(?:(camera|ambient|background)|(lights|objects)\[(\d+)\]|([^.\[\]]+))(\.material)?"
    r"(?:\.(\w+))?$"
)
_FORMS = "NAME.FIELD for a .ray name, objects[i].FIELD, lights[i].FIELD, camera.FIELD, ambient"


def _from_name(scene: Scene, name: str) -> Parameter:
    """`camera.FIELD`, `lights[i].FIELD`, `objects[i].FIELD`, `ambient`, `background`, or
    `NAME.FIELD` for a `.ray` name (`Scene.names`). An object's FIELD is a material field, a
    geometry leaf (`transform`, a mesh's `vertices`) or `translation` (the transform's last
    column); a material field may be written `objects[i].material.FIELD`, as a function's
    parameters are named (`FitResult.values`)."""
    m = _NAME.match(name)
    if m is None:
        raise ValueError(f"bad parameter name {name!r} (one of: {_FORMS})")
    top, seq, idx, ray_name, material, field = m.groups()
    if material and ((seq != "objects" and ray_name is None) or field not in MATERIAL_FIELDS):
        fields = ", ".join(MATERIAL_FIELDS)
        raise ValueError(f"{name!r}: an object's .material has the fields {fields}")
    if top in ("ambient", "background"):
        if field:
            raise ValueError(f"{name!r}: {top} has no fields")
        return _leaf((jax.tree_util.GetAttrKey(top),), top, scene_level=True)
    if top == "camera" or seq == "lights":
        base = scene.camera if top == "camera" else _item(scene.lights, int(idx), name)
        fields = [f.name for f in _float_fields(base)]
        if field not in fields:
            raise ValueError(f"{name!r}: expected one of {', '.join(fields)} after the dot")
        prefix = (
            (jax.tree_util.GetAttrKey("camera"),)
            if top == "camera"
            else (
                jax.tree_util.GetAttrKey("lights"),
                jax.tree_util.SequenceKey(int(idx)),
            )
        )
        return _leaf((*prefix, jax.tree_util.GetAttrKey(field)), field, scene_level=False)
    if seq == "objects":
        _item(scene.objects, int(idx), name)
        indices = (int(idx),)
    else:
        known = dict(scene.names)
        if ray_name not in known:
            listed = ", ".join(known) or "none: give objects or materials a `name` in the .ray file"
            raise ValueError(f"{name!r}: no object or material is named {ray_name!r} ({listed})")
        indices = known[ray_name]
    if not field:
        raise ValueError(f"{name!r}: name a field after the dot (e.g. {name}.index)")
    return _object_field(scene, name, indices, field)


def _item(items: tuple, i: int, name: str):
    if not 0 <= i < len(items):
        raise ValueError(f"{name!r}: the scene has {len(items)}, index {i} is out of range")
    return items[i]


def _float_fields(module) -> list:
    return [
        f
        for f in module.__dataclass_fields__.values()
        if not f.metadata.get("static", False)
        and isinstance(getattr(module, f.name), jax.Array | np.ndarray)
        and jnp.issubdtype(jnp.result_type(getattr(module, f.name)), jnp.floating)
    ]


def _object_field(scene: Scene, name: str, indices: tuple[int, ...], field: str) -> Parameter:
    """A material field, geometry leaf or translation of objects `indices`, set together."""
    first = scene.objects[indices[0]]
    geometry = [f.name for f in _float_fields(first) if f.name != "material"]
    if field in MATERIAL_FIELDS:
        value = getattr(first.material, field)
        if isinstance(value, Cauchy):
            raise ValueError(
                f"{name!r} is a Cauchy index: select its coefficients with a function, e.g. "
                f"where=lambda s: s.objects[{indices[0]}].material.index.b"
            )
        part = "texels" if isinstance(value, Texture) else "material"  # a map: its texels
        at = _ObjectField(indices, field, part)
        return Parameter(name, at, _BOUNDS.get(field, (-math.inf, math.inf)), field == "index")
    if field == "translation" and "transform" in geometry:
        return Parameter(
            name, _ObjectField(indices, field, "translation"), (-math.inf, math.inf), True
        )
    if field in geometry:
        at = _ObjectField(indices, field, "geometry")
        return Parameter(name, at, _BOUNDS.get(field, (-math.inf, math.inf)), True)
    choices = ", ".join((*MATERIAL_FIELDS, "translation", *geometry))
    raise ValueError(f"{name!r}: {type(first).__name__} has no field {field!r} (fields: {choices})")


def to_free(x, bounds: tuple[float, float]):
    """The free value u with `from_free(u) == x` (up to rounding) for x inside `bounds`."""
    lo, hi = bounds
    if math.isfinite(lo) and math.isfinite(hi):
        p = (x - lo) / (hi - lo)
        return jnp.log(p) - jnp.log1p(-p)  # logit
    if math.isfinite(lo):
        return _softplus_inverse(x - lo)
    if math.isfinite(hi):
        return _softplus_inverse(hi - x)
    return x


def from_free(u, bounds: tuple[float, float]):
    """The bounded value of a free u: lo + (hi - lo) sigmoid(u), lo + softplus(u), ..."""
    lo, hi = bounds
    if math.isfinite(lo) and math.isfinite(hi):
        return lo + (hi - lo) * jax.nn.sigmoid(u)
    if math.isfinite(lo):
        return lo + jax.nn.softplus(u)
    if math.isfinite(hi):
        return hi - jax.nn.softplus(u)
    return u


def _softplus_inverse(y):
    # log(e^y - 1) = y + log(1 - e^-y), stable for large y
    return y + jnp.log(-jnp.expm1(-y))


def inside(param: Parameter, x) -> np.ndarray:
    """The start value `x` of `param`, moved off a bound it sits on (by `INSIDE` of the range);
    a value outside the bounds is an error."""
    lo, hi = param.bounds
    x = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{param.name}: the start value {x} is not finite")
    if np.any(x < lo) or np.any(x > hi):
        raise ValueError(f"{param.name}: the start value {x} is outside its bounds ({lo}, {hi})")
    margin = lambda b: INSIDE * (hi - lo if math.isfinite(hi - lo) else max(1.0, abs(b)))
    if math.isfinite(lo):
        x = np.maximum(x, lo + margin(lo))
    if math.isfinite(hi):
        x = np.minimum(x, hi - margin(hi))
    return x
