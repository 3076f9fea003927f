"""generator.report.sensor_stats against hand-made depth maps with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from generator.report.sensor_stats import REAL_D435, format_summary, sensor_stats, summarize


def _frame():
    """10x10: a table at 1 m, a 4x5 glass patch (rows 2-5, cols 2-6) at 0.8 m, row 9 no surface."""
    gt = np.full((10, 10), 1.0)
    gt[9] = 0.0
    tr = np.zeros((10, 10), bool)
    tr[2:6, 2:7] = True
    gt[tr] = 0.8
    return gt, tr


def test_known_answers():
    gt, tr = _frame()
    raw = gt.copy()
    raw[9] = 0.0
    glass = np.argwhere(tr)  # 20 pixels, row-major
    for y, x in glass[:8]:  # 8 holes
        raw[y, x] = 0.0
    for y, x in glass[8:14]:  # 6 returns 3 cm behind
        raw[y, x] = 0.83
    for y, x in glass[14:16]:  # 2 returns 5 mm behind: not "behind"
        raw[y, x] = 0.805
    # the other 4 glass returns are exact
    raw[0, 0] = raw[0, 1] = raw[7, 9] = 0.0  # 3 holes on the 70 table pixels
    raw[8, 0] = 1.02  # a table return 2 cm off
    s = sensor_stats(raw, gt, tr)
    assert s["glass_holes"] == pytest.approx(8 / 20)
    assert s["glass_behind"] == pytest.approx(6 / 12)
    # |error| of the 12 glass returns: 6 x 0.03, 2 x 0.005, 4 x 0 -> median (0.005 + 0.03) / 2
    assert s["glass_error_m"] == pytest.approx((0.005 + 0.03) / 2)
    assert s["other_holes"] == pytest.approx(3 / 70)
    assert s["frame_holes"] == pytest.approx(11 / 90)
    assert s["frame_error_m"] == pytest.approx(0.0)
    assert s["frame_bad"] == pytest.approx(7 / 79)  # 6 glass + 1 table of the 79 returns


def test_glass_holes_count_pixels_without_ground_truth():
    """Real GT (a painted replica) has holes of its own; a glass pixel without a return is a hole."""
    gt, tr = _frame()
    gt[2, 2:7] = 0.0  # 5 glass pixels without GT
    raw = np.where(tr, 0.0, gt)
    raw[3:6, 2:7] = 0.9  # 15 glass returns
    s = sensor_stats(raw, gt, tr)
    assert s["glass_holes"] == pytest.approx(5 / 20)
    assert s["glass_behind"] == pytest.approx(1.0) and s["glass_error_m"] == pytest.approx(0.1)


def test_no_glass_and_no_returns_give_none():
    gt, tr = _frame()
    s = sensor_stats(gt, gt, np.zeros_like(tr))
    assert s["glass_holes"] is None and s["glass_behind"] is None and s["glass_error_m"] is None
    assert s["other_holes"] == 0.0 and s["frame_bad"] == 0.0
    s = sensor_stats(np.zeros_like(gt), gt, tr)
    assert s["glass_holes"] == 1.0 and s["glass_behind"] is None and s["frame_error_m"] is None
    with pytest.raises(ValueError, match="differ"):
        sensor_stats(gt[:5], gt, tr)


def test_nan_and_inf_are_no_return():
    gt, tr = _frame()
    raw = gt.copy()
    raw[0, :5], raw[1, :5] = np.nan, np.inf
    assert sensor_stats(raw, gt, tr)["other_holes"] == pytest.approx(10 / 70)


def test_summary_and_reference_check():
    gt, tr = _frame()
    frames = []
    for holes in (4, 8, 12):
        raw = gt.copy()
        for y, x in np.argwhere(tr)[:holes]:
            raw[y, x] = 0.0
        for y, x in np.argwhere(tr)[holes:]:
            raw[y, x] = 0.83
        frames.append(sensor_stats(raw, gt, tr))
    summary = summarize(frames + [{"glass_holes": None}])
    assert summary["glass_holes"] == {"median": 0.4, "min": 0.2, "max": 0.6, "n": 3}
    rows = {r["statistic"]: r for r in REAL_D435.check(summary)}
    assert rows["glass_holes"]["passed"] is True  # 0.40 in [0.29, 0.77]
    assert rows["glass_behind"]["passed"] is False  # 1.0 > 0.89
    assert rows["glass_error_m"]["passed"] is True  # 0.03 in [0.017, 0.068]
    assert rows["other_holes"]["passed"] is True
    table = format_summary({"sim": summary}, REAL_D435)
    assert table[0].startswith("| statistic | RealSense D435") and len(table) == 2 + 7
    assert "0.400 (0.200-0.600)" in "\n".join(table)


@pytest.mark.render
def test_bench_sensor_realism_renders_once_and_scores_both_models(tmp_path):
    """The bench end to end on real Cycles at a tiny size: both models scored, renders reused."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, str(root / "bench" / "bench_sensor_realism.py"), "--samples", "2", "--size", "96x72"]
    cmd += ["--render-samples", "2", "--out", str(tmp_path), "--no-snapshot", "--set", "sensor_depth.stereo.samples=4"]
    first = subprocess.run(cmd, capture_output=True, text=True, cwd=root, timeout=600)
    assert first.returncode in (0, 1), first.stderr[-2000:]  # 1: a target missed on two tiny frames
    assert first.stdout.count("rendered sample") == 2
    rows = {line.split("|")[1].strip(): line for line in first.stdout.splitlines() if line.startswith("| glass_")}
    assert set(rows) == {"glass_holes", "glass_behind", "glass_error_m"}
    assert "| statistic | RealSense D435" in first.stdout and "| rule | stereo |" in first.stdout
    assert "rule (the recipe ships it):" in first.stdout and "stereo:" in first.stdout
    again = subprocess.run(cmd + ["--models", "rule"], capture_output=True, text=True, cwd=root, timeout=600)
    assert again.returncode in (0, 1) and "rendered sample" not in again.stdout  # the cached renders
    assert (
        rows["glass_holes"].split("|")[3]
        == next(line for line in again.stdout.splitlines() if line.startswith("| glass_holes")).split("|")[3]
    )  # the rule column is the same from the cache
