"""``opacify view DIR --out sheet.png``: a contact sheet, one row per sample.

Columns (those whose members the dataset has): ``transparent``, ``opaque``, ``mask_obj`` (instance
ids in colour over the transparent image), ``mask_tr`` (cyan: M_tr; orange: opaque parts of
transparent objects, i.e. M_obj of a transparent object minus M_tr; other ids grey), ``depth``
(turbo over each sample's valid range, near = red, far = blue, black = no surface), ``normal``
(``(n + 1) / 2`` as RGB, black = no surface), ``dolp`` (viridis over [0, 1]) and ``aolp`` (hue =
AoLP over [0, π), brightness = DoLP). Each tile is the sample scaled to ``tile_height`` pixels
(nearest), under a 16-pixel caption band; tiles are separated by ``GAP`` pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import cv2
import numpy as np

from generator.dataset.manifest import read_manifest
from generator.image_codecs import encode_png
from generator.train.loader import MODALITIES, iter_samples

GAP = 4
LABEL_H = 16
BASE_COLUMNS = ("transparent", "opaque", "mask_obj", "mask_tr", "depth", "normal")
POL_COLUMNS = ("dolp", "aolp")


def palette(n: int) -> np.ndarray:
    """(n + 1, 3) uint8 distinct colours; index 0 (background) is black."""
    hues = (np.arange(n) * 0.618033988749895 % 1.0 * 180).astype(np.uint8)
    hsv = np.stack([hues, np.full(n, 200, np.uint8), np.full(n, 255, np.uint8)], -1)[None]
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]
    return np.concatenate([np.zeros((1, 3), np.uint8), rgb])


def colorize_depth(depth: np.ndarray) -> np.ndarray:
    valid = depth > 0
    out = np.zeros(depth.shape + (3,), np.uint8)
    if not valid.any():
        return out
    lo, hi = float(depth[valid].min()), float(depth[valid].max())
    x = np.clip((depth - lo) / max(hi - lo, 1e-9), 0, 1)
    rgb = cv2.applyColorMap(((1 - x) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    out[valid] = rgb[valid]
    return out


def colorize_normals(normal: np.ndarray) -> np.ndarray:
    valid = np.linalg.norm(normal, axis=-1) > 0
    rgb = np.clip((normal + 1) * 127.5, 0, 255).astype(np.uint8)
    return np.where(valid[..., None], rgb, 0).astype(np.uint8)


def _mono(a: np.ndarray) -> np.ndarray:
    return a.mean(axis=-1) if a.ndim == 3 else a  # colour polarization -> mean over R, G, B


def colorize_dolp(dolp: np.ndarray) -> np.ndarray:
    x = np.clip(np.nan_to_num(_mono(dolp)), 0, 1)
    return cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1].copy()


def colorize_aolp(aolp: np.ndarray, dolp: np.ndarray | None = None) -> np.ndarray:
    hue = (np.mod(np.nan_to_num(_mono(aolp)), np.pi) / np.pi * 180).astype(np.uint8)
    value = (
        np.full(hue.shape, 255, np.uint8)
        if dolp is None
        else (
            np.clip(np.nan_to_num(_mono(dolp)) / max(float(np.percentile(_mono(dolp), 99)), 1e-6), 0, 1) * 255
        ).astype(np.uint8)
    )
    return cv2.cvtColor(np.stack([hue, np.full_like(hue, 255), value], -1), cv2.COLOR_HSV2RGB)


def overlay_ids(image: np.ndarray, mask_obj: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    colours = palette(int(mask_obj.max()))[mask_obj]
    fg = (mask_obj > 0)[..., None]
    return np.where(fg, (1 - alpha) * image + alpha * colours, 0.5 * image).astype(np.uint8)


def overlay_transparent(image: np.ndarray, mask_obj: np.ndarray, mask_tr: np.ndarray, meta: dict) -> np.ndarray:
    transparent_ids = [o["id"] for o in meta["objects"] if o.get("transparent")]
    m_tr = mask_tr > 0
    opaque_part = np.isin(mask_obj, transparent_ids) & ~m_tr
    out = 0.4 * image.astype(np.float32)
    out[m_tr] = 0.45 * image[m_tr] + 0.55 * np.array([0, 230, 255])
    out[opaque_part] = 0.45 * image[opaque_part] + 0.55 * np.array([255, 140, 0])
    return out.astype(np.uint8)


def tiles(sample: dict) -> list[tuple[str, np.ndarray]]:
    """(caption, RGB uint8 image) of every column this sample has."""
    out = []
    img = sample.get("transparent")
    for name in ("transparent", "opaque"):
        if name in sample:
            out.append((name, sample[name]))
    if img is not None and "mask_obj" in sample:
        out.append(("mask_obj", overlay_ids(img, sample["mask_obj"])))
        if "mask_tr" in sample:
            out.append(("mask_tr", overlay_transparent(img, sample["mask_obj"], sample["mask_tr"], sample["meta"])))
    if "depth" in sample:
        d = sample["depth"]
        valid = d[d > 0]
        out.append((f"depth {valid.min():.2f}-{valid.max():.2f} m" if valid.size else "depth", colorize_depth(d)))
    if "normal" in sample:
        out.append(("normal", colorize_normals(sample["normal"])))
    if "dolp" in sample:
        out.append(("DoLP", colorize_dolp(sample["dolp"])))
    if "aolp" in sample:
        out.append(("AoLP", colorize_aolp(sample["aolp"], sample.get("dolp"))))
    return out


def _caption(text: str, width: int) -> np.ndarray:
    band = np.full((LABEL_H, width, 3), 32, np.uint8)
    cv2.putText(band, text, (2, LABEL_H - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (235, 235, 235), 1, cv2.LINE_AA)
    return band


def contact_sheet(
    samples: Iterable[dict], tile_height: int = 128, progress: Callable[[dict], None] | None = None
) -> np.ndarray:
    """RGB uint8 sheet: one row per sample, one tile per column (see the module docstring)."""
    rows = []
    for sample in samples:
        row = []
        for caption, image in tiles(sample):
            h, w = image.shape[:2]
            tw = max(1, int(round(w * tile_height / h)))
            interp = cv2.INTER_NEAREST if tile_height >= h else cv2.INTER_AREA
            scaled = cv2.resize(image, (tw, tile_height), interpolation=interp)
            label = (
                sample["__key__"] if not row else caption
            )  # the first column (transparent) is captioned with the key
            row.append(np.concatenate([_caption(label, tw), scaled], 0))
        rows.append(row)
        if progress is not None:
            progress({"event": "sample", "key": sample["__key__"]})
    if not rows:
        raise ValueError("no samples to show")
    ncols = max(len(r) for r in rows)
    tw = max(t.shape[1] for r in rows for t in r)
    th = tile_height + LABEL_H
    sheet = np.full((GAP + len(rows) * (th + GAP), GAP + ncols * (tw + GAP), 3), 16, np.uint8)
    for i, row in enumerate(rows):
        for j, tile in enumerate(row):
            y, x = GAP + i * (th + GAP), GAP + j * (tw + GAP)
            sheet[y : y + tile.shape[0], x : x + tile.shape[1]] = tile
    return sheet


def dataset_modalities(root: str | Path) -> list[str]:
    """The viewer's modalities the dataset has (from the manifest's member list)."""
    members = set(read_manifest(root)["members"])
    return [m for m in BASE_COLUMNS + POL_COLUMNS if MODALITIES[m][0] in members] + ["meta"]


def view(
    root: str | Path,
    out: str | Path | None = None,
    samples: int = 16,
    tile_height: int = 128,
    progress: Callable[[dict], None] | None = None,
) -> np.ndarray:
    """Contact sheet of the first ``samples`` samples of a dataset; written as PNG to ``out`` if given."""
    stream = iter_samples(root, dataset_modalities(root))
    chosen = (s for _, s in zip(range(samples), stream, strict=False))  # the first `samples`
    sheet = contact_sheet(chosen, tile_height, progress)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_bytes(encode_png(sheet))
    return sheet
