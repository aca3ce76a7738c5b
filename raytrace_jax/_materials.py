"""Phong/Whitted materials with the fields of the SBT format."""

import dataclasses

import equinox as eqx

from ._custom_types import RGB, Scalar
from ._dispersion import Cauchy
from ._textures import Texture
from ._validate import check_bound, check_finite, float_array

_rgb = lambda x: x if isinstance(x, Texture) else float_array(x, (3,))
_scalar = lambda x: x if isinstance(x, Texture) else float_array(x)
_index = lambda x: x if isinstance(x, (Texture, Cauchy)) else float_array(x)


class Material(eqx.Module):
    """Surface coefficients. RGB fields accept a scalar, which broadcasts to all three channels;
    any field but `absorption` accepts a `Texture` (a map over the surface, `_textures.py`).

    **Attributes:**

    - `emissive` k_e, `ambient` k_a, `diffuse` k_d, `specular` k_s: Phong terms, shape (3,).
    - `reflective` k_r: weight of the mirror ray, shape (3,).
    - `transmissive` k_t: weight of the refracted ray and of light through shadows, shape (3,).
    - `shininess`: Phong exponent n, shape ().
    - `index`: index of refraction (the outside is air, index 1), shape (); must be > 0; a
      `Cauchy` makes it depend on the wavelength (dispersion, `_dispersion.py`).
    - `absorption`: Beer-Lambert absorption coefficient sigma per unit length inside the object,
      shape (3,), >= 0: a ray that travels a length l inside keeps exp(-sigma l) of its weight.
    - `fresnel` (static): weigh the reflected ray by k_r F and the refracted one by
      k_t (1 - F), F the unpolarised dielectric Fresnel reflectance at the hit (1 at total
      internal reflection); the refracted radiance is also scaled by (eta_i / eta_t)^2 unless
      `Conventions.radiance_scaling` is off. Off: the lecture's constant k_r and k_t.
    """

    emissive: RGB = eqx.field(converter=_rgb, default=0.0)
    ambient: RGB = eqx.field(converter=_rgb, default=0.0)
    diffuse: RGB = eqx.field(converter=_rgb, default=0.0)
    specular: RGB = eqx.field(converter=_rgb, default=0.0)
    reflective: RGB = eqx.field(converter=_rgb, default=0.0)
    transmissive: RGB = eqx.field(converter=_rgb, default=0.0)
    shininess: Scalar = eqx.field(converter=_scalar, default=0.0)
    index: Scalar = eqx.field(converter=_index, default=1.0)
    absorption: RGB = eqx.field(converter=_rgb, default=0.0)
    fresnel: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        for name in ("emissive", "ambient", "diffuse", "specular", "reflective", "transmissive"):
            if not isinstance(getattr(self, name), Texture):  # a Texture checks its texels
                check_finite("Material", name, getattr(self, name))
        if not isinstance(self.shininess, Texture):
            check_finite("Material", "shininess", self.shininess)
        if not isinstance(self.index, (Texture, Cauchy)):
            check_bound("Material", "index", self.index)
        check_bound("Material", "absorption", self.absorption)
        if not isinstance(self.fresnel, bool):
            raise ValueError(f"Material.fresnel must be True or False, got {self.fresnel!r}")

    @staticmethod
    def stack(materials) -> "Material":
        """One `Material` whose fields stack those of `materials` along a new leading axis
        (e.g. per-vertex materials of a `TriangleMesh`)."""
        import jax
        import jax.numpy as jnp

        return jax.tree.map(lambda *x: jnp.stack(x), *materials)


# The fields of shape (3,) (the others are scalars), and the float fields in table order.
RGB_FIELDS = tuple(f.name for f in dataclasses.fields(Material) if f.type is RGB)
FLOAT_FIELDS = tuple(f.name for f in dataclasses.fields(Material) if f.type in (RGB, Scalar))
