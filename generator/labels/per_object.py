"""Per-object passes and their composition, pure numpy
(Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations", §2.3 Post Processing, Eq. 1-3).

Given N pixel-aligned depth maps I_n, each of one object rendered alone (0 = the object is not
hit there), the scene depth, validity mask and segmentation are

    D = min_n I_n   (over the I_n > 0)      Eq. (1)
    M = D > 0                               Eq. (2)
    S = id of argmin_n I_n, 0 where not M   Eq. (3)

`compose(..., keep=...)` re-composes any subset of the objects, and I_n > 0 is object n's
amodal (unoccluded) mask. Stored per sample (outputs: per_object):

    per_object_depth.exr  float32 z-depth in metres, one channel per object, named by its id
                          ("1", "2", ...; meta.json `per_object.channels`), 0 = not hit
    per_object_mask.exr   float32 0/1, the same channels: 1 where the object alone is hit (I_n > 0)
"""

from __future__ import annotations

import numpy as np

from generator.image_codecs import exr_bytes, read_exr_bytes


def compose(depths: np.ndarray, ids, keep=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,H,W) per-object depths, their N object ids -> D (float32), M (bool), S (uint16 ids)."""
    depths = np.asarray(depths, np.float32)
    ids = np.asarray(ids, np.int64)
    if keep is not None:
        sel = np.isin(ids, np.asarray(list(keep)))
        depths, ids = depths[sel], ids[sel]
    if len(ids) == 0:
        raise ValueError("compose needs at least one object")
    masked = np.where(depths > 0, depths, np.inf)
    n = np.argmin(masked, axis=0)
    d = np.take_along_axis(masked, n[None], axis=0)[0]
    valid = np.isfinite(d)
    D = np.where(valid, d, 0.0).astype(np.float32)
    M = D > 0
    S = np.where(M, ids[n], 0).astype(np.uint16)
    return D, M, S


def amodal_masks(depths: np.ndarray) -> np.ndarray:
    """(N,H,W) bool: each object's full (unoccluded) extent."""
    return np.asarray(depths) > 0


def channel_name(object_id: int) -> str:
    return str(int(object_id))


def per_object_members(ids, depths: np.ndarray) -> dict[str, bytes]:
    depths = np.asarray(depths, np.float32)
    return {
        "per_object_depth.exr": exr_bytes({channel_name(i): depths[k] for k, i in enumerate(ids)}),
        "per_object_mask.exr": exr_bytes(
            {channel_name(i): (depths[k] > 0).astype(np.float32) for k, i in enumerate(ids)}
        ),
    }


def read_per_object(sample: dict) -> tuple[list[int], np.ndarray]:
    """A raw webdataset sample -> (ids, (N,H,W) depths) from per_object_depth.exr."""
    channels = read_exr_bytes(sample["per_object_depth.exr"])
    ids = sorted(int(k) for k in channels)
    return ids, np.stack([channels[channel_name(i)] for i in ids])


def per_object_outputs(raw) -> tuple[dict[str, bytes], dict]:
    """The per-object members of a sample (outputs: per_object) and their meta.json `per_object` entry."""
    depths = getattr(raw, "per_object_depth", None)
    if depths is None:
        raise RuntimeError("outputs has per_object but the renderer gave no per-object passes")
    ids = list(raw.per_object_ids)
    meta = {
        "channels": [channel_name(i) for i in ids],
        "ids": ids,
        "pixels": {channel_name(i): int(np.sum(depths[k] > 0)) for k, i in enumerate(ids)},
        "depth": "z-depth (m) of each object rendered alone, first surface (glass included), 0 = not hit",
    }
    return per_object_members(ids, depths), meta
