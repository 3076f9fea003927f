"""`opacify export DIR --format yolo OUT`: Ultralytics' instance-segmentation layout
(https://docs.ultralytics.com/datasets/segment/), written as ultralytics/data/converter.py's
`convert_coco(..., use_segments=True)` writes it:

    OUT/data.yaml                              path, train, val (image folders relative to path), names
    OUT/images/{split}/{key}_transparent.png   the transparent render (as in the COCO export)
    OUT/images/{split}/{key}_opaque.png        with images="opaque" or "both": the metallic twin
    OUT/labels/{split}/{key}_{render}.txt      one line per instance: `class x1 y1 x2 y2 ...`

The instances, categories, `images`, `min_visible_px` and `category_map` are the COCO export's
(generator.export.coco: `visible_masks`, `check_category_map`); class ids are 0..nc-1 in the order
of the category ids (Ultralytics requires contiguous ids from 0). Each instance's polygon is traced
from its visible mask with cv2.findContours(RETR_CCOMP): outer boundaries *and* holes, so a ring
(a glass seen from above) keeps its hole; contours of fewer than 3 points are dropped. Several
contours (components, holes) become one polygon as Ultralytics' `merge_multi_segment` does:
consecutive contours joined at their closest points, walked forward through every contour and back,
so each instance is a single line. The contours are chained nearest-first from the largest, to keep
the zero-width bridges short. Coordinates are pixel centres of the boundary pixels divided by the
image width / height: Ultralytics rasterises a label with cv2.fillPoly at `xy * size`, which gives
back the mask's pixels.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from generator.dataset.integrity import inside
from generator.dataset.reader import read_samples
from generator.dataset.target import Target
from generator.export.coco import checked_instance_export, visible_masks
from generator.export.folder import prepare_folder


def mask_polygon(mask: np.ndarray) -> np.ndarray | None:
    """One polygon (N x 2 pixel coordinates, x then y) of a boolean mask: every outer boundary and
    hole merged as Ultralytics' merge_multi_segment merges them; None when nothing of >= 3 points."""
    contours, _ = cv2.findContours(np.asarray(mask, np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    segments = [c.reshape(-1, 2).astype(np.float64) for c in contours if len(c) >= 3]
    if not segments:
        return None
    return merge_segments(_nearest_first(segments))


def merge_segments(segments: list[np.ndarray]) -> np.ndarray:
    """Closed polylines joined into one: segment i linked to i+1 at their closest points, the tour
    going forward through each segment's first part and back through the rest (merge_multi_segment)."""
    if len(segments) == 1:
        return segments[0]
    links = [_closest(segments[i], segments[i + 1]) for i in range(len(segments) - 1)]  # (out of i, in of i+1)
    heads, tails = [], []
    for i, seg in enumerate(segments):
        start = links[i - 1][1] if i else links[0][0]  # where the tour enters segment i
        loop = np.concatenate([np.roll(seg, -start, axis=0), seg[start : start + 1]])  # closed, from there
        if i == len(segments) - 1:
            heads.append(loop)
            continue
        leave = (links[i][0] - start) % len(seg)  # where it leaves for segment i+1, and comes back
        heads.append(loop[: leave + 1])
        tails.append(loop[leave:])
    return np.concatenate([*heads, *reversed(tails)])


def _closest(a: np.ndarray, b: np.ndarray) -> tuple[int, int]:
    d = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    return int(i), int(j)


def _nearest_first(segments: list[np.ndarray]) -> list[np.ndarray]:
    """The largest contour first, then each time the one closest to the last (short bridges)."""
    left = sorted(segments, key=lambda s: -abs(cv2.contourArea(s.astype(np.float32))))
    chain = [left.pop(0)]
    while left:
        dist = [((chain[-1][:, None, :] - s[None, :, :]) ** 2).sum(-1).min() for s in left]
        chain.append(left.pop(int(np.argmin(dist))))
    return chain


def label_line(cls: int, polygon: np.ndarray, width: int, height: int) -> str:
    """`class x1 y1 ...` normalised to [0, 1], printed as convert_coco prints it (%g)."""
    xy = np.clip(polygon / np.array([width, height], float), 0.0, 1.0).ravel()
    return " ".join([str(cls), *(f"{v:g}" for v in xy)])


def export_yolo(
    root: str | Path | Target,
    out: Path,
    progress: Callable[[dict], None] | None = None,
    *,
    overwrite: bool = False,
    images: str = "transparent",
    min_visible_px: int = 1,
    category_map: dict | None = None,
) -> dict:
    """Write dataset `root` in Ultralytics' YOLO segmentation layout under `out`; returns a summary."""
    root, out = Target.of(root), Path(out)  # a dataset folder or an fsspec URL; OUT a local folder
    categories, manifest, variants = checked_instance_export(root, "YOLO", images, min_visible_px, category_map)
    names = [name for name, _ in sorted(categories.items(), key=lambda item: item[1])]
    class_of = {name: i for i, name in enumerate(names)}  # 0..nc-1, in the order of the ids
    split = manifest["recipe"].get("split", "train")
    prepare_folder(out, overwrite, source=root, format="yolo")
    image_dir, label_dir = out / "images" / split, out / "labels" / split
    image_dir.mkdir(parents=True)
    label_dir.mkdir(parents=True)
    if progress:
        progress({"event": "start", "planned": manifest["samples"], "done": 0})
    n_images = n_instances = 0
    for sample in read_samples(root):
        meta = json.loads(sample["meta.json"])
        lines = []
        for obj, visible in visible_masks(sample, categories, min_visible_px):
            polygon = mask_polygon(visible)
            if polygon is not None:
                lines.append(label_line(class_of[obj["category"]], polygon, meta["width"], meta["height"]))
        for variant in variants:
            name = f"{sample['__key__']}_{variant}"
            inside(image_dir, f"{name}.png").write_bytes(sample[f"{variant}.png"])
            inside(label_dir, f"{name}.txt").write_text("".join(f"{line}\n" for line in lines))
            n_images += 1
            n_instances += len(lines)
        if progress:
            progress({"event": "sample", "key": sample["__key__"]})
    path = out / "data.yaml"
    path.write_text(_data_yaml(out, split, names))
    return {"format": "yolo", "samples": manifest["samples"], "images": n_images, "annotations": n_instances}


def _data_yaml(out: Path, split: str, names: list[str]) -> str:
    folder = f"images/{split}"
    lines = [
        "# Ultralytics instance segmentation (https://docs.ultralytics.com/datasets/segment/), by opacify export",
        f"path: {json.dumps(str(out.resolve()))}  # absolute: Ultralytics reads a relative one under its datasets_dir",
        f"# the dataset has one split ({split}): train and val both point at its folder",
        f"train: {folder}",
        f"val: {folder}",
    ]
    if split not in ("train", "val"):
        lines.append(f"{split}: {folder}")
    lines.append("names:")
    lines += [f"  {i}: {json.dumps(name)}" for i, name in enumerate(names)]
    return "\n".join(lines) + "\n"
