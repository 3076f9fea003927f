"""Training triplets for the image-editing model (OpacifyDepth §3.2 "Sample Assembly",
§3.3 "Inference pipeline").

For every transparent object of a sample (``meta.json`` objects with ``transparent: true`` and
visible pixels):

    M_obj = mask_obj == id                 object extent (transparent and opaque parts)
    M_tr  = mask_tr & M_obj                where the material translation happens
    Ĩ_tr  = I_tr ⊙ M_tr                    masked input
    B     = BBox(M_obj)                    tight box, then a square window W around it
    (Ī_tr, M̄_tr, Ī_op) = T_B(Ĩ_tr), T_B(M_tr), T_B(I_op)

**Crop convention** (``crop_window``): B = ``[x0, x1) x [y0, y1)``, the tight pixel box of M_obj
(exclusive ends). The window is a square of side ``S = L + 2 * round(margin * L)`` pixels with
``L = max(x1 - x0, y1 - y0)``, centred on B's centre (``left = floor((x0 + x1 - S) / 2)``, same
for the top). If the square fits in the image along an axis it is **shifted** to lie inside the
image there (it still contains B); if it is larger than the image along an axis it stays centred and
the part outside the image is **zero-padded**. The window is then resized to ``size x size``:
images with ``cv2.INTER_AREA`` when shrinking and ``cv2.INTER_LINEAR`` when enlarging, masks with
``cv2.INTER_NEAREST_EXACT``. Output pixel ``(u, v)`` samples the full image at
``x = left + (u + 0.5) * S / size - 0.5`` (pixel centres, OpenCV's resize convention), so the
crop's intrinsics are ``K' = A @ K`` with
``A = [[s, 0, s*(0.5 - left) - 0.5], [0, s, s*(0.5 - top) - 0.5], [0, 0, 1]]``, ``s = size / S``
(``CropTransform.intrinsics``).

``paste_back`` is T_B⁻¹: it resizes an edited ``size x size`` crop back to ``S x S`` (bilinear
point sampling at the inverse map by default) and writes it into the full image at the window,
**only where M_tr is set** — everything else keeps the full image.

Pure numpy / OpenCV; no bpy.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from generator.train.mask_noise import MaskAugmentation, augment_mask


@dataclass(frozen=True)
class CropTransform:
    """T_B: the square window ``[left, left + side) x [top, top + side)`` resized to ``size``."""

    left: int
    top: int
    side: int
    size: int
    image_height: int
    image_width: int
    bbox: tuple[int, int, int, int]  # tight BBox(M_obj): x0, y0, x1, y1 (exclusive ends)
    mask: np.ndarray | None = field(default=None, compare=False, repr=False)  # full-res M_tr for paste_back

    @property
    def scale(self) -> float:
        """Output pixels per source pixel."""
        return self.size / self.side

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("mask")
        d["bbox"] = list(self.bbox)
        return d

    def intrinsics(self, K) -> np.ndarray:
        """K of the crop for a full-image K (pixel-centre convention kept)."""
        s = self.scale
        A = np.array([[s, 0, s * (0.5 - self.left) - 0.5], [0, s, s * (0.5 - self.top) - 0.5], [0, 0, 1]])
        return A @ np.asarray(K, float)


def bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight box ``(x0, y0, x1, y1)`` of the nonzero pixels, exclusive ends."""
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        raise ValueError("empty mask has no bounding box")
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _place(lo: int, hi: int, side: int, extent: int) -> int:
    start = (lo + hi - side) // 2
    if side <= extent:  # fits: shift inside the image (still contains [lo, hi))
        start = min(max(start, 0), extent - side)
    return start  # larger than the image: centred, zero-padded outside


def crop_window(
    mask_obj: np.ndarray, size: int = 512, margin: float = 0.1, mask_tr: np.ndarray | None = None
) -> CropTransform:
    """T_B for an object mask (see the module docstring for the exact convention)."""
    if size < 1 or margin < 0:
        raise ValueError(f"size must be >= 1 and margin >= 0, got {size}, {margin}")
    h, w = mask_obj.shape[:2]
    x0, y0, x1, y1 = bbox(mask_obj)
    length = max(x1 - x0, y1 - y0)
    side = length + 2 * int(round(margin * length))
    return CropTransform(
        _place(x0, x1, side, w),
        _place(y0, y1, side, h),
        side,
        size,
        h,
        w,
        (x0, y0, x1, y1),
        None if mask_tr is None else mask_tr.astype(bool),
    )


def _window(image: np.ndarray, t: CropTransform) -> np.ndarray:
    """The S x S window of the full image, zero outside the image."""
    out = np.zeros((t.side, t.side) + image.shape[2:], image.dtype)
    ys, xs = max(t.top, 0), max(t.left, 0)
    ye, xe = min(t.top + t.side, t.image_height), min(t.left + t.side, t.image_width)
    out[ys - t.top : ye - t.top, xs - t.left : xe - t.left] = image[ys:ye, xs:xe]
    return out


def _resize(image: np.ndarray, size: int, nearest: bool) -> np.ndarray:
    if image.shape[0] == size:
        return image.copy()
    if nearest:
        interp = cv2.INTER_NEAREST_EXACT
    else:
        interp = cv2.INTER_AREA if image.shape[0] > size else cv2.INTER_LINEAR
    src = image.astype(np.uint8) if image.dtype == bool else image
    out = cv2.resize(src, (size, size), interpolation=interp)
    if out.ndim < image.ndim:  # cv2 drops a trailing channel of 1
        out = out[..., None]
    return out.astype(bool) if image.dtype == bool else out


def apply(image: np.ndarray, t: CropTransform, nearest: bool = False) -> np.ndarray:
    """T_B(image): crop the window and resize to ``size x size`` (``nearest`` for masks / ids)."""
    if image.shape[:2] != (t.image_height, t.image_width):
        raise ValueError(f"image is {image.shape[:2]}, transform expects {(t.image_height, t.image_width)}")
    return _resize(_window(image, t), t.size, nearest)


def paste_back(
    edited_crop: np.ndarray,
    transform: CropTransform,
    full_image: np.ndarray,
    mask: np.ndarray | None = None,
    interpolation: str = "linear",
) -> np.ndarray:
    """T_B⁻¹: a copy of ``full_image`` with the edited crop written back inside M_tr only.

    ``mask`` is the full-resolution M_tr (default: the one stored in ``transform``). Full-image
    pixel ``x`` takes the crop's value at ``u = (x + 0.5 - left) * size / S - 0.5``, interpolated
    bilinearly (``"linear"``, the exact inverse of T_B's bilinear enlargement: a crop that was
    enlarged comes back to the original pixels up to 8-bit rounding); ``"area"`` averages instead
    (anti-aliased when an edited crop is much larger than its window), ``"nearest"`` for label maps."""
    t = transform
    mask = t.mask if mask is None else np.asarray(mask).astype(bool)
    if mask is None:
        raise ValueError("paste_back needs M_tr: pass mask= or build the transform with mask_tr")
    if edited_crop.shape[:2] != (t.size, t.size):
        raise ValueError(f"edited crop is {edited_crop.shape[:2]}, expected {(t.size, t.size)}")
    crop = np.asarray(edited_crop, full_image.dtype)
    interp = {
        "linear": cv2.INTER_LINEAR,
        "area": cv2.INTER_AREA if t.size > t.side else cv2.INTER_LINEAR,
        "nearest": cv2.INTER_NEAREST_EXACT,
    }[interpolation]
    back = cv2.resize(crop, (t.side, t.side), interpolation=interp)
    if back.ndim < crop.ndim:
        back = back[..., None]
    out = full_image.copy()
    ys, xs = max(t.top, 0), max(t.left, 0)
    ye, xe = min(t.top + t.side, t.image_height), min(t.left + t.side, t.image_width)
    region = back[ys - t.top : ye - t.top, xs - t.left : xe - t.left]
    m = mask[ys:ye, xs:xe]
    out[ys:ye, xs:xe][m] = region[m]
    return out


@dataclass
class Triplet:
    """One training example (Ī_tr, M̄_tr, Ī_op) of one transparent object, plus what produced it."""

    key: str
    object_id: int
    masked_input: np.ndarray  # Ī_tr = T_B(I_tr ⊙ M_tr), uint8 (size, size, 3)
    mask: np.ndarray  # M̄_tr, uint8 0/1 (size, size) — augmented when an augmentation is given
    target: np.ndarray  # Ī_op = T_B(I_op), uint8 (size, size, 3)
    mask_obj: np.ndarray  # T_B(M_obj), uint8 0/1 (size, size)
    transform: CropTransform  # T_B; carries the full-res M_tr used for the input
    category: str = ""

    def meta(self) -> dict:
        return {
            "key": self.key,
            "object_id": self.object_id,
            "category": self.category,
            "transform": self.transform.to_dict(),
        }


def object_seed(seed: int, key: str, object_id: int) -> np.random.Generator:
    """The augmentation generator of one (sample, object): independent of iteration order."""
    return np.random.default_rng([seed, zlib.crc32(key.encode()), object_id])


def transparent_objects(meta: dict, min_pixels: int = 1) -> list[dict]:
    return [o for o in meta["objects"] if o.get("transparent") and o.get("visible_pixels", 0) >= min_pixels]


def sample_triplets(
    sample: dict,
    size: int = 512,
    margin: float = 0.1,
    augmentation: MaskAugmentation | None = None,
    seed: int = 0,
    min_pixels: int = 1,
    min_tr_pixels: int = 1,
) -> list[Triplet]:
    """Triplets of every transparent object of one decoded sample.

    ``sample`` has ``transparent``, ``opaque`` (H x W x 3 uint8), ``mask_obj`` (uint16),
    ``mask_tr`` (0/1) and ``meta`` (dict) — what ``generator.train.loader`` yields. Objects with fewer
    than ``min_pixels`` pixels in M_obj or ``min_tr_pixels`` in M_tr are skipped. With an
    ``augmentation``, M_tr is perturbed (seeded by ``(seed, key, object id)``) before masking, so
    Ī_tr and M̄_tr both see the noisy mask while Ī_op stays the clean target."""
    meta = sample["meta"]
    key = sample.get("__key__", meta.get("key", ""))
    image_tr, image_op = sample["transparent"], sample["opaque"]
    mask_obj_ids, mask_tr_all = sample["mask_obj"], sample["mask_tr"].astype(bool)
    out = []
    for obj in transparent_objects(meta, min_pixels):
        m_obj = mask_obj_ids == obj["id"]
        if m_obj.sum() < min_pixels:
            continue
        m_tr = mask_tr_all & m_obj
        if m_tr.sum() < min_tr_pixels:  # nothing to translate (e.g. only its cap is visible)
            continue
        if augmentation is not None:
            m_tr = augment_mask(m_tr, m_obj, augmentation, object_seed(seed, key, obj["id"]))
        t = crop_window(m_obj, size, margin, mask_tr=m_tr)
        masked = image_tr * m_tr[..., None].astype(image_tr.dtype)
        out.append(
            Triplet(
                key=key,
                object_id=int(obj["id"]),
                category=obj.get("category", ""),
                masked_input=apply(masked, t),
                mask=apply(m_tr.astype(np.uint8), t, nearest=True),
                target=apply(image_op, t),
                mask_obj=apply(m_obj.astype(np.uint8), t, nearest=True),
                transform=t,
            )
        )
    return out
