"""Image statistics (generator.report.image_stats) on arrays with known answers, and their section in
`opacify report` on the tiny dataset (synthetic; rendered in the render tier)."""

from __future__ import annotations

import numpy as np
import pytest

from generator.report import html as report
from generator.report import image_stats as S


def known_image() -> np.ndarray:
    """10x10 mid-grey with, in row-major order: 7 white, 3 at 254, 5 red at 255, 5 crushed, 1 near-black."""
    img = np.full((100, 3), 128, np.uint8)
    img[0:7] = 255
    img[7:10] = 254
    img[10:15] = (255, 0, 0)
    img[15:19] = 0
    img[19] = 2
    img[20] = (3, 0, 0)  # one channel above CRUSH_LEVEL: not crushed
    return img.reshape(10, 10, 3)


def test_clipping_and_crushed_shares():
    s = S.image_stats(known_image())
    assert s["clipped_white"] == pytest.approx(0.10)
    assert s["clipped_any"] == pytest.approx(0.15)
    assert s["crushed_black"] == pytest.approx(0.05)
    assert (s["at_255_r"], s["at_255_g"], s["at_255_b"]) == pytest.approx((0.12, 0.07, 0.07))
    for key in ("clipped_glass", "glass_coverage", "object_coverage", "objects_in_frame"):
        assert s[key] is None  # no masks given


def test_glass_share_and_coverage():
    mask_tr = np.zeros(100, np.uint8)
    mask_tr[5:25] = 1  # 20 glass pixels: 2 white, 3 at 254, 5 red clipped, 10 not clipped
    s = S.image_stats(known_image(), mask_tr.reshape(10, 10))
    assert s["glass_coverage"] == pytest.approx(0.20)
    assert s["clipped_glass"] == pytest.approx(10 / 20)
    none = S.image_stats(known_image(), np.zeros((10, 10), bool))
    assert none["glass_coverage"] == 0.0 and none["clipped_glass"] is None


def test_object_coverage_leaves_out_table_and_plate():
    meta = {
        "objects": [
            {"id": 1, "category": "table"},
            {"id": 2, "category": "marker_plate"},
            {"id": 3, "category": "bottle"},
            {"id": 4, "category": "box"},
            {"id": 5, "category": "cup"},  # out of frame
        ]
    }
    ids = np.zeros(100, np.uint16)
    ids[:50], ids[50:60], ids[60:70], ids[70:75] = 1, 2, 3, 4
    s = S.image_stats(known_image(), None, ids.reshape(10, 10), S.scenery_ids(meta))
    assert S.scenery_ids(meta) == [1, 2]
    assert s["object_coverage"] == pytest.approx(0.15) and s["objects_in_frame"] == 2
    everything = S.image_stats(known_image(), None, ids.reshape(10, 10))
    assert everything["object_coverage"] == pytest.approx(0.75) and everything["objects_in_frame"] == 4


def test_mean_luma_and_histogram():
    red = np.zeros((4, 5, 3), np.uint8)
    red[..., 0] = 255
    assert S.image_stats(red)["mean_luma"] == pytest.approx(0.2126)
    grey = np.full((4, 5, 3), 128, np.uint8)
    assert S.image_stats(grey)["mean_luma"] == pytest.approx(128 / 255)
    counts = S.luma_histogram(known_image())
    assert counts.shape == (256,) and counts.sum() == 100
    assert counts[255] == 7 and counts[254] == 3 and counts[0] == 4 and counts[2] == 1 and counts[54] == 5


def test_bad_input_names_the_array():
    with pytest.raises(ValueError, match=r"rgb8 must be an \(H, W, 3\) uint8 image, not float32"):
        S.image_stats(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match=r"mask_tr is \(4, 5\), the image \(4, 4\)"):
        S.image_stats(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5), np.uint8))


def test_summarize_median_p95_and_missing_values():
    rows = [{"clipped_white": v / 20, "clipped_glass": None if v % 2 else v / 20} for v in range(21)]
    out = S.summarize(rows)
    assert out["clipped_white"] == {"median": pytest.approx(0.5), "p95": pytest.approx(0.95), "n": 21}
    evens = np.arange(0, 21, 2) / 20
    assert out["clipped_glass"]["n"] == 11 and out["clipped_glass"]["median"] == pytest.approx(np.median(evens))
    assert out["clipped_glass"]["p95"] == pytest.approx(np.percentile(evens, 95))
    assert S.summarize([{"glass_coverage": None}])["glass_coverage"] == {"median": None, "p95": None, "n": 0}
    assert list(S.summarize([{"ev": 1.0, "clipped_any": 0.0}])) == ["clipped_any", "ev"]  # STATISTICS first


def test_checks_hold_the_camera_image_targets():
    summary = S.summarize([{"clipped_white": 0.005, "clipped_any": 0.2, "glass_coverage": 0.03}])
    rows = {(r["statistic"], r["aggregate"]): r for r in S.check(summary, "quickstart")}
    assert rows["clipped_white", "median"]["passed"] is True and rows["clipped_white", "p95"]["passed"] is True
    assert rows["clipped_any", "median"]["passed"] is False
    assert rows["clipped_glass", "median"]["passed"] is None  # no data
    assert rows["glass_coverage", "median"]["passed"] is False
    other = {(r["statistic"], r["aggregate"]): r for r in S.check(summary, "marker_plate")}
    assert other["glass_coverage", "median"]["applies"] is False and other["glass_coverage", "median"]["passed"] is None
    lines = S.format_checks(S.check(summary, "marker_plate"))
    assert "clipped_any median 20.00 % (target < 5 %) FAIL" in lines
    assert (
        "glass_coverage median 3.00 % (target >= 5 %) (required of quickstart, tabletop, depth_completion) n/a" in lines
    )


def test_exposure_of_reads_imaging_exposure():
    assert S.exposure_of({}) == {} and S.exposure_of({"imaging": {"tone": "standard"}}) == {}
    meta = {"imaging": {"exposure": {"ev": 1.25, "ev_metered": 1.5, "ev_offset": -0.25, "scale": 2.38, "auto": True}}}
    assert S.exposure_of(meta) == {"ev_metered": 1.5, "ev_offset": -0.25, "ev": 1.25}


def expected_stats(sample: dict) -> dict:
    """The statistics of one decoded sample, computed here from their definitions."""
    rgb, glass, ids = sample["transparent"], sample["mask_tr"] > 0, sample["mask_obj"]
    scenery = [o["id"] for o in sample["meta"]["objects"] if o["category"] in ("table", "marker_plate")]
    objects = (ids > 0) & ~np.isin(ids, scenery)
    return {
        "clipped_white": (rgb >= 254).all(-1).mean(),
        "clipped_any": (rgb >= 254).any(-1).mean(),
        "clipped_glass": (rgb >= 254).any(-1)[glass].mean() if glass.any() else None,
        "crushed_black": (rgb <= 2).all(-1).mean(),
        "glass_coverage": glass.mean(),
        "object_coverage": objects.mean(),
        "objects_in_frame": len(set(ids[objects].tolist())),
    }


def test_report_shows_image_statistics(tiny_dataset, tmp_path, capsys):
    from generator.cli import main

    _, folder, decoded = tiny_dataset
    out = tmp_path / "report.html"
    assert main(["report", str(folder), "--out", str(out)]) == 0
    assert "clipped_white median" in capsys.readouterr().err  # the CLI prints the image targets
    stats = report.collect(folder)
    expected = [expected_stats(s) for s in decoded]
    for got, want in zip(stats["image_stats"], expected, strict=True):
        assert {k: got[k] for k in want} == pytest.approx(want)
    assert any(e["objects_in_frame"] > 0 for e in expected)
    median = float(np.median([e["clipped_any"] for e in expected]))
    assert stats["image_summary"]["clipped_any"]["median"] == pytest.approx(median)
    assert stats["luma_histogram"].sum() == sum(s["transparent"].shape[0] * s["transparent"].shape[1] for s in decoded)
    page = out.read_text()
    section = page.split("<h2>Image statistics</h2>", 1)[1].split("<h2>", 1)[0]
    assert f"<td>clipped_any</td><td>{len(decoded)}</td><td>{100 * median:.2f} %</td>" in section
    assert "median &lt; 5 %" in section and 'alt="luma histogram"' in section
    assert section.count("<tr>") == len(stats["image_summary"]) + 1 + len(decoded) + 1  # two tables with headers


def test_report_shows_recorded_exposure(synthetic):
    _, folder, decoded = synthetic
    stats = report.collect(folder)
    stats["exposures"] = [{"ev_metered": 1.5 - i, "ev_offset": -0.25, "ev": 1.25 - i} for i in range(len(decoded))]
    section = report._image_section(stats)
    assert "<th>ev_metered</th><th>ev_offset</th><th>ev</th>" in section
    assert "<td>+1.50</td><td>-0.25</td><td>+1.25</td>" in section and "<td>+0.25</td>" in section
    stats["exposures"] = [{} for _ in decoded]
    assert "<th>ev</th>" not in report._image_section(stats)  # nothing recorded: no EV columns
