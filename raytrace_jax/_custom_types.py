"""Shape aliases used across the package (jaxtyping; 1-D shapes start with a space)."""

from jaxtyping import Array, ArrayLike, Bool, Float, Int

Scalar = Float[Array, ""]
Vec3 = Float[Array, "3"]
Vecs3 = Float[Array, "*batch 3"]
Matrix4 = Float[Array, "4 4"]
RGB = Float[Array, "3"]
Image = Float[Array, "height width 3"]

__all__ = [
    "Array",
    "ArrayLike",
    "Bool",
    "Float",
    "Int",
    "Scalar",
    "Vec3",
    "Vecs3",
    "Matrix4",
    "RGB",
    "Image",
]
