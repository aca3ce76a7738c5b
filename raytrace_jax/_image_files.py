"""Image files through OpenImageIO; sRGB transfer functions from colour-science. Both are
imported by the functions that need them: their imports are no part of `import raytrace_jax`.

Float formats (EXR, HDR, PFM, TIFF) keep linear values exactly. 8-bit formats are sRGB-encoded
by default, or written `raw` as the course's reference binary does: clamp to [0, 1], then
byte = floor(255 c), no transfer function.
"""

import functools
import os
import secrets
import stat
import tempfile
from pathlib import Path
from typing import Literal

import numpy as np

from ._colour import colour_science

FLOAT_FORMATS = {".exr", ".hdr", ".pfm", ".tif", ".tiff"}
Encoding = Literal["srgb", "raw"]


def _encode(image: np.ndarray, encoding: Encoding) -> np.ndarray:
    """Linear floats to 8-bit values."""
    clipped = np.clip(image, 0.0, 1.0)
    if encoding == "raw":
        return np.floor(255.0 * clipped).astype(np.uint8)
    if encoding == "srgb":
        encoded = colour_science().cctf_encoding(clipped, function="sRGB")
        return np.round(255.0 * np.asarray(encoded)).astype(np.uint8)
    raise ValueError(f"encoding must be 'srgb' or 'raw', got {encoding!r}")


def check_output_path(path: str | os.PathLike) -> Path:
    """The file that writing `path` replaces (a symlink's target), after checking, before any work,
    that OpenImageIO has a writer for its suffix and that its folder exists and is writable."""
    import OpenImageIO as oiio

    path = Path(path)
    target = Path(os.path.realpath(path))
    if target.is_dir():
        raise ValueError(f"{path}: is a directory")
    if oiio.ImageOutput.create(str(path)) is None:
        oiio.geterror()  # clear OpenImageIO's pending message
        kind = repr(path.suffix) if path.suffix else "a name without a suffix"
        raise ValueError(f"{path}: no OpenImageIO writer for {kind}")
    folder = target.parent
    if not folder.is_dir():
        raise ValueError(f"{path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{path}: the folder {folder} is not writable")
    try:  # what the write will do: a new file beside the target (access() trusts root)
        _new_file(target).unlink()
    except OSError as e:
        raise ValueError(
            f"{path}: cannot write in the folder {folder} ({e.strerror or e})"
        ) from None
    return target


def _new_file(target: Path) -> Path:
    """A new, empty file beside `target` with the same suffix, created with mode 0666 less the
    umask (as `open` would), or with `target`'s mode if it exists."""
    for _ in range(100):
        tmp = target.with_name(f".{target.stem}.{secrets.token_hex(4)}{target.suffix}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        if target.exists():
            os.chmod(tmp, stat.S_IMODE(target.stat().st_mode))
        return tmp
    raise OSError(f"write_image: cannot create a temporary file beside {target}")


def write_image(path: str | os.PathLike, image, *, encoding: Encoding = "srgb") -> Path:
    """Write an (H, W, C) linear image atomically: a temporary file in the same folder, then a
    rename, so a failed write never leaves a truncated file where a good one was. Float formats
    (EXR, HDR, PFM, TIFF) keep linear float32; others are 8-bit, `encoding` sRGB or raw. A new
    file gets the mode the umask allows, a replaced one keeps its mode; a symlink is written
    through (its target is replaced)."""
    import OpenImageIO as oiio

    path = Path(path)
    data = np.asarray(
        image
    )  # float64 stays float64 until encoded: floor(255 c) of float32(c) can differ
    data = data.astype(np.float64 if data.dtype == np.float64 else np.float32)
    if data.ndim == 2:
        data = data[..., None]
    if data.ndim != 3 or data.shape[2] not in (1, 3, 4):
        raise ValueError(f"write_image: expected an (H, W, 1|3|4) image, got shape {data.shape}")
    if not np.all(np.isfinite(data)):
        raise ValueError(f"write_image: the image for {path} contains NaN or inf")
    try:
        target = check_output_path(path)
    except ValueError as e:
        raise ValueError(f"write_image: {e}") from None
    if path.suffix.lower() in FLOAT_FORMATS:
        pixels, fmt = data.astype(np.float32), oiio.FLOAT
    else:
        pixels, fmt = _encode(data, encoding), oiio.UINT8
    out = oiio.ImageOutput.create(str(path))
    height, width, channels = pixels.shape
    tmp = _new_file(target)
    try:
        if not out.open(str(tmp), oiio.ImageSpec(width, height, channels, fmt)):
            raise OSError(f"write_image: cannot open {path}: {out.geterror()}")
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise OSError(f"write_image: writing {path} failed: {out.geterror()}")
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


@functools.cache
def _pfm_reader_flips() -> bool:
    """Whether this OpenImageIO's PFM reader returns rows bottom-up. PFM stores the bottom row
    first; the writer follows that, but some readers do not turn the rows back: probed once."""
    import OpenImageIO as oiio

    probe = np.array([[[0.0]], [[1.0]]], np.float32)  # 2 rows, 1 column, 1 channel
    with tempfile.TemporaryDirectory() as folder:
        name = os.path.join(folder, "probe.pfm")
        out = oiio.ImageOutput.create(name)
        out.open(name, oiio.ImageSpec(1, 2, 1, oiio.FLOAT))
        out.write_image(probe)
        out.close()
        inp = oiio.ImageInput.open(name)
        back = np.asarray(inp.read_image(format=oiio.FLOAT)).reshape(2)
        inp.close()
    return bool(back[0] == 1.0)


def read_image(path: str | os.PathLike, *, encoding: Encoding = "srgb") -> np.ndarray:
    """Read an image as float32 (H, W, C); 8-bit files are decoded to linear values."""
    import OpenImageIO as oiio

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
    if Path(path).suffix.lower() == ".pfm" and _pfm_reader_flips():
        pixels = pixels[::-1]
    if is_float:
        return np.ascontiguousarray(pixels, dtype=np.float32)
    values = pixels.astype(np.float32) / 255.0
    if encoding == "raw":
        return values
    if encoding != "srgb":
        raise ValueError(f"encoding must be 'srgb' or 'raw', got {encoding!r}")
    return np.asarray(colour_science().cctf_decoding(values, function="sRGB"), dtype=np.float32)
