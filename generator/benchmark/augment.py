"""Training-time augmentation of the benchmark's frames (numpy + OpenCV, torch-free).

The rendered raw depth loses less off the glass than a real D435 does: 1.5-3 % of opaque pixels
without depth in the renders against 7 % (2-27 %) on real captures of glass, where the holes sit on
dark and shiny surfaces, at grazing angles and along depth edges, and cover whole white walls. A
network that only ever saw holes on glass learns "hole = glass". ``sensor_dropout`` adds those holes
to a training crop, off the glass only (the glass' own returns are the sensor model's), at a rate
drawn so the augmented frames' hole share matches the real frames' (``docs/benchmark.md``).
``camera_look`` makes the colour look like a compressed webcam stream: white balance, gain, blur, JPEG.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Dropout:
    """How often, and how much, depth is lost off the glass (fitted to the real D435 frames)."""

    blob_share: tuple[float, float] = (0.003, 0.2)  # log-uniform share of the crop lost in blobs
    blob_scale_px: tuple[int, int] = (3, 24)  # blob size
    dark_probability: float = 0.5  # frames in which dark surfaces return nothing
    dark_luma: tuple[float, float] = (0.04, 0.15)  # below this luminance (0-1)
    grazing_deg: tuple[float, float] = (68.0, 85.0)  # surfaces steeper than this to the ray return nothing


DROPOUT = Dropout()


def _blobs(shape: tuple[int, int], share: float, scale: int, rng: np.random.Generator) -> np.ndarray:
    h, w = shape
    coarse = rng.random((max(2, h // scale), max(2, w // scale))).astype(np.float32)
    field = cv2.GaussianBlur(cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC), (0, 0), scale / 2)
    return field > np.quantile(field, 1.0 - share)


def _grazing(gt: np.ndarray, fx: float, fy: float, limit_deg: float) -> np.ndarray:
    """Pixels whose surface meets the viewing ray at more than ``limit_deg`` (and depth edges)."""
    z = np.where(gt > 0, gt, np.nan).astype(np.float32)
    dzdx = np.gradient(z, axis=1) * fx / np.where(gt > 0, gt, 1.0)
    dzdy = np.gradient(z, axis=0) * fy / np.where(gt > 0, gt, 1.0)
    slope = np.sqrt(dzdx**2 + dzdy**2)
    with np.errstate(invalid="ignore"):
        return np.nan_to_num(slope, nan=0.0) > np.tan(np.radians(limit_deg))


def sensor_dropout(
    raw: np.ndarray,
    rgb: np.ndarray,
    gt: np.ndarray,
    mask_tr: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    dropout: Dropout = DROPOUT,
) -> np.ndarray:
    """``raw`` (metres, 0 = hole) with holes added off the glass: blobs, dark surfaces, grazing angles."""
    lo, hi = np.log(dropout.blob_share[0]), np.log(dropout.blob_share[1])
    share = float(np.exp(rng.uniform(lo, hi)))
    scale = int(rng.integers(dropout.blob_scale_px[0], dropout.blob_scale_px[1] + 1))
    holes = _blobs(raw.shape, share, scale, rng)
    luma = rgb.astype(np.float32).mean(-1) / 255.0
    if rng.random() < dropout.dark_probability:
        holes |= luma < rng.uniform(*dropout.dark_luma)
    holes |= _grazing(gt, float(K[0, 0]), float(K[1, 1]), rng.uniform(*dropout.grazing_deg))
    return np.where(holes & ~mask_tr, 0.0, raw).astype(np.float32)


def camera_look(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """uint8 RGB with a random white balance and gain, sometimes a slight blur and JPEG compression."""
    gain = rng.uniform(0.75, 1.25) * rng.uniform(0.9, 1.1, 3)
    out = np.clip(rgb.astype(np.float32) * gain + rng.uniform(-20, 20), 0, 255).astype(np.uint8)
    if rng.random() < 0.3:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.4, 1.0))
    if rng.random() < 0.5:
        ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(60, 96))])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]
    return np.ascontiguousarray(out)
