"""The YOLO (Ultralytics segmentation) export: the layout and data.yaml Ultralytics reads, label lines
of its format, and each instance's one polygon rasterised as Ultralytics rasterises it (cv2.fillPoly
at the image size) matching the dataset's visible mask. Ultralytics' own loader is not run here: it
needs torchvision, which conflicts with this project's torch CPU build."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import decode
from test_hostile_data import make_recipe

from generator.cli import main
from generator.dataset.manifest import write_manifest, write_recipe_state
from generator.dataset.plan import shard_plans
from generator.dataset.reader import read_samples
from generator.export.coco import CATEGORIES, SCENERY
from generator.export.yolo import export_yolo, label_line, mask_polygon

MIN_PX = 200  # instances this large must come back with IoU >= 0.97


def rasterise(numbers: list[float], width: int, height: int) -> np.ndarray:
    xy = np.round(np.asarray(numbers, float).reshape(-1, 2) * [width, height]).astype(np.int32)
    canvas = np.zeros((height, width), np.uint8)
    cv2.fillPoly(canvas, [xy], 1)
    return canvas.astype(bool)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def read_data_yaml(out: Path) -> dict:
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert Path(data["path"]) == out.resolve()
    assert (Path(data["path"]) / data["train"]).is_dir() and (Path(data["path"]) / data["val"]).is_dir()
    assert list(data["names"]) == list(range(len(data["names"])))  # 0..nc-1
    return data


def check_against_the_dataset(root: Path, out: Path, names: list[str]) -> float:
    """Every label line is of Ultralytics' format and its polygon is the visible mask of its instance
    (the export ran with min_visible_px=MIN_PX); returns the smallest IoU."""
    data = read_data_yaml(out)
    assert [data["names"][i] for i in range(len(names))] == names
    images, labels = Path(data["path"]) / data["train"], out / "labels" / Path(data["train"]).name
    ious = []
    for sample in map(decode, read_samples(root)):
        meta, key = sample["meta"], sample["__key__"]
        expected = []
        for obj in meta["objects"]:
            if obj["category"] in SCENERY or obj["category"] not in names:
                continue
            mask = sample["mask_content"] if obj.get("inside") is not None else sample["mask_obj"]
            if (mask == obj["id"]).sum() >= MIN_PX:
                expected.append((names.index(obj["category"]), mask == obj["id"]))
        assert (images / f"{key}_transparent.png").is_file()
        lines = (labels / f"{key}_transparent.txt").read_text().splitlines()
        assert len(lines) == len(expected), key
        for line, (cls, visible) in zip(lines, expected, strict=True):
            numbers = line.split()
            assert int(numbers[0]) == cls and len(numbers) % 2 == 1 and len(numbers) >= 7, line[:80]
            xy = [float(v) for v in numbers[1:]]
            assert all(0.0 <= v <= 1.0 for v in xy)
            ious.append(iou(rasterise(xy, meta["width"], meta["height"]), visible))
    assert ious, "no instance exported"
    print(f"yolo: {len(ious)} instances >= {MIN_PX} px, min IoU {min(ious):.4f}")
    assert min(ious) >= 0.97
    return min(ious)


def test_layout_labels_and_polygons_match_the_masks(synthetic, tmp_path):
    _, root, _ = synthetic
    out = tmp_path / "yolo"
    summary = export_yolo(root, out, min_visible_px=MIN_PX)
    assert summary["annotations"] > 0 and summary["images"] == len(list((out / "images" / "train").glob("*.png")))
    check_against_the_dataset(root, out, list(CATEGORIES))
    assert "train and val both point at its folder" in (out / "data.yaml").read_text()


def test_a_category_map_gives_contiguous_classes(synthetic, tmp_path):
    _, root, _ = synthetic
    out = tmp_path / "mapped"
    export_yolo(root, out, category_map={"jar": 7, "bowl": 3}, min_visible_px=MIN_PX)
    assert read_data_yaml(out)["names"] == {0: "bowl", 1: "jar"}
    classes = {line.split()[0] for f in (out / "labels" / "train").glob("*.txt") for line in f.read_text().splitlines()}
    assert classes <= {"0", "1"}


def test_holes_and_components_make_one_polygon():
    yy, xx = np.mgrid[:120, :160]
    r = np.hypot(xx - 60, yy - 60)
    ring = (r <= 40) & (r >= 18)
    island = ring | (r <= 6) | ((xx - 135) ** 2 + (yy - 100) ** 2 <= 12**2)  # a dot in the hole, a blob aside
    speck = ring.copy()
    speck[5, 150] = speck[110, 5] = True  # single pixels: degenerate contours, dropped
    for mask, least in ((ring, 0.9), (island, 0.9), (speck, 0.9)):
        polygon = mask_polygon(mask)
        assert polygon is not None and polygon.ndim == 2 and polygon.shape[1] == 2
        numbers = label_line(3, polygon, 160, 120).split()
        assert numbers[0] == "3" and len(numbers) % 2 == 1 and len(numbers) >= 7
        got = rasterise([float(v) for v in numbers[1:]], 160, 120)
        assert not got[60, 60] or mask[60, 60]  # the hole stays a hole
        print(f"ring-type mask: IoU {iou(got, mask):.4f}")
        assert iou(got, mask) >= least
    assert mask_polygon(np.zeros((8, 8), bool)) is None
    one_px = np.zeros((8, 8), bool)
    one_px[3, 3] = True
    assert mask_polygon(one_px) is None  # < 3 points


def test_both_renders_with_identical_labels(synthetic, tmp_path):
    _, root, _ = synthetic
    out = tmp_path / "both"
    assert main(["export", str(root), "--format", "yolo", str(out), "--images", "both", "--min-visible-px", "50"]) == 0
    keys = {s["__key__"] for s in read_samples(root)}
    assert len(list((out / "images" / "train").glob("*.png"))) == 2 * len(keys)
    for key in keys:
        labels = [(out / "labels" / "train" / f"{key}_{r}.txt").read_text() for r in ("transparent", "opaque")]
        assert labels[0] == labels[1]
    read_data_yaml(out)


def test_bad_input_names_what_is_wrong(tmp_path, capsys):
    recipe = make_recipe()  # transparent + depth only: no instance masks
    root = tmp_path / "nomasks"
    root.mkdir()
    write_recipe_state(root, recipe)
    write_manifest(root, recipe, shard_plans(recipe))
    assert main(["export", str(root), "--format", "yolo", str(tmp_path / "x")]) == 2
    assert "mask_obj.png" in capsys.readouterr().err

    categories = tmp_path / "cats.yaml"
    categories.write_text(yaml.safe_dump({"bottle": 1, "cup": 1}))
    assert main(["export", str(root), "--format", "yolo", str(tmp_path / "y"), "--categories", str(categories)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "'bottle' and 'cup' both map to id 1" in err, err


@pytest.mark.render
def test_real_renders_with_contents(rendered_contents, tmp_path):
    _, root, _ = rendered_contents
    out = tmp_path / "contents"
    export_yolo(root, out, min_visible_px=MIN_PX)
    check_against_the_dataset(root, out, list(CATEGORIES))
