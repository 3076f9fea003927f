"""Depth metrics (TCG-Depth §4.2 / OpacifyDepth §4.2): hand-computed values, the synthetic dataset and real renders."""

from __future__ import annotations

import math

import numpy as np
import pytest

from generator.labels import sensor_depth as sd
from generator.recipe import SensorDepth
from generator.report import metrics as M


def test_hand_computed_values():
    gt = np.array([[1.0, 2.0], [4.0, 0.0]])  # the 0 is "no ground truth": excluded
    pred = np.array([[1.1, 1.8], [4.0, 3.0]])
    m = M.depth_metrics(pred, gt)
    assert m["n"] == 3
    # errors 0.1, -0.2, 0
    assert m["rmse"] == pytest.approx(math.sqrt((0.01 + 0.04 + 0) / 3))
    assert m["mae"] == pytest.approx((0.1 + 0.2 + 0) / 3)
    assert m["rel"] == pytest.approx((0.1 / 1 + 0.2 / 2 + 0) / 3)
    # ratios max(y/y^, y^/y): 1.1, 2/1.8 = 1.111, 1.0
    assert m["delta_1.05"] == pytest.approx(1 / 3)
    assert m["delta_1.10"] == pytest.approx(1 / 3)  # 1.1 is not < 1.10, 1.111 neither
    assert m["delta_1.25"] == pytest.approx(1.0)


def test_zero_or_nonfinite_prediction_counts_as_error():
    gt = np.array([2.0, 2.0, 2.0, np.nan, np.inf])
    pred = np.array([2.0, 0.0, np.nan, 1.0, 1.0])  # invalid GT (nan, inf) is excluded
    m = M.depth_metrics(pred, gt)
    assert m["n"] == 3
    assert m["mae"] == pytest.approx(4.0 / 3)  # two misses, each |0 - 2|
    assert m["rmse"] == pytest.approx(math.sqrt(8.0 / 3))
    assert m["rel"] == pytest.approx(2.0 / 3)
    assert m["delta_1.25"] == pytest.approx(1 / 3)
    kept = M.depth_metrics(pred, gt, ignore_invalid_pred=True)
    assert kept["n"] == 1 and kept["rmse"] == 0 and kept["delta_1.05"] == 1


def test_mask_and_regions():
    gt = np.full((2, 3), 2.0)
    pred = gt.copy()
    pred[0, 0] = 3.0  # the only error, inside the transparent region
    mask_tr = np.array([[1, 1, 0], [0, 0, 0]], np.uint8)
    mask_obj = np.array([[1, 1, 2], [3, 3, 3]], np.uint16)  # 3 = the table
    ev = M.Evaluator()
    per = ev.add(pred, gt, mask_tr=mask_tr, mask_obj=mask_obj, object_ids=[1, 2])
    assert per["tr"]["n"] == 2 and per["tr"]["mae"] == pytest.approx(0.5)
    assert per["non_tr"]["n"] == 4 and per["non_tr"]["rmse"] == 0
    assert per["obj"]["n"] == 3 and per["obj"]["mae"] == pytest.approx(1 / 3)
    assert per["all"]["n"] == 6 and per["all"]["rel"] == pytest.approx(0.5 / 6)
    masked = M.depth_metrics(pred, gt, mask=mask_tr)
    assert masked == {**per["tr"]}


def test_per_image_mean_vs_pixel_pooled():
    ev = M.Evaluator()
    ev.add(np.full(1, 2.0), np.full(1, 1.0))  # one pixel, error 1
    ev.add(np.full(3, 1.0), np.full(3, 1.0))  # three pixels, error 0
    image, pixel = ev.result("image")["all"], ev.result("pixel")["all"]
    assert image["mae"] == pytest.approx(0.5) and pixel["mae"] == pytest.approx(0.25)
    assert image["rmse"] == pytest.approx(0.5)  # mean of per-image RMSE (1 and 0), TransCG's way
    assert pixel["rmse"] == pytest.approx(math.sqrt(1 / 4))
    assert image["delta_1.25"] == pytest.approx(0.5) and pixel["delta_1.25"] == pytest.approx(0.75)
    assert image["images"] == 2 and image["n"] == pixel["n"] == 4
    ev.add(np.ones(2), np.zeros(2))  # an image with no valid GT is skipped, not counted as 0
    assert ev.result("image")["all"]["mae"] == pytest.approx(0.5)


def test_alignment():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 2.0, (20, 20))
    mask = np.ones_like(gt, bool)
    rel = 0.5 * gt  # a scale-ambiguous prediction
    assert M.depth_metrics(rel, gt, align_method="median")["rmse"] == pytest.approx(0, abs=1e-12)
    assert M.depth_metrics(rel, gt, align_method="scale")["rmse"] == pytest.approx(0, abs=1e-12)
    affine = 3.0 * gt - 1.0
    assert M.depth_metrics(affine, gt, align_method="scale_shift")["rmse"] == pytest.approx(0, abs=1e-9)
    assert M.depth_metrics(affine, gt, align_method="scale")["rmse"] > 0.01
    assert M.align(rel, gt, mask, None) is not None
    with pytest.raises(ValueError):
        M.depth_metrics(rel, gt, align_method="bogus")


def test_perturbed_depth_gives_expected_rmse(tiny_dataset):
    rng = np.random.default_rng(11)
    sigma = 0.01
    ev = M.Evaluator()
    for s in tiny_dataset[2]:
        gt = s["depth"]
        pred = np.where(gt > 0, gt + rng.normal(0, sigma, gt.shape), 0)
        ev.add(pred, gt, mask_tr=s["mask_tr"])
    r = ev.result("pixel")["all"]
    n = r["n"]
    assert n > 1000
    tol = 4 * sigma / math.sqrt(2 * n)  # std of the RMSE estimate
    assert r["rmse"] == pytest.approx(sigma, abs=tol)
    assert r["mae"] == pytest.approx(sigma * math.sqrt(2 / math.pi), abs=4 * sigma / math.sqrt(n))
    scaled = M.Evaluator()
    for s in tiny_dataset[2]:
        scaled.add(s["depth"] * 1.07, s["depth"])
    r = scaled.result("image")["all"]
    assert r["rel"] == pytest.approx(0.07, rel=1e-5)
    assert r["delta_1.05"] == 0 and r["delta_1.10"] == 1 and r["delta_1.25"] == 1


def test_simulated_raw_depth_fails_on_glass_only(tiny_dataset):
    """Raw depth of the samples scored against GT: large errors inside M_tr, small outside."""
    ev = M.Evaluator()
    settings = SensorDepth(profile="realsense_d435")
    for s in tiny_dataset[2]:
        meta = s["meta"]
        behind = np.where(s["depth"] > 0, s["depth"] + 0.1, 0)  # whatever is behind, 10 cm further
        raw = sd.simulate_raw_depth(
            s["depth"],
            behind,
            s["mask_obj"],
            s["mask_tr"],
            meta["objects"],
            meta["K"],
            sd.sensor_rng(meta["seed"], meta["index"]),
            settings,
        )
        ev.add(
            sd.raw_to_metres(raw),
            s["depth"],
            mask_tr=s["mask_tr"],
            mask_obj=s["mask_obj"],
            object_ids=M.object_ids_without_table(meta),
        )
    r = ev.result("image")
    assert r["tr"]["delta_1.05"] < 0.2 and r["tr"]["rmse"] > 0.08
    assert r["non_tr"]["delta_1.05"] > 0.8 and r["non_tr"]["rmse"] < 0.5 * r["tr"]["rmse"]
    assert r["non_tr"]["mae"] < 0.25 * r["tr"]["mae"]
    table = M.format_table(r)
    assert table.row_count == len(r)
