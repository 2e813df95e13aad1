"""Image files: float32 RGB OpenEXR (ZIP) and 8-bit sRGB PNG previews, written atomically.

Atomic = written to a temporary file in the destination folder, then ``os.replace``d over the final
name, so a crash never leaves a half-written image under the final name.
"""
from __future__ import annotations

import os
import socket
import tempfile
from pathlib import Path

import numpy as np

from restirjax.metrics.color import display, srgb_encode


class ImageReadError(OSError):
    """An image file exists but cannot be decoded (corrupt, wrong format, missing channels)."""


def _as_rgb_float32(img, path):
    a = np.asarray(img, dtype=np.float32)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"image for {os.fspath(path)!r} must have shape (H, W, 3), got {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"image for {os.fspath(path)!r} is empty: shape {a.shape}")
    return a


def atomic_write(path, writer, suffix: str = "") -> Path:
    """Call ``writer(tmp_path)`` then move tmp_path onto ``path``; the temp file is removed on error.  The
    temporary name is unique to this host and process (``O_EXCL``): writers on several hosts sharing a
    results folder never collide."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{socket.gethostname()}.{os.getpid()}.", suffix=f".tmp{suffix}",
                               dir=path.parent)
    os.close(fd)
    try:
        writer(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def write_exr(path, img) -> Path:
    """Write an (H, W, 3) image as a float32 RGB scanline EXR with ZIP compression (atomic).

    Creates missing parent folders. Values are stored bit-exactly (float32, lossless ZIP).
    """
    import OpenEXR

    a = _as_rgb_float32(img, path)
    channels = {c: np.ascontiguousarray(a[..., i]) for i, c in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def writer(tmp):
        OpenEXR.File(header, channels).write(tmp)

    return atomic_write(path, writer, ".exr")


def read_exr(path) -> np.ndarray:
    """Read an EXR's RGB as an (H, W, 3) float32 array.

    Accepts files whose first part has separate R, G, B channels (any pixel type, converted to float32)
    or an interleaved "RGB"/"RGBA" channel array (alpha dropped). Raises ``FileNotFoundError`` for a
    missing file and :class:`ImageReadError` (naming the file) for a corrupt one or one without RGB.
    """
    import OpenEXR

    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FileNotFoundError(f"EXR file not found: {p!r}")
    try:
        f = OpenEXR.File(p)
        chans = f.channels()
    except Exception as e:  # the binding raises RuntimeError for unreadable / non-EXR files
        raise ImageReadError(f"cannot read EXR file {p!r} (corrupt or not an OpenEXR file): {e}") from e
    try:
        if "RGB" in chans or "RGBA" in chans:
            px = np.asarray(chans["RGB" if "RGB" in chans else "RGBA"].pixels)
            out = px[..., :3]
        elif all(c in chans for c in "RGB"):
            out = np.stack([np.asarray(chans[c].pixels) for c in "RGB"], axis=-1)
        else:
            raise ImageReadError(
                f"EXR file {p!r} has no R, G, B channels (found: {sorted(chans)})"
            )
    finally:
        del f
    out = np.ascontiguousarray(out, dtype=np.float32)
    if out.ndim != 3 or out.shape[-1] != 3:
        raise ImageReadError(f"EXR file {p!r}: unexpected pixel array shape {out.shape}")
    return out


def write_png(path, img, exposure=1.0) -> Path:
    """Write an 8-bit sRGB PNG preview of a linear HDR (H, W, 3) image (atomic).

    Display transform d(v) = clip(exposure·v, 0, 1), sRGB-encoded, rounded to 8 bits. Non-finite
    values are written as black (previews only; count them with ``metrics.nonfinite_count``).
    """
    from PIL import Image

    a = _as_rgb_float32(img, path)
    d = np.nan_to_num(display(a, float(exposure)), nan=0.0, posinf=1.0, neginf=0.0)
    u8 = np.clip(np.rint(srgb_encode(d) * 255.0), 0, 255).astype(np.uint8)

    def writer(tmp):
        Image.fromarray(u8).save(tmp, format="PNG")

    return atomic_write(path, writer, ".png")
