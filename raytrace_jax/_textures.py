"""Texture maps: a material field given as an image, looked up at each hit's uv.

`Material(diffuse=Texture.read("wood.png"))` makes k_d vary over the surface; any field can be
mapped (an RGB field takes the texel's colour, a scalar field its luminance 0.299 R + 0.587 G +
0.114 B, as the SBT format reads a map). The lookup is bilinear between texel centres,
differentiable in the texels (a texture can be fitted) and in uv. uv conventions, per primitive,
are the `uv` functions of `geometry` (the square's is the format's: (x + 0.5, y + 0.5)); v = 0 is
the image's bottom row, so an image shows upright on a square (as the SBT skeletons read BMPs,
bottom-up).

The program has texture code only where a scene maps a field (`Features.textured`).
"""

import os

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.scipy.ndimage import map_coordinates

from ._custom_types import Array, Float
from ._image_files import read_image
from ._validate import check_finite, float_array

LUMINANCE = (0.299, 0.587, 0.114)


class Texture(eqx.Module):
    """An image `texels` (h, w, c), c = 1 or 3, linear values (what the field takes at a texel)."""

    texels: Float[Array, "h w c"]

    def __init__(self, texels):
        a = float_array(texels)  # on the host first: a NaN reaches the check below
        if a.ndim == 2:
            a = a[..., None]
        if a.ndim != 3 or a.shape[-1] not in (1, 3, 4) or min(a.shape[:2]) < 1:
            raise ValueError(
                f"Texture.texels must have shape (h, w, 1 or 3; 4 drops alpha), got {a.shape}"
            )
        self.texels = a[..., :3]  # an alpha channel is dropped
        check_finite("Texture", "texels", self.texels)

    @classmethod
    def read(cls, path: str | os.PathLike, encoding: str = "raw") -> "Texture":
        """An image file through OpenImageIO. 8-bit values are taken as stored, v / 255
        (`encoding="raw"`, what the SBT skeletons do), or decoded from sRGB (`"srgb"`)."""
        return cls(read_image(path, encoding=encoding))

    def lookup(self, uv: Array) -> Array:
        """Bilinear values (n, c) at uv (n, 2), clamped to [0, 1]^2: uv (0, 0) is the centre of
        the bottom-left texel, (1, 1) that of the top-right one (`map_coordinates`, order 1)."""
        h, w, _ = self.texels.shape
        col = jnp.clip(uv[:, 0], 0.0, 1.0) * (w - 1)
        row = (1.0 - jnp.clip(uv[:, 1], 0.0, 1.0)) * (h - 1)  # row 0 is the top
        sample = lambda channel: map_coordinates(channel, [row, col], order=1, mode="nearest")
        return jax.vmap(sample, in_axes=-1, out_axes=-1)(self.texels)

    def value(self, uv: Array, rgb: bool) -> Array:
        """The field's value at uv: (n, 3) for an RGB field, (n,) (the luminance) for a scalar."""
        v = self.lookup(uv)
        if rgb:
            return jnp.broadcast_to(v, (v.shape[0], 3))
        if v.shape[-1] == 1:
            return v[:, 0]
        return v[:, 0] * LUMINANCE[0] + v[:, 1] * LUMINANCE[1] + v[:, 2] * LUMINANCE[2]


def textured_fields(objects: tuple) -> tuple[tuple[int, str], ...]:
    """(object index, field) of every material field of a scene that is a `Texture`."""
    return tuple(
        (i, f)
        for i, o in enumerate(objects)
        for f in o.material.__dataclass_fields__
        if isinstance(vars(o.material).get(f), Texture)  # not getattr: 20 fields x objects
    )
