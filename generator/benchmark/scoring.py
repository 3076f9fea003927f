"""Scoring on real frames: the same metrics and per-image aggregation as ``opacify eval``
(``generator.report.metrics.Evaluator``), for the raw sensor, the non-learned hole filling and each
trained model, side by side."""

from __future__ import annotations

import numpy as np

from generator.benchmark.frames import Frame, fill_holes
from generator.report.metrics import Evaluator

BASELINES = {
    "raw": "raw sensor depth (holes score as 0 m)",
    "filled": "raw depth, holes filled (push-pull, no learning)",
}
REGIONS = ("tr", "obj", "all")  # Ω_tr, Ω_obj (where the frames have an object mask), the whole image


def baseline_predictions(frames: list[Frame]) -> dict[str, list[np.ndarray]]:
    return {"raw": [f.raw for f in frames], "filled": [fill_holes(f.raw) for f in frames]}


def score(frames: list[Frame], predictions: list[np.ndarray]) -> dict[str, dict[str, float]]:
    """Per region: the six metrics averaged over images (opacify eval's default), pixels, images."""
    evaluator = Evaluator()
    for frame, pred in zip(frames, predictions, strict=True):
        evaluator.add(pred, frame.gt, mask_tr=frame.mask_tr, mask_obj=frame.mask_obj)
    result = evaluator.result("image")
    return {region: result[region] for region in REGIONS if region in result}


def relative_gain(base: dict, method: dict, region: str = "tr", metric: str = "rmse") -> float:
    """How much lower ``method``'s error is than ``base``'s, as a fraction of ``base`` (0.25 = 25 % lower)."""
    b, m = base[region][metric], method[region][metric]
    return float((b - m) / b) if b else float("nan")
