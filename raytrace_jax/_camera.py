"""The SBT pinhole camera and its primary rays."""

import math
from typing import Literal

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, ArrayLike, Float, Int, Scalar, Vec3
from ._math import cross, safe_normalize
from ._validate import check_bound, check_finite, concrete, float_array, is_count

_vec3 = lambda x: float_array(x, (3,))


class Camera(eqx.Module):
    """A pinhole camera.

    **Arguments:**

    - `position`: the eye, (3,).
    - `viewdir` or `look_at`: the view direction, or a point to look at (give one; default -z).
    - `updir`: the up vector, (3,).
    - `fov`: vertical field of view in degrees; `None` is the SBT default, an image plane of height 1
      at distance 1 (2 atan(1/2), about 53.13 degrees).
    - `aspect`: width / height of the image plane; `None` means `width / height`.
    - `width`, `height`: image size in pixels.
    - `sampling`: `"center"` samples the centres of an s x s grid of strata (spp = s^2);
      `"corner"` samples the corner x = i / W, y = j / H as the course's reference binary does;
      `"rotated"` one sample per stratum in the multi-jittered canonical arrangement, so that no two
      samples share a column or a row: an edge near the image's axes is resolved to 1/spp of a
      pixel rather than 1/s (for references of the pixel integral).
    - `basis`: `"orthonormal"` builds a right-handed orthonormal frame from viewdir and updir;
      `"as_written"` uses the vectors as written (z = -viewdir, y = updir, x = updir x z; no
      normalisation), as the UT 2026 reference binary does.
    """

    position: Vec3
    viewdir: Vec3 | None
    look_at: Vec3 | None
    updir: Vec3
    fov: Scalar | None
    aspect: Scalar | None
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    sampling: Literal["center", "corner", "rotated"] = eqx.field(static=True)
    basis: Literal["orthonormal", "as_written"] = eqx.field(static=True)

    def __init__(
        self,
        position: ArrayLike = (0.0, 0.0, 0.0),
        viewdir: ArrayLike | None = None,
        look_at: ArrayLike | None = None,
        updir: ArrayLike = (0.0, 1.0, 0.0),
        fov: ArrayLike | None = None,
        aspect: ArrayLike | None = None,
        *,
        width: int,
        height: int,
        sampling: str = "center",
        basis: str = "orthonormal",
    ):
        if viewdir is not None and look_at is not None:
            raise ValueError("Camera: give viewdir or look_at, not both")
        self.position = _vec3(position)
        self.viewdir = (
            _vec3((0.0, 0.0, -1.0) if viewdir is None and look_at is None else viewdir)
            if look_at is None
            else None
        )
        self.look_at = None if look_at is None else _vec3(look_at)
        self.updir = _vec3(updir)
        self.fov = None if fov is None else float_array(fov)
        self.aspect = None if aspect is None else float_array(aspect)
        for name, value in (("width", width), ("height", height)):
            if not is_count(value):
                raise ValueError(f"Camera.{name} must be a positive integer, got {value!r}")
        self.width, self.height = int(width), int(height)
        if sampling not in ("center", "corner", "rotated"):
            raise ValueError(
                f"Camera.sampling must be 'center', 'corner' or 'rotated', got {sampling!r}"
            )
        if basis not in ("orthonormal", "as_written"):
            raise ValueError(f"Camera.basis must be 'orthonormal' or 'as_written', got {basis!r}")
        self.sampling, self.basis = sampling, basis
        self._check()

    def _check(self):
        for name in ("position", "viewdir", "look_at", "updir", "fov", "aspect"):
            if getattr(self, name) is not None:
                check_finite("Camera", name, getattr(self, name))
        forward = concrete(self.forward())
        up = concrete(self.updir)
        if forward is not None and not np.any(forward != 0):
            raise ValueError(
                "Camera: the view direction has zero length (viewdir = 0, or look_at = position)"
            )
        if up is not None and forward is not None and not np.any(np.cross(forward, up) != 0):
            raise ValueError(
                f"Camera.updir {up.tolist()} is zero or parallel to the view direction"
            )
        for name in ("fov", "aspect"):
            if getattr(self, name) is not None:
                check_bound("Camera", name, getattr(self, name))

    def forward(self) -> Vec3:
        """The view direction as given (not normalised)."""
        return self.viewdir if self.look_at is None else self.look_at - self.position

    def frame(self) -> tuple[Vec3, Vec3, Vec3]:
        """`(look, u, v)`: the image-plane centre direction and the full-width/height spans, so the
        ray through normalised image coordinates (x, y) in [0, 1]^2 (y up) is
        look + (x - 1/2) u + (y - 1/2) v."""
        h = 1.0 if self.fov is None else 2.0 * jnp.tan(jnp.deg2rad(self.fov) / 2.0)
        aspect = self.width / self.height if self.aspect is None else self.aspect
        forward = self.forward()
        if self.basis == "as_written":
            look, y = forward, self.updir
            x = cross(self.updir, -forward)
        else:
            look = safe_normalize(forward)
            x = safe_normalize(cross(look, self.updir))
            y = cross(x, look)
        return look, x * h * aspect, y * h

    def sample_offsets(self, spp: int) -> Float[Array, "spp 2"]:
        """The sub-pixel offsets of this camera's `sampling` (`sample_offsets`)."""
        return sample_offsets(spp, self.sampling).astype(self.position.dtype)

    def primary_rays(
        self, spp: int = 1
    ) -> tuple[Float[Array, "n 3"], Float[Array, "n 3"], Int[Array, " n"]]:
        """Rays for every pixel and sub-sample: origins (n, 3), unit directions (n, 3) and the
        pixel index of each ray (row-major, row 0 at the top), n = height * width * spp."""
        W, H = self.width, self.height
        offsets = self.sample_offsets(spp)
        rows, cols = jnp.meshgrid(jnp.arange(H), jnp.arange(W), indexing="ij")
        j = (H - 1 - rows).astype(self.position.dtype)  # j = 0 is the bottom row
        i = cols.astype(self.position.dtype)
        x = (i[..., None] + offsets[:, 0]) / W
        y = (j[..., None] + offsets[:, 1]) / H
        look, u, v = self.frame()
        d = look + (x.reshape(-1, 1) - 0.5) * u + (y.reshape(-1, 1) - 0.5) * v
        n = d.shape[0]
        origins = jnp.broadcast_to(self.position, (n, 3))
        pixel = jnp.repeat(jnp.arange(H * W), spp)
        return origins, safe_normalize(d), pixel


def sample_offsets(spp: int, sampling: str = "center") -> np.ndarray:
    """Deterministic stratified sub-pixel offsets (spp, 2) in [0, 1)^2, one in each of s x s
    strata (s^2 = spp), row by row, placed as `Camera.sampling` says."""
    if not is_count(spp, square=True):
        raise ValueError(f"spp must be a positive perfect square (1, 4, 9, ...), got {spp}")
    s = math.isqrt(spp)
    i, j = np.meshgrid(np.arange(s), np.arange(s), indexing="xy")  # column, row
    if sampling == "rotated":  # Chiu, Shirley & Wang 1994: x = (i + (j + 1/2) / s) / s
        sx, sy = (i * s + j + 0.5) / spp, (j * s + i + 0.5) / spp
    else:
        shift = 0.5 if sampling == "center" else 0.0
        sx, sy = (i + shift) / s, (j + shift) / s
    return np.stack([sx.ravel(), sy.ravel()], axis=-1)
