"""The sRGB transfer function in JAX, for losses measured in display space.

colour-science is the reference (`colour.cctf_encoding(x, function="sRGB")`, IEC 61966-2-1) and
what image files go through (`_image_files`); it works on NumPy arrays, so the differentiable copy
used inside a traced loss is written here and tested against it.
"""

import functools
import warnings

import jax.numpy as jnp


@functools.cache
def colour_science():
    """The `colour` package, imported on first use (its import takes about a third of a
    second, which a render that writes no sRGB file need not pay)."""
    with warnings.catch_warnings():  # it warns at import when matplotlib is absent
        warnings.filterwarnings("ignore", message=".*Matplotlib.*")
        import colour
    return colour


# IEC 61966-2-1: V = 12.92 L for L <= 0.0031308, else 1.055 L^(1/2.4) - 0.055.
_KNEE = 0.0031308


def srgb_encode(linear):
    """sRGB-encoded values of linear ones (any shape), unclipped, with finite gradients."""
    above = linear > _KNEE
    safe = jnp.where(above, linear, 1.0)  # double where: no NaN gradient from x^(1/2.4) at 0
    return jnp.where(above, 1.055 * safe ** (1 / 2.4) - 0.055, 12.92 * linear)
