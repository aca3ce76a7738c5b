"""Image files through OpenImageIO; sRGB transfer functions from colour-science.

Float formats (EXR, HDR, float TIFF) keep linear values exactly. 8-bit formats are sRGB-encoded
by default, or written `raw` as the course's reference binary does: clamp to [0, 1], then
byte = floor(255 c), no transfer function.
"""

import os
import tempfile
import warnings
from pathlib import Path
from typing import Literal

import numpy as np
import OpenImageIO as oiio

with warnings.catch_warnings():  # colour-science warns at import when matplotlib is absent
    warnings.filterwarnings("ignore", message=".*Matplotlib.*")
    import colour

FLOAT_FORMATS = {".exr", ".hdr", ".pfm"}
Encoding = Literal["srgb", "raw"]


def _encode(image: np.ndarray, encoding: Encoding) -> np.ndarray:
    """Linear floats to 8-bit values."""
    clipped = np.clip(image, 0.0, 1.0)
    if encoding == "raw":
        return np.floor(255.0 * clipped).astype(np.uint8)
    if encoding == "srgb":
        encoded = colour.cctf_encoding(clipped, function="sRGB")
        return np.round(255.0 * np.asarray(encoded)).astype(np.uint8)
    raise ValueError(f"encoding must be 'srgb' or 'raw', got {encoding!r}")


def write_image(path: str | os.PathLike, image, *, encoding: Encoding = "srgb") -> Path:
    """Write an (H, W, C) linear image atomically: a temporary file in the same folder, then a
    rename, so a failed write never leaves a truncated file where a good one was."""
    path = Path(path)
    data = np.asarray(image, dtype=np.float32)
    if data.ndim == 2:
        data = data[..., None]
    if data.ndim != 3 or data.shape[2] not in (1, 3, 4):
        raise ValueError(f"write_image: expected an (H, W, 1|3|4) image, got shape {data.shape}")
    if not np.all(np.isfinite(data)):
        raise ValueError(f"write_image: the image for {path} contains NaN or inf")
    suffix = path.suffix.lower()
    if suffix in FLOAT_FORMATS:
        pixels, fmt = data, oiio.FLOAT
    else:
        pixels, fmt = _encode(data, encoding), oiio.UINT8
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise ValueError(f"write_image: no OpenImageIO writer for {path}: {oiio.geterror()}")
    height, width, channels = pixels.shape
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent if str(path.parent) else "."
    )
    os.close(fd)
    try:
        if not out.open(tmp, oiio.ImageSpec(width, height, channels, fmt)):
            raise OSError(f"write_image: cannot open {path}: {out.geterror()}")
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise OSError(f"write_image: writing {path} failed: {out.geterror()}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def read_image(path: str | os.PathLike, *, encoding: Encoding = "srgb") -> np.ndarray:
    """Read an image as float32 (H, W, C); 8-bit files are decoded to linear values."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(f"read_image: cannot open {path}: {oiio.geterror()}")
    try:
        spec = inp.spec()
        is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
        pixels = inp.read_image(format=oiio.FLOAT if is_float else oiio.UINT8)
    finally:
        inp.close()
    if pixels is None:
        raise OSError(f"read_image: reading {path} failed: {oiio.geterror()}")
    pixels = np.asarray(pixels)
    if is_float:
        return pixels.astype(np.float32)
    values = pixels.astype(np.float32) / 255.0
    if encoding == "raw":
        return values
    if encoding != "srgb":
        raise ValueError(f"encoding must be 'srgb' or 'raw', got {encoding!r}")
    return np.asarray(colour.cctf_decoding(values, function="sRGB"), dtype=np.float32)
