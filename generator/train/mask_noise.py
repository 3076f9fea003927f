"""Seeded boundary perturbation of the transparent-region mask M_tr (OpacifyDepth §3.2
"Mask Generation and Augmentation").

Mimics the errors of a real transparent-object segmenter so the editing model learns to cope with
imperfect masks. Applied in this order, each step drawn from the generator it is given:

1. **dilation / erosion** by a random integer radius ``r`` in ``[-morph_px, morph_px]``
   (``r > 0`` dilates, ``r < 0`` erodes; elliptical structuring element of ``2|r| + 1`` px);
2. **elastic jitter** of the contour: a smooth random displacement field (white noise blurred with
   a Gaussian of ``elastic_sigma_px``, rescaled so its largest displacement is ``elastic_px``) warps
   the mask (nearest-neighbour lookup), so no pixel moves further than ``elastic_px``;
3. **holes**: up to ``holes`` discs of radius in ``[1, blob_px]`` cleared at random pixels of the mask;
4. **islands**: up to ``islands`` discs of radius in ``[1, blob_px]`` set at random pixels of the
   band within ``2 * blob_px`` outside the mask;
5. **containment**: the result is ANDed with ``dilate(M_obj, contain_px)``, so M̃_tr never leaves
   a ``contain_px``-pixel dilation of the object extent.

Every amplitude is multiplied by ``strength``; ``strength: 0`` (or all amplitudes 0) is the identity.
Amplitudes are in pixels of the full image the mask comes from. No bpy.
"""

from __future__ import annotations

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.ndimage import gaussian_filter


class MaskAugmentation(BaseModel):
    """Strengths of the M_tr perturbation (a recipe can embed this model as a field)."""

    model_config = ConfigDict(extra="forbid")

    strength: float = Field(1.0, ge=0, description="multiplies every amplitude below; 0 = identity")
    probability: float = Field(1.0, ge=0, le=1, description="chance that a mask is perturbed at all")
    morph_px: float = Field(2.0, ge=0, description="max radius of the random dilation (+) / erosion (-), pixels")
    elastic_px: float = Field(2.0, ge=0, description="max displacement of the elastic contour jitter, pixels")
    elastic_sigma_px: float = Field(
        6.0, gt=0, description="smoothness (Gaussian sigma) of the displacement field, pixels"
    )
    holes: int = Field(2, ge=0, description="max number of holes cut into the mask")
    islands: int = Field(2, ge=0, description="max number of spurious islands next to the mask")
    blob_px: float = Field(2.0, ge=0, description="max radius of a hole / island, pixels")
    contain_px: int = Field(3, ge=0, description="M~_tr is kept inside dilate(M_obj, contain_px)")

    def is_identity(self) -> bool:
        s = self.strength
        return (
            self.probability == 0
            or s == 0
            or not any(
                (
                    self.morph_px * s >= 0.5,
                    self.elastic_px * s > 0,
                    (self.holes or self.islands) and self.blob_px * s >= 0.5,
                )
            )
        )


def _disc(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return mask.astype(bool)
    return cv2.dilate(mask.astype(np.uint8), _disc(radius)).astype(bool)


def erode(mask: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return mask.astype(bool)
    return cv2.erode(mask.astype(np.uint8), _disc(radius), borderType=cv2.BORDER_REPLICATE).astype(bool)


def _blobs(
    mask: np.ndarray, where: np.ndarray, count: int, max_radius: float, value: bool, rng: np.random.Generator
) -> np.ndarray:
    ys, xs = np.nonzero(where)
    n = int(rng.integers(0, count + 1)) if count > 0 and ys.size else 0
    if n == 0 or max_radius < 0.5:
        return mask
    out = mask.astype(np.uint8)
    for i in rng.integers(0, ys.size, n):
        radius = int(round(rng.uniform(1, max(1.0, max_radius))))
        cv2.circle(out, (int(xs[i]), int(ys[i])), radius, int(value), thickness=-1)
    return out.astype(bool)


def elastic(mask: np.ndarray, amplitude: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Warp the mask by a smooth field whose largest displacement is ``amplitude`` pixels."""
    if amplitude <= 0:
        return mask.astype(bool)
    h, w = mask.shape
    field = np.stack([gaussian_filter(rng.standard_normal((h, w)), sigma, mode="reflect") for _ in range(2)])
    peak = np.abs(field).max()
    field *= amplitude / peak if peak > 0 else 0.0
    gy, gx = np.mgrid[0:h, 0:w].astype(np.float32)
    warped = cv2.remap(
        mask.astype(np.uint8),
        gx + field[0].astype(np.float32),
        gy + field[1].astype(np.float32),
        interpolation=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return warped.astype(bool)


def augment_mask(
    mask_tr: np.ndarray, mask_obj: np.ndarray, params: MaskAugmentation, rng: np.random.Generator
) -> np.ndarray:
    """M̃_tr: a perturbed copy of ``mask_tr`` (bool), inside ``dilate(mask_obj, contain_px)``."""
    m = np.asarray(mask_tr).astype(bool)
    if params.is_identity() or not m.any() or rng.uniform() >= params.probability:
        return m.copy()
    # work in a window around the object (everything below moves pixels by a bounded amount)
    s = params.strength
    pad = int(np.ceil((params.morph_px + params.elastic_px + 3 * params.blob_px) * s)) + params.contain_px + 2
    ys, xs = np.nonzero(m | np.asarray(mask_obj).astype(bool))
    y0, x0 = max(ys.min() - pad, 0), max(xs.min() - pad, 0)
    y1, x1 = min(ys.max() + pad + 1, m.shape[0]), min(xs.max() + pad + 1, m.shape[1])
    full = np.zeros_like(m)
    full[y0:y1, x0:x1] = _augment(m[y0:y1, x0:x1], np.asarray(mask_obj)[y0:y1, x0:x1], params, rng)
    return full


def _augment(m, mask_obj, params, rng):
    s = params.strength
    morph = int(round(params.morph_px * s))
    r = int(rng.integers(-morph, morph + 1)) if morph > 0 else 0
    out = dilate(m, r) if r > 0 else erode(m, -r)
    out = elastic(out, params.elastic_px * s, params.elastic_sigma_px, rng)
    blob = params.blob_px * s
    out = _blobs(out, out, params.holes, blob, False, rng)
    band = dilate(out, max(1, int(round(2 * blob)))) & ~out
    out = _blobs(out, band, params.islands, blob, True, rng)
    return out & dilate(mask_obj, params.contain_px)
