"""The sRGB transfer function in JAX, for losses measured in display space.

colour-science is the reference (`colour.cctf_encoding(x, function="sRGB")`, IEC 61966-2-1) and
what image files go through (`_image_files`); it works on NumPy arrays, so the differentiable copy
used inside a traced loss is written here and tested against it.
"""

import functools
import threading
import warnings

import jax.numpy as jnp

_importing = threading.Lock()


def colour_science():
    """The `colour` package, imported on first use (its import takes about half a second,
    which a render that writes no sRGB file need not pay); from any thread."""
    with _importing:
        return _imported()


@functools.cache
def _imported():
    # colour warns at import that Matplotlib is absent (only its plotting needs it): that one
    # warning is ignored, process-wide (`warnings.catch_warnings` is not thread-safe)
    warnings.filterwarnings("ignore", message=".*Matplotlib.* related API features are not")
    import colour

    return colour


# IEC 61966-2-1: V = 12.92 L for L <= 0.0031308, else 1.055 L^(1/2.4) - 0.055.
_KNEE = 0.0031308


def srgb_encode(linear):
    """sRGB-encoded values of linear ones (any shape), unclipped, with finite gradients."""
    above = linear > _KNEE
    safe = jnp.where(above, linear, 1.0)  # double where: no NaN gradient from x^(1/2.4) at 0
    return jnp.where(above, 1.055 * safe ** (1 / 2.4) - 0.055, 12.92 * linear)
