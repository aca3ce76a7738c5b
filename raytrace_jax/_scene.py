"""The `Scene` pytree and its static features: what the compiled program must model."""

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import numpy as np

from ._camera import Camera
from ._conventions import LECTURE, Conventions
from ._custom_types import RGB
from ._lights import AbstractLight
from ._textures import Texture, textured_fields
from ._validate import check_finite, float_array, memo_by_identity
from .geometry import AbstractShape
from .geometry._shape import kinds_of

_rgb = lambda x: float_array(x, (3,))


class Scene(eqx.Module):
    """Everything a render needs. Float leaves are differentiable; structure is static.

    **Attributes:**

    - `camera`: a `Camera`.
    - `objects`: a tuple of primitives, each an `AbstractShape` (`Sphere`, `Box`, `Square`,
      `Cylinder`, `Cone`, `TriangleMesh` or a kind of your own) with its own `Material`.
    - `lights`: a tuple of lights: `PointLight`, `DirectionalLight`, `SpotLight`, `RectLight`,
      `DiscLight`, `SphereLight`.
    - `ambient`: the ambient light I_a, (3,).
    - `background`: the colour of rays that hit nothing, (3,).
    - `conventions`: a static `Conventions` (lecture semantics by default).
    - `names`: static `(name, object indices)` pairs: the `name` of each object of a `.ray` file,
      and of each named material with the objects made of it (`fit` selects parameters by them).
    """

    camera: Camera
    objects: tuple
    lights: tuple
    ambient: RGB = eqx.field(converter=_rgb, default=0.0)
    background: RGB = eqx.field(converter=_rgb, default=0.0)
    conventions: Conventions = eqx.field(static=True, default=LECTURE)
    names: tuple[tuple[str, tuple[int, ...]], ...] = eqx.field(static=True, default=())

    def __check_init__(self):
        if not isinstance(self.camera, Camera):
            raise ValueError(f"Scene.camera must be a Camera, got {type(self.camera).__name__}")
        for i, obj in enumerate(self.objects):
            if not isinstance(obj, AbstractShape):
                raise ValueError(f"Scene.objects[{i}] is a {type(obj).__name__}, not a primitive")
        _check_kinds(kinds_of(self.objects))
        for i, light in enumerate(self.lights):
            if not isinstance(light, AbstractLight):
                raise ValueError(f"Scene.lights[{i}] is a {type(light).__name__}, not a light")
        check_finite("Scene", "ambient", self.ambient)
        check_finite("Scene", "background", self.background)


def _check_kinds(kinds: tuple[type, ...]) -> None:
    """The kinds of a scene's objects have distinct names (a kind's name keys its group's light
    buffers and names its scope), and at most one blends corner values (the corner tables are
    one group's)."""
    by_name = {}
    for kind in kinds:
        other = by_name.setdefault(kind.__name__, kind)
        if other is not kind:
            raise ValueError(
                f"Scene.objects: two primitive kinds are named {kind.__name__} "
                f"({other.__module__} and {kind.__module__}); rename one"
            )
    blending = [k.__name__ for k in kinds if k.blends_corners]
    if len(blending) > 1:
        raise ValueError(f"Scene.objects: at most one kind may blend corner values, got {blending}")


@memo_by_identity
def _may_be_nonzero(x) -> bool:
    """False only for a concrete all-zero array: a traced value may become non-zero, and a
    texture is taken as non-zero (not read back from the device at every render)."""
    if isinstance(x, Texture):
        return True
    return isinstance(x, jax.core.Tracer) or bool(np.any(np.asarray(x) != 0))


@dataclasses.dataclass(frozen=True)
class Features:
    """The static structure of a scene that decides the shape of the compiled program.

    `may_reflect[i]` / `may_transmit[i]` say whether object i's material can spawn a reflected /
    refracted ray: False only when its k_r / k_t is concretely zero (not traced, so not being
    differentiated). No reflection or refraction step is compiled when no object needs one;
    likewise the Fresnel weights (`fresnel[i]`: object i's material asks for them) and the
    Beer-Lambert absorption (`may_absorb[i]`: its absorption is not concretely zero).
    """

    kinds: tuple[type, ...]
    may_reflect: tuple[bool, ...]
    may_transmit: tuple[bool, ...]
    n_lights: int
    vertex_materials: bool = False  # some mesh blends per-vertex materials
    fresnel: tuple[bool, ...] = ()
    may_absorb: tuple[bool, ...] = ()
    textured: tuple[tuple[int, str], ...] = ()  # (object, field) of the mapped material fields

    @property
    def any_fresnel(self) -> bool:
        """Some object that reflects or refracts weighs its rays by the Fresnel term."""
        both = zip(self.fresnel, self.may_reflect, self.may_transmit)
        return any(f and (r or t) for f, r, t in both)

    @property
    def absorption(self) -> bool:
        """Some object that refracts absorbs along the rays inside it."""
        return any(a and t for a, t in zip(self.may_absorb, self.may_transmit))

    @property
    def reflection(self) -> bool:
        return any(self.may_reflect)

    @property
    def refraction(self) -> bool:
        return any(self.may_transmit)

    @classmethod
    def of(cls, scene: Scene) -> "Features":
        each = [_object_features(o) for o in scene.objects]
        return cls(
            kinds=kinds_of(scene.objects),
            may_reflect=tuple(f.reflect for f in each),
            may_transmit=tuple(f.transmit for f in each),
            n_lights=len(scene.lights),
            vertex_materials=any(f.vertex for f in each),
            fresnel=tuple(f.fresnel for f in each),
            may_absorb=tuple(f.absorb for f in each),
            textured=tuple((i, field) for i, f in enumerate(each) for field in f.textured),
        )


class _ObjectFeatures(NamedTuple):
    """What one object adds to `Features`."""

    reflect: bool
    transmit: bool
    absorb: bool
    vertex: bool  # materials given at its corners (a mesh's per-vertex materials)
    fresnel: bool
    textured: tuple[str, ...]  # its material's fields that are textures


@memo_by_identity
def _object_features(o) -> _ObjectFeatures:
    materials = o.materials()
    may = lambda field: any(_may_be_nonzero(getattr(m, field)) for m in materials)
    textured = tuple(f for _, f in textured_fields((o,)))
    return _ObjectFeatures(
        may("reflective"),
        may("transmissive"),
        may("absorption"),
        len(materials) > 1,
        o.material.fresnel,
        textured,
    )
