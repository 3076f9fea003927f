"""Decoding Opacify's tar members, and a handler for the stock ``webdataset`` decoders.

Stock webdataset image specs (``"rgb8"``, ``"l8"``, ``"pil"``, ...) decode every ``.png`` through
PIL to 8 bits, which clips ``depth_raw.png`` (uint16 millimetres) and ``mask_obj.png`` (uint16 ids)
to 255, and they leave every ``.exr`` member as raw bytes. :func:`opacify_handler` goes first and
takes exactly those members; everything else (the 8-bit RGB images, ``meta.json``) it leaves to the
handlers after it::

    import webdataset as wds
    from generator.train.decoders import opacify_handler

    ds = wds.WebDataset(urls, shardshuffle=False).decode(opacify_handler, "rgb8")

The tables here (member and EXR channel layout of each modality) are the ones
``generator.train.loader`` decodes with.
"""

from __future__ import annotations

import numpy as np

from generator.image_codecs import decode_png, read_exr_bytes

# modality -> (tar member, EXR channel order or None for non-EXR)
MODALITIES: dict[str, tuple[str, tuple[str, ...] | None]] = {
    "transparent": ("transparent.png", None),
    "opaque": ("opaque.png", None),
    "mask_obj": ("mask_obj.png", None),
    "mask_tr": ("mask_tr.png", None),
    "mask_content": ("mask_content.png", None),
    "depth_content": ("depth_content.exr", ("Z",)),
    "depth_empty": ("depth_empty.exr", ("Z",)),
    "depth": ("depth.exr", ("Z",)),
    "normal": ("normal.exr", ("X", "Y", "Z")),
    "transparent_linear": ("transparent.exr", ("RGB",)),
    "opaque_linear": ("opaque.exr", ("RGB",)),
    "stokes": ("stokes.exr", ("S0", "S1", "S2", "S3")),
    "polarizers": ("polarizers.exr", ("I0", "I45", "I90", "I135")),
    "dolp": ("dolp.exr", ("DoLP",)),
    "aolp": ("aolp.exr", ("AoLP",)),
    "pol_raw": ("pol_raw.exr", ("raw",)),
    "plane_distance": ("plane_distance.exr", ("D",)),
    "depth_raw": ("depth_raw.png", None),
    "meta": ("meta.json", None),
}
EXR_CHANNELS = {member: channels for member, channels in MODALITIES.values() if channels is not None}
# label PNGs: one channel, values are ids / flags / millimetres, never colours
LABEL_PNGS = frozenset({"mask_obj.png", "mask_tr.png", "depth_raw.png"})
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_BIT_DEPTH_OFFSET = 24  # signature (8) + IHDR length, type, width, height (16)


def decode_exr(data: bytes, channels: tuple[str, ...] | None = None) -> np.ndarray | dict:
    """EXR bytes -> float32 array with ``channels`` stacked on the last axis (a lone channel stays
    (H, W)); colour channels ``NAME.R/.G/.B`` give an extra trailing axis of 3. Without
    ``channels``: the dict of all channels."""
    ch = read_exr_bytes(data)
    if channels is None:
        return ch
    planes = []
    for name in channels:
        if name in ch:
            planes.append(ch[name])
        elif all(f"{name}.{c}" in ch for c in "RGB"):
            planes.append(np.stack([ch[f"{name}.{c}"] for c in "RGB"], axis=-1))
        else:
            raise KeyError(f"EXR has no channel {name!r} (has {sorted(ch)})")
    out = planes[0] if len(planes) == 1 else np.stack(planes, axis=2)
    return np.ascontiguousarray(out, dtype=np.float32)


def is_16bit_png(data: bytes) -> bool:
    """Whether PNG bytes declare 16 bits per sample (IHDR bit depth)."""
    return data[:8] == PNG_SIGNATURE and len(data) > PNG_BIT_DEPTH_OFFSET and data[PNG_BIT_DEPTH_OFFSET] == 16


def opacify_handler(key: str, data: bytes):
    """A webdataset decoder handler, ``(key, data) -> value | None``: ``.exr`` members -> float32
    arrays in the loader's channel layout (an EXR of no known layout -> dict of channels), label
    PNGs and any 16-bit PNG -> uint8 / uint16 arrays as stored; None for everything else, which the
    stock handlers after it decode. ``key`` is webdataset's ``".<member>"``."""
    member = key.lstrip(".")
    extension = member.rsplit(".", 1)[-1].lower()
    if extension == "exr":
        return decode_exr(data, EXR_CHANNELS.get(member))
    if extension == "png" and (member in LABEL_PNGS or is_16bit_png(data)):
        return decode_png(data)
    return None
