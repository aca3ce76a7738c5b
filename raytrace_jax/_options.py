"""How to render: `RenderOptions`, one checked, hashable value that every entry point takes.

`render(scene, depth=3)` and `render(scene, RenderOptions(depth=3))` are the same call: the
render keywords of `render`, `search`, `render_batch`, `trace_rays`, `check_gradients` and `fit`
are the fields of `RenderOptions`, given alone or over an `options` value (`fit`'s own
`gradients=` chooses its gradient; its options' `gradients` stays "plain"). An entry point refuses a
field it cannot honour (`spp` for `trace_rays`, whose rays are given) unless it is left at its
default.
"""

import dataclasses
import math
from collections.abc import Iterable, Mapping

import jax
import numpy as np

from ._dispersion import WAVELENGTHS
from ._edges import EdgeGradients
from ._validate import is_count


def _real(name: str, x) -> float:
    """`x` as a Python float (a setting: concrete, hashable), or a ValueError naming it."""
    try:
        if isinstance(x, (bool, np.bool_, str)):
            raise TypeError
        return float(x)
    except (TypeError, ValueError):  # a traced value's ConcretizationTypeError included
        raise ValueError(f"{name} must be a number, got {x!r}") from None


_EDGE_COUNTS = ("spp", "iterations", "rounds", "warp")  # EdgeGradients' integers


def checked_edges(edges: EdgeGradients) -> EdgeGradients:
    """`edges` checked, its numbers as Python numbers."""
    if not is_count(edges.spp, square=True):
        raise ValueError(f"EdgeGradients.spp must be a perfect square, got {edges.spp!r}")
    if edges.refine is not None and not is_count(edges.refine, square=True):
        raise ValueError(
            f"EdgeGradients.refine must be a perfect square or None, got {edges.refine!r}"
        )
    capacity = _real("EdgeGradients.capacity", edges.capacity)
    if not capacity > 0:
        raise ValueError(f"EdgeGradients.capacity must be > 0, got {edges.capacity!r}")
    trees = _real("EdgeGradients.trees", edges.trees)
    if not 0 < trees < math.inf:
        raise ValueError(f"EdgeGradients.trees must be finite and > 0, got {edges.trees!r}")
    crowded = _real("EdgeGradients.crowded", edges.crowded)
    if not 0 <= crowded < math.inf:
        raise ValueError(f"EdgeGradients.crowded must be finite and >= 0, got {edges.crowded!r}")
    for name, least in (("iterations", 1), ("rounds", 1), ("warp", 0)):
        value = getattr(edges, name)
        if not is_count(value, least):
            raise ValueError(f"EdgeGradients.{name} must be an integer >= {least}, got {value!r}")
    counts = {name: int(getattr(edges, name)) for name in _EDGE_COUNTS}
    refine = None if edges.refine is None else int(edges.refine)
    return edges._replace(**counts, refine=refine, capacity=capacity, crowded=crowded, trees=trees)


def _checked_devices(devices) -> tuple[jax.Device, ...] | None:
    if devices is None:
        return None
    iterable = isinstance(devices, Iterable) and not isinstance(devices, (str, jax.Device))
    given, devices = devices, tuple(np.ravel(np.asarray(devices, object))) if iterable else ()
    if not devices or not all(isinstance(d, jax.Device) for d in devices):
        raise ValueError(f"devices must be a non-empty sequence of jax devices, got {given!r}")
    if len(set(devices)) != len(devices):
        raise ValueError("devices: each device may be given once")
    return devices


@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """The settings of a render, checked when made; hashable, so a jitted function may take
    them as a static argument.

    **Arguments:**

    - `depth`: reflection/refraction levels after the primary hit (0: local shading only).
    - `spp`: samples per pixel on a deterministic stratified grid (a perfect square), box filter.
    - `capacity`: ray buffer size per level as a fraction of the primary rays (its chunks
      that no ray fills are skipped: a larger buffer costs memory, little time); `inf` traces
      the dense tree. An overflow is retried with a larger buffer, never silently dropped;
      under jit or vmap, where it cannot be retried, it raises. None (default): 1.0, or what
      an overflow of a concrete render of the same structure grew it to.
    - `threshold`: rays whose path weight falls below it (all channels) are not traced.
    - `accelerate`: use a BVH for meshes with many triangles and for kinds with many objects
      (else every triangle and object is tested).
    - `devices`: spread the work over these devices (e.g. `jax.devices()`): the image rows of
      `render`, the scenes of `render_batch`; None: one device.
    - `gradients`: `"plain"`, AD of the samples (the image's derivative misses what edges that
      move contribute to the pixel integrals); `"edges"`, or an `EdgeGradients` with its
      settings, adds the boundary term of edges seen directly or through mirrors and glass,
      and takes the camera frame's derivative by the divergence theorem (the image is the
      same; docs/edges.md).
    - `wavelengths`: spectral samples of a scene with a dispersive (`Cauchy`) index: one image
      per sample, mixed by the CIE colour matching functions; else unused.
    """

    depth: int = 5
    spp: int = 1
    capacity: float | None = None
    threshold: float = 0.0
    accelerate: bool = True
    devices: tuple[jax.Device, ...] | None = None
    gradients: str | EdgeGradients = "plain"
    wavelengths: int = WAVELENGTHS

    def __post_init__(self):
        if not is_count(self.depth, 0):
            raise ValueError(f"depth must be an integer >= 0, got {self.depth!r}")
        if not is_count(self.spp, square=True):
            raise ValueError(
                f"spp must be a positive perfect square (1, 4, 9, ...), got {self.spp!r}"
            )
        capacity = None if self.capacity is None else _real("capacity", self.capacity)
        if capacity is not None and not capacity > 0:
            raise ValueError(f"capacity must be None or > 0, got {self.capacity!r}")
        threshold = _real("threshold", self.threshold)
        if not threshold >= 0:
            raise ValueError(f"threshold must be >= 0, got {self.threshold!r}")
        if not isinstance(self.accelerate, (bool, np.bool_)):
            raise ValueError(f"accelerate must be True or False, got {self.accelerate!r}")
        named = isinstance(self.gradients, str) and self.gradients in ("plain", "edges")
        if not (named or isinstance(self.gradients, EdgeGradients)):
            raise ValueError(
                f"gradients must be 'plain', 'edges' or an EdgeGradients, got {self.gradients!r}"
            )
        # "edges" is the default EdgeGradients: equal options, one compiled program
        gradients = EdgeGradients() if self.gradients == "edges" else self.gradients
        if isinstance(gradients, EdgeGradients):
            gradients = checked_edges(gradients)
        if not is_count(self.wavelengths):
            raise ValueError(f"wavelengths must be an integer >= 1, got {self.wavelengths!r}")
        normal = dict(depth=int(self.depth), spp=int(self.spp), accelerate=bool(self.accelerate))
        normal.update(capacity=capacity, threshold=threshold, gradients=gradients)
        normal.update(devices=_checked_devices(self.devices), wavelengths=int(self.wavelengths))
        for name, value in normal.items():
            object.__setattr__(self, name, value)

    @property
    def edges(self) -> EdgeGradients | None:
        """The edge term's settings (None: plain AD)."""
        return None if self.gradients == "plain" else self.gradients

    def refuse(self, entry: str, unused: Mapping[str, str]) -> "RenderOptions":
        """These options, after refusing each field of `unused` (name -> why `entry` cannot
        honour it) that is not at its default."""
        defaults = RenderOptions()
        for name, why in unused.items():
            value = getattr(self, name)
            if value != getattr(defaults, name):
                shown = "'edges'" if value == EdgeGradients() else repr(value)  # as it is spelled
                raise ValueError(f"{entry}: {name}={shown} does not apply: {why}")
        return self


# a pytree of no leaves: `jax.jit(rt.render)(scene, options)` takes it as static
jax.tree_util.register_static(RenderOptions)
FIELDS = tuple(f.name for f in dataclasses.fields(RenderOptions))


def options_of(entry: str, options: RenderOptions | None, settings: Mapping) -> RenderOptions:
    """The options of a call of `entry`: `options` (None: the defaults) with the keyword
    `settings` (fields of RenderOptions) over them."""
    if options is None:
        options = RenderOptions()
    elif not isinstance(options, RenderOptions):
        raise TypeError(f"{entry}: options must be a RenderOptions, got {type(options).__name__}")
    unknown = [name for name in settings if name not in FIELDS]
    if unknown:
        raise TypeError(
            f"{entry}() got an unexpected keyword argument {unknown[0]!r}; its settings are the "
            f"fields of RenderOptions: {', '.join(FIELDS)}"
        )
    traced = [name for name, value in settings.items() if isinstance(value, jax.core.Tracer)]
    if traced:  # e.g. `jax.jit(rt.render)(scene, depth=3)`: jit traces keyword arguments
        raise ValueError(
            f"{entry}: the setting {traced[0]}= is traced; settings shape the program: pass "
            f"`RenderOptions({traced[0]}=...)` as the options argument (static under jit), or "
            f"name {traced[0]!r} in jit's static_argnames"
        )
    return dataclasses.replace(options, **settings) if settings else options
