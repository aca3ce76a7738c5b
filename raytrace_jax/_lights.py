"""Light sources: point lights with distance attenuation, directional lights (`sbt-ray-format.md` 3.3).

The scene's ambient light I_a is a field of `Scene`, not a light object.
"""

import equinox as eqx
import numpy as np

from ._custom_types import RGB, Scalar, Vec3
from ._validate import check_finite, concrete, float_array

_vec3 = lambda x: float_array(x, (3,))


class PointLight(eqx.Module):
    """A point light. Distance attenuation f(d) = min(1, 1 / (constant + linear d + quadratic d^2)).

    **Attributes:** `position` (3,), `color` (3,), `constant`, `linear`, `quadratic` scalars.
    """

    position: Vec3 = eqx.field(converter=_vec3)
    color: RGB = eqx.field(converter=_vec3, default=1.0)
    constant: Scalar = eqx.field(converter=float_array, default=0.0)
    linear: Scalar = eqx.field(converter=float_array, default=0.0)
    quadratic: Scalar = eqx.field(converter=float_array, default=1.0)

    def __check_init__(self):
        for name in ("position", "color", "constant", "linear", "quadratic"):
            check_finite("PointLight", name, getattr(self, name))
        coeffs = [concrete(getattr(self, n)) for n in ("constant", "linear", "quadratic")]
        if all(c is not None for c in coeffs):
            if any(c < 0 for c in coeffs) or not any(c > 0 for c in coeffs):
                raise ValueError(
                    "PointLight attenuation coefficients must be >= 0 and not all 0, got "
                    f"constant={float(coeffs[0])}, linear={float(coeffs[1])}, "
                    f"quadratic={float(coeffs[2])}"
                )


class DirectionalLight(eqx.Module):
    """A light at infinity. `direction` is where the light travels (the light is at -direction)."""

    direction: Vec3 = eqx.field(converter=_vec3)
    color: RGB = eqx.field(converter=_vec3, default=1.0)

    def __check_init__(self):
        check_finite("DirectionalLight", "direction", self.direction)
        check_finite("DirectionalLight", "color", self.color)
        d = concrete(self.direction)
        if d is not None and not np.any(d != 0):
            raise ValueError("DirectionalLight.direction must be a non-zero vector")
