"""Image codecs: OpenEXR read/write of float32 arrays (the only place that touches the OpenEXR API)
and PNG encode/decode of uint8/uint16 arrays (colour as RGB; OpenCV underneath); the sRGB transfer
curve that turns linear colour into 8-bit."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import OpenEXR


def write_exr(path: str | Path, channels: dict[str, np.ndarray], compression=OpenEXR.ZIP_COMPRESSION) -> None:
    """Write named float channels (each HxW, or one HxWx3 array under "RGB"), atomically: float16
    arrays as HALF channels, everything else as FLOAT (float32)."""
    path = Path(path)
    data = {
        k: np.ascontiguousarray(v, dtype=np.float16 if v.dtype == np.float16 else np.float32)
        for k, v in channels.items()
    }
    header = {"compression": compression, "type": OpenEXR.scanlineimage}
    tmp = path.with_name(path.name + ".tmp.exr")
    with OpenEXR.File(header, data) as f:
        f.write(str(tmp))
    os.replace(tmp, path)


def exr_bytes(channels: dict[str, np.ndarray]) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.exr"
        write_exr(p, channels)
        return p.read_bytes()


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """All channels of all parts, keyed by channel name (e.g. "Depth.V", "RGB", "Image")."""
    out = {}
    with OpenEXR.File(str(path), separate_channels=False) as f:
        for part in f.parts:
            for name, ch in part.channels.items():
                out[name] = np.array(ch.pixels, dtype=np.float32, copy=True)
    return out


def read_image_file(path: str | Path) -> np.ndarray:
    """The pixels of an image file on disk (EXR through OpenEXR, anything else through OpenCV, quietly):
    what a user's HDRI or texture map holds. ValueError, saying why, when it does not decode."""
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    path = Path(path)
    if path.suffix.lower() == ".exr":
        try:
            channels = read_exr(path)
        except Exception as err:  # noqa: BLE001 - OpenEXR raises several types for damaged files
            raise ValueError(f"does not decode as OpenEXR ({type(err).__name__}: {str(err)[:160]})") from None
        if not channels:  # OpenEXR warns and returns no channel when pixel data is corrupt
            raise ValueError("does not decode as OpenEXR (no readable channel)")
        return next(iter(channels.values()))
    previous = cv2.setLogLevel(0)  # OpenCV logs a failed decode to stderr; the caller says it once
    try:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    finally:
        cv2.setLogLevel(previous)
    if image is None:
        raise ValueError(f"does not decode as {path.suffix.lstrip('.').upper() or 'an image'}")
    return image


def read_exr_bytes(data: bytes) -> dict[str, np.ndarray]:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.exr"
        p.write_bytes(data)
        return read_exr(p)


def encode_png(array: np.ndarray) -> bytes:
    """uint8 / uint16 array (colour as RGB) -> PNG bytes."""
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    img = array[..., ::-1] if array.ndim == 3 else array
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def decode_png(data: bytes) -> np.ndarray:
    """PNG bytes -> uint8 / uint16 array as stored (colour as RGB). ValueError when they do not decode."""
    import cv2  # noqa: PLC0415 - cv2 loads only where an image is coded (this module's importers stay light)

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("not a decodable PNG")
    if img.ndim == 3:
        img = img[..., 2::-1] if img.shape[2] in (3, 4) else img
    return np.ascontiguousarray(img)


def to_half(linear: np.ndarray) -> np.ndarray:
    """float16 (what a HALF EXR channel stores), finite: NaN -> 0, beyond ±65504 clamped."""
    return np.clip(np.nan_to_num(linear, nan=0.0), -65504.0, 65504.0).astype(np.float16)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear RGB -> sRGB-encoded float32 in [0, 1]: NaN -> 0, clipped to [0, 1], then the IEC 61966-2-1
    transfer curve (Blender's "Standard" view; generator.imaging.tone's "standard"). Computed in float32,
    the precision of a render, so every caller quantises the same values."""
    x = np.clip(np.nan_to_num(np.asarray(linear, dtype=np.float32), nan=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(np.float32)


def quantize8(display: np.ndarray) -> np.ndarray:
    """Display-referred values in [0, 1] -> uint8: round(x * 255), clipped, NaN -> 0."""
    x = np.clip(np.nan_to_num(np.asarray(display, dtype=np.float32), nan=0.0), 0.0, 1.0)
    return np.round(x * 255.0).astype(np.uint8)


def srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB (IEC 61966-2-1 transfer curve, clipped; Blender's "Standard" view)."""
    return quantize8(srgb_encode(linear))
