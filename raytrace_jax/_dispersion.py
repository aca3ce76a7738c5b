"""Dispersion: an index of refraction that depends on the wavelength, rendered as a spectral
mixture of RGB renders.

`Material(index=Cauchy(a, b))` gives n(lambda) = a + b / lambda^2 (lambda in micrometres; Cauchy's
equation, e.g. BK7 glass a = 1.5046, b = 0.00420). A scene with such a material is rendered once
per wavelength sample lambda_k (the centres of `wavelengths` equal bins of 380-780 nm), each
render with every Cauchy index evaluated at lambda_k, and the images are summed with RGB weights
w_k: the CIE 1931 colour matching functions integrated over the bin (colour-science), converted
to linear sRGB, negative components clipped (monochromatic light is outside the sRGB gamut) and
each channel normalised so that sum_k w_k = (1, 1, 1). A scene without dispersion renders as
before, and where the index does not matter (nothing refracts differently per wavelength) the
mixture is the plain image: the weights sum to 1. Differentiable in a and b.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._colour import colour_science
from ._custom_types import Scalar
from ._validate import check_finite, concrete, float_array

VISIBLE = (380.0, 780.0)  # nm
WAVELENGTHS = 8  # the default number of wavelength samples


class Cauchy(eqx.Module):
    """An index of refraction n(lambda) = a + b / lambda^2, lambda in micrometres."""

    a: Scalar = eqx.field(converter=float_array)
    b: Scalar = eqx.field(converter=float_array, default=0.0)

    def __check_init__(self):
        check_finite("Cauchy", "a", self.a)
        check_finite("Cauchy", "b", self.b)
        a, b = concrete(self.a), concrete(self.b)
        if a is not None and b is not None:
            for nm in VISIBLE:
                n = float(a + b / (nm / 1000) ** 2)
                if not n > 0:
                    raise ValueError(f"Cauchy index must be > 0 over {VISIBLE} nm, got {n} at {nm}")

    def __call__(self, nanometres) -> Scalar:
        return self.a + self.b / (jnp.asarray(nanometres, self.a.dtype) / 1000.0) ** 2


def is_dispersive(scene) -> bool:
    """Whether some object's index is a `Cauchy`."""
    return any(isinstance(o.material.index, Cauchy) for o in scene.objects)


@functools.cache
def spectrum(samples: int) -> tuple[np.ndarray, np.ndarray]:
    """The wavelengths (samples,) in nm and their RGB weights (samples, 3), each channel summing
    to 1 (see the module docstring)."""
    colour = colour_science()
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]  # 1-nm steps
    nm = cmfs.wavelengths
    inside = (nm >= VISIBLE[0]) & (nm < VISIBLE[1])
    width = (VISIBLE[1] - VISIBLE[0]) / samples
    bins = ((nm[inside] - VISIBLE[0]) // width).astype(int)
    per_bin = np.stack([cmfs.values[inside][bins == k].sum(axis=0) for k in range(samples)])
    edges = np.linspace(*VISIBLE, samples + 1)
    rgb = np.clip(colour.XYZ_to_RGB(per_bin, "sRGB"), 0.0, None)
    return 0.5 * (edges[1:] + edges[:-1]), rgb / rgb.sum(axis=0)


def at_wavelength(scene, nanometres):
    """The scene with every `Cauchy` index replaced by its value at `nanometres`."""
    where = [i for i, o in enumerate(scene.objects) if isinstance(o.material.index, Cauchy)]
    values = [scene.objects[i].material.index(nanometres) for i in where]
    return eqx.tree_at(
        lambda s: [s.objects[i].material.index for i in where],
        scene,
        values,
        is_leaf=lambda x: isinstance(x, Cauchy),
    )


def spectral(render_one, scene, samples: int):
    """sum_k w_k render_one(scene at lambda_k), and the most demanding of the K renders' search
    records (for the ray buffer's sizing): `render_one(scene) -> (image, record)`."""
    nm, weights = spectrum(samples)

    def one(lam):
        return render_one(at_wavelength(scene, lam))

    with jax.named_scope("dispersion"):
        images, records = jax.lax.map(one, jnp.asarray(nm, jnp.result_type(float)))
    image = jnp.einsum("k...c,kc->...c", images, jnp.asarray(weights, images.dtype))
    record = eqx.tree_at(
        lambda r: (r.dropped, r.needed),
        records,
        (jnp.max(records.dropped), jnp.max(records.needed)),
    )
    return image, record
