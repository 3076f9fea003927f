"""`opacify eval PRED_DIR DATASET_DIR`: score depth predictions against a dataset's ground truth.

Predictions are one file per sample key in PRED_DIR: `<key>.npy` (float metres), `<key>.exr`
(channel Z or the first channel, metres) or `<key>.png` (uint16 millimetres, TransCG style).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from generator.dataset.reader import read_samples
from generator.image_codecs import decode_png, read_exr, read_exr_bytes, read_image_file
from generator.report import metrics

REGIONS = ("tr", "obj", "all", "non_tr")


def load_prediction(pred_dir: Path, key: str) -> np.ndarray | None:
    """The prediction for `key` in metres (None: there is none); ValueError naming the file when it does
    not decode as a single-channel depth map."""
    for ext in (".npy", ".exr", ".png"):
        path = Path(pred_dir) / f"{key}{ext}"
        if not path.exists():
            continue
        try:
            depth = _read_depth(path, ext)
        except (ValueError, OSError, EOFError, RuntimeError) as err:  # OpenEXR raises RuntimeError
            raise ValueError(f"prediction {path} does not decode ({' '.join(str(err).split())[:160]})") from None
        if depth.ndim != 2:
            raise ValueError(f"prediction {path} has shape {depth.shape}: one depth channel expected")
        return depth
    return None


def _read_depth(path: Path, ext: str) -> np.ndarray:
    if ext == ".npy":
        return np.asarray(np.load(path, allow_pickle=False), dtype=np.float32)
    if ext == ".exr":
        channels = read_exr(path)
        if not channels:
            raise ValueError("no readable channel")
        return channels.get("Z", next(iter(channels.values()))).astype(np.float32)
    return read_image_file(path).astype(np.float32) / 1000.0  # uint16 millimetres


def evaluate(
    pred_dir: Path, root: Path | str, *, align: str | None = None, aggregate: str = "image", progress=None
) -> dict:
    """Metrics per region over every sample that has a prediction; lists the samples without one."""
    evaluator = metrics.Evaluator(align_method=align)
    missing, used = [], 0
    for sample in read_samples(root):
        key = sample["__key__"]
        pred = load_prediction(pred_dir, key)
        if pred is None:
            missing.append(key)
            continue
        meta = json.loads(sample["meta.json"])
        gt = read_exr_bytes(sample["depth.exr"])["Z"]
        if pred.shape != gt.shape:
            raise ValueError(f"prediction for {key} has shape {pred.shape}, ground truth {gt.shape}")
        evaluator.add(
            pred,
            gt,
            mask_tr=decode_png(sample["mask_tr.png"]),
            mask_obj=decode_png(sample["mask_obj.png"]),
            object_ids=metrics.object_ids_without_table(meta),
        )
        used += 1
        if progress:
            progress({"event": "sample", "key": key})
    if not used:
        raise FileNotFoundError(f"no predictions for any sample of {root} in {pred_dir}")
    return {
        "samples": used,
        "missing": missing,
        "align": align,
        "aggregate": aggregate,
        "regions": evaluator.result(aggregate),
    }
