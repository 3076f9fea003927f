"""Depth-completion / depth-estimation metrics (numpy only).

The six numbers the transparent-object depth-completion papers report (TCG-Depth: "A Two-Stage
Symmetric Confidence-Guided Framework for Transparent Object Depth Completion", §4.2 Evaluation Metrics,
on TransCG; OpacifyDepth: "Reliable Depth for Transparent Objects", §4.2 Quantitative Evaluation),
computed over a mask Ω of valid pixels:

    RMSE  = sqrt( 1/N * sum_i (y_i - y^_i)^2 )                      metres
    REL   = 1/N * sum_i |y_i - y^_i| / y^_i                           (AbsRel, unit-less)
    MAE   = 1/N * sum_i |y_i - y^_i|                                  metres
    δ<t   = 1/N * #{ i : max(y_i / y^_i, y^_i / y_i) < t },  t in {1.05, 1.10, 1.25}

with y_i the predicted and y^_i the ground-truth depth of pixel i, N = |Ω| the number of valid
pixels inside the evaluation mask. δ is returned as a fraction in [0, 1]; the papers print it in
percent (``format_table`` does too).

Ω (OpacifyDepth §4.2: "the valid pixel set within the evaluation mask"):

- a pixel is **valid** when its ground truth is finite and > 0 (GT 0 = "no surface"/no label is
  excluded, as in TransCG's and ClearGrasp's evaluation code);
- the **evaluation mask** is a region: ``"all"`` (every valid pixel), ``"tr"`` (the transparent
  region Ω_tr = {x | M_tr(x) = 1}, OpacifyDepth §4.2), ``"non_tr"`` (the rest of the valid image),
  ``"obj"`` (pixels of objects, table excluded, when object ids are given).

**Predictions that are 0, negative or non-finite** are kept in Ω and count as errors: they are
scored as a prediction of 0 m, i.e. |error| = y^, relative error 1, and they fail every δ
threshold (the ratio y^/0 is infinite). This is what TransCG's evaluator does with a zero
prediction (``max(pred/gt, gt/pred)`` becomes inf) and it is the right convention for scoring raw
sensor depth, whose holes (0) are exactly the failure a completion network must fix. Pass
``ignore_invalid_pred=True`` to drop such pixels from Ω instead (the "valid raw depth only"
convention some sensor papers use).

**Aggregation across images.** ``aggregate="image"`` (default) computes every metric per image
and averages the per-image values over images (images whose Ω is empty are skipped) — this is
what the TransCG evaluator does (per-sample masked means, RMSE = mean over images of the per-image
RMSE) and what ClearGrasp's evaluation does, so it is the convention behind the numbers in
TCG-Depth's tables. ``aggregate="pixel"`` pools all pixels of all images into one Ω (RMSE = sqrt of the
pooled mean squared error), which weights large transparent regions more.

**Alignment** for relative-depth predictors (monocular models, as in OpacifyDepth) is optional and per
image, fitted on Ω with positive predictions: ``"median"`` (s = median(y^)/median(y)),
``"scale"`` (least squares s minimising |s*y - y^|^2) or ``"scale_shift"`` (least squares s, t
minimising |s*y + t - y^|^2).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

THRESHOLDS = (1.05, 1.10, 1.25)
METRICS = ("rmse", "rel", "mae", "delta_1.05", "delta_1.10", "delta_1.25")
REGIONS = ("all", "tr", "non_tr", "obj")

Align = Literal["median", "scale", "scale_shift"] | None
Aggregate = Literal["image", "pixel"]


def valid_gt(gt: np.ndarray) -> np.ndarray:
    """Pixels with a ground-truth label: finite and > 0."""
    gt = np.asarray(gt)
    return np.isfinite(gt) & (gt > 0)


def _clean_pred(pred: np.ndarray) -> np.ndarray:
    pred = np.asarray(pred, dtype=np.float64)
    return np.where(np.isfinite(pred) & (pred > 0), pred, 0.0)


def region_masks(
    gt: np.ndarray,
    mask_tr: np.ndarray | None = None,
    mask_obj: np.ndarray | None = None,
    object_ids: Iterable[int] | None = None,
) -> dict[str, np.ndarray]:
    """The evaluation masks Ω (all, tr, non_tr, obj), each already restricted to valid GT.

    ``mask_obj`` + ``object_ids`` define ``obj`` (e.g. every id of meta.json's objects except the
    table); without them ``obj`` is ``mask_obj > 0``. Regions whose inputs are missing are left out.
    """
    valid = valid_gt(gt)
    out = {"all": valid}
    if mask_tr is not None:
        tr = np.asarray(mask_tr) > 0
        out["tr"] = valid & tr
        out["non_tr"] = valid & ~tr
    if mask_obj is not None:
        ids = np.asarray(mask_obj)
        obj = np.isin(ids, list(object_ids)) if object_ids is not None else ids > 0
        out["obj"] = valid & obj
    return out


def object_ids_without_table(meta: dict) -> list[int]:
    """Object ids of a sample's meta.json, the table and the room around it left out (the ``obj`` region)."""
    return [o["id"] for o in meta["objects"] if o.get("category") not in ("table", "room")]


def align(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, method: Align) -> np.ndarray:
    """Prediction aligned to GT on ``mask`` (pixels with pred > 0 and valid GT); invalid stays 0."""
    pred = _clean_pred(pred)
    if method is None:
        return pred
    fit = np.asarray(mask, bool) & valid_gt(gt) & (pred > 0)
    if not fit.any():
        return pred
    p, g = pred[fit], np.asarray(gt, np.float64)[fit]
    if method == "median":
        s, t = np.median(g) / np.median(p), 0.0
    elif method == "scale":
        s, t = float(p @ g) / max(float(p @ p), 1e-300), 0.0
    elif method == "scale_shift":
        A = np.stack([p, np.ones_like(p)], axis=1)
        (s, t), *_ = np.linalg.lstsq(A, g, rcond=None)
    else:
        raise ValueError(f"align {method!r}: allowed None, 'median', 'scale', 'scale_shift'")
    out = s * pred + t
    return np.where((pred > 0) & (out > 0), out, 0.0)


@dataclass
class Sums:
    """Sufficient statistics of one image (or of pooled pixels) for all six metrics."""

    n: int = 0
    sq: float = 0.0
    abs: float = 0.0
    rel: float = 0.0
    within: dict = field(default_factory=lambda: {t: 0 for t in THRESHOLDS})

    def __iadd__(self, other: Sums) -> Sums:
        self.n += other.n
        self.sq += other.sq
        self.abs += other.abs
        self.rel += other.rel
        for t in THRESHOLDS:
            self.within[t] += other.within[t]
        return self

    def metrics(self) -> dict[str, float]:
        if self.n == 0:
            return {m: float("nan") for m in METRICS}
        out = {"rmse": float(np.sqrt(self.sq / self.n)), "rel": self.rel / self.n, "mae": self.abs / self.n}
        out.update({f"delta_{t:.2f}": self.within[t] / self.n for t in THRESHOLDS})
        return out


def image_sums(
    pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None, *, ignore_invalid_pred: bool = False
) -> Sums:
    """Sums over Ω = mask & valid GT (& valid prediction if ``ignore_invalid_pred``)."""
    pred = _clean_pred(pred)
    gt = np.asarray(gt, np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    omega = valid_gt(gt) if mask is None else valid_gt(gt) & (np.asarray(mask) > 0)
    if ignore_invalid_pred:
        omega &= pred > 0
    y, y_gt = pred[omega], gt[omega]
    err = y - y_gt
    safe = np.where(y > 0, y, 1.0)
    ratio = np.where(y > 0, np.maximum(safe / y_gt, y_gt / safe), np.inf)  # a 0 prediction fails every δ
    return Sums(
        n=int(omega.sum()),
        sq=float(err @ err),
        abs=float(np.abs(err).sum()),
        rel=float((np.abs(err) / y_gt).sum()),
        within={t: int((ratio < t).sum()) for t in THRESHOLDS},
    )


def depth_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    align_method: Align = None,
    ignore_invalid_pred: bool = False,
) -> dict[str, float]:
    """The six metrics of one image over Ω = mask & valid GT, plus ``n`` = |Ω|.

    ``pred`` and ``gt`` in the same unit (metres for RMSE/MAE in metres). NaN metrics when Ω is
    empty.
    """
    mask_eff = valid_gt(gt) if mask is None else valid_gt(gt) & (np.asarray(mask) > 0)
    p = align(pred, gt, mask_eff, align_method)
    s = image_sums(p, gt, mask_eff, ignore_invalid_pred=ignore_invalid_pred)
    return {**s.metrics(), "n": s.n}


class Evaluator:
    """Accumulates per-image sums per region; ``result`` aggregates per image or pooled.

    >>> ev = Evaluator()
    >>> ev.add(pred, gt, mask_tr=mask_tr, mask_obj=mask_obj, object_ids=ids)   # per image
    >>> ev.result("image")["tr"]["rmse"]
    """

    def __init__(self, align_method: Align = None, ignore_invalid_pred: bool = False):
        self.align_method = align_method
        self.ignore_invalid_pred = ignore_invalid_pred
        self.per_image: dict[str, list[Sums]] = {}

    def add(self, pred, gt, mask_tr=None, mask_obj=None, object_ids=None) -> dict[str, dict[str, float]]:
        """Score one image in every region available; returns its per-region metrics."""
        regions = region_masks(gt, mask_tr, mask_obj, object_ids)
        out = {}
        for name, omega in regions.items():
            p = align(pred, gt, omega, self.align_method)
            s = image_sums(p, gt, omega, ignore_invalid_pred=self.ignore_invalid_pred)
            self.per_image.setdefault(name, []).append(s)
            out[name] = {**s.metrics(), "n": s.n}
        return out

    def result(self, aggregate: Aggregate = "image") -> dict[str, dict[str, float]]:
        """Per region: the six metrics, ``n`` (pixels) and ``images`` (images with a non-empty Ω)."""
        out = {}
        for name, sums in self.per_image.items():
            used = [s for s in sums if s.n > 0]
            if aggregate == "pixel":
                pooled = Sums()
                for s in used:
                    pooled += s
                m = pooled.metrics()
            elif aggregate == "image":
                per = [s.metrics() for s in used]
                m = {k: float(np.mean([p[k] for p in per])) if per else float("nan") for k in METRICS}
            else:
                raise ValueError(f"aggregate {aggregate!r}: allowed 'image', 'pixel'")
            out[name] = {**m, "n": int(sum(s.n for s in used)), "images": len(used)}
        return out


def format_table(result: dict[str, dict[str, float]], title: str = "depth metrics"):
    """A rich Table of ``Evaluator.result`` (δ in percent, as the papers print it)."""
    from rich.table import Table  # noqa: PLC0415 - rich loads only to print a table (the metrics stay numpy-only)

    table = Table(title=title)
    for col in ("region", "RMSE (m)", "REL", "MAE (m)", "δ<1.05 %", "δ<1.10 %", "δ<1.25 %", "pixels", "images"):
        table.add_column(col, justify="right" if col != "region" else "left")
    for region, m in result.items():
        table.add_row(
            region,
            f"{m['rmse']:.4f}",
            f"{m['rel']:.4f}",
            f"{m['mae']:.4f}",
            *(f"{100 * m[f'delta_{t:.2f}']:.2f}" for t in THRESHOLDS),
            str(m["n"]),
            str(m.get("images", "")),
        )
    return table
