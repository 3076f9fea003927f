"""The COCO export, read by pycocotools itself: every annotation's mask equals the dataset's visible
mask exactly, COCOeval of the ground truth against itself gives AP 1.0 for segm and bbox, and the
extra keys (transparent part, amodal mask, depth, pose) agree with the dataset's own labels."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from generator.cli import main
from generator.dataset.reader import read_samples
from generator.export.coco import CATEGORIES, SCENERY, bbox, export_coco, rle


def coco_of(out: Path) -> COCO:
    (path,) = (out / "annotations").glob("instances_*.json")
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        return COCO(str(path))


def samples_by_key(root: Path) -> dict:
    return {s["__key__"]: s for s in read_samples(root)}


def check_against_the_dataset(coco: COCO, root: Path, out: Path) -> int:
    """Every annotation is exactly the dataset's visible mask of its object; returns how many."""
    from conftest import decode

    samples = {k: decode(s) for k, s in samples_by_key(root).items()}
    checked = 0
    for image in coco.dataset["images"]:
        sample = samples[image["opacify"]["key"]]
        assert (out / "images" / "train" / image["file_name"]).is_file()
        for ann in coco.loadAnns(coco.getAnnIds(imgIds=image["id"])):
            extra = ann["opacify"]
            labels = sample["mask_content"] if extra["inside"] is not None else sample["mask_obj"]
            visible = labels == extra["object_id"]
            np.testing.assert_array_equal(coco.annToMask(ann).astype(bool), visible)
            rle_ = coco.annToRLE(ann)
            assert ann["area"] == int(mask_utils.area(rle_)) == int(visible.sum())
            assert ann["bbox"] == mask_utils.toBbox(rle_).tolist()
            part = mask_utils.decode(mask_utils.frPyObjects(extra["transparent_segmentation"], *visible.shape))
            np.testing.assert_array_equal(part.astype(bool), visible & (sample["mask_tr"] > 0))
            obj = next(o for o in sample["meta"]["objects"] if o["id"] == extra["object_id"])
            assert coco.cats[ann["category_id"]]["name"] == obj["category"] not in SCENERY
            assert extra["transparent"] == obj["transparent"]
            z = sample["depth"][visible & (sample["depth"] > 0)]
            assert extra["depth_m"] == pytest.approx(float(np.median(z)))
            pose = np.linalg.inv(np.asarray(sample["meta"]["cam_to_world"])) @ np.asarray(obj["object_to_world"])
            np.testing.assert_allclose(extra["pose"], pose, atol=1e-9)
            checked += 1
    return checked


def self_ap(coco: COCO, kind: str) -> float:
    results = [{**a, "score": 1.0} for a in coco.dataset["annotations"]]
    with contextlib.redirect_stdout(io.StringIO()):
        evaluation = COCOeval(coco, coco.loadRes(results), kind)
        evaluation.evaluate()
        evaluation.accumulate()
        evaluation.summarize()
    return float(evaluation.stats[0])


def test_pycocotools_reads_the_export_exactly(tiny_dataset, tmp_path):
    _, root, _ = tiny_dataset
    out = tmp_path / "coco"
    summary = export_coco(root, out)
    coco = coco_of(out)
    assert summary["annotations"] == len(coco.dataset["annotations"]) > 0
    assert check_against_the_dataset(coco, root, out) == summary["annotations"]
    assert self_ap(coco, "segm") == 1.0 and self_ap(coco, "bbox") == 1.0
    assert [c["name"] for c in coco.dataset["categories"]] == list(CATEGORIES)


def test_the_pair_as_two_images_with_the_same_annotations(synthetic, tmp_path, capsys):
    _, root, _ = synthetic
    out = tmp_path / "both"
    assert main(["export", str(root), "--format", "coco", str(out), "--images", "both", "--min-visible-px", "50"]) == 0
    coco = coco_of(out)
    images = coco.dataset["images"]
    assert len(images) == 2 * len(samples_by_key(root))
    by_key: dict[str, list] = {}
    for image in images:
        anns = coco.loadAnns(coco.getAnnIds(imgIds=image["id"]))
        assert all(a["area"] >= 50 for a in anns)
        by_key.setdefault(image["opacify"]["key"], []).append(
            (image["opacify"]["render"], [(a["category_id"], a["segmentation"]["counts"]) for a in anns])
        )
    for pair in by_key.values():
        assert sorted(r for r, _ in pair) == ["opaque", "transparent"] and pair[0][1] == pair[1][1]
    assert self_ap(coco, "segm") == 1.0


@pytest.mark.render
def test_contents_and_amodal_masks_of_real_renders(rendered_contents, rendered_per_object, tmp_path):
    _, root, _ = rendered_contents
    out = tmp_path / "contents"
    export_coco(root, out)
    coco = coco_of(out)
    check_against_the_dataset(coco, root, out)
    contents = [a for a in coco.dataset["annotations"] if a["opacify"]["inside"] is not None]
    assert contents, "no content instance annotated"
    for ann in contents:
        vessel = coco.anns[ann["opacify"]["inside"]]
        assert vessel["image_id"] == ann["image_id"] and coco.cats[vessel["category_id"]]["supercategory"] == "vessel"
        seen_through = (coco.annToMask(ann) & coco.annToMask(vessel)).sum()  # the vessel keeps its full extent
        assert seen_through == ann["area"] or ann["opacify"]["reaches_out"], ann["opacify"]["name"]

    _, root, _ = rendered_per_object
    out = tmp_path / "amodal"
    export_coco(root, out)
    coco = coco_of(out)
    amodal = [a for a in coco.dataset["annotations"] if "amodal_segmentation" in a["opacify"]]
    assert amodal and len(amodal) == len(coco.dataset["annotations"])
    for ann in amodal:
        whole = mask_utils.decode(
            mask_utils.frPyObjects(ann["opacify"]["amodal_segmentation"], *ann["segmentation"]["size"])
        )
        visible = coco.annToMask(ann)
        assert (visible & ~whole.astype(bool)).sum() <= 0.01 * visible.sum() + 2  # visible within amodal
        assert whole.sum() >= visible.sum()


def test_rle_and_bbox_agree_with_pycocotools():
    rng = np.random.default_rng(3)
    for shape in [(1, 1), (5, 7), (48, 64)]:
        for density in (0.0, 0.3, 1.0):
            mask = rng.uniform(size=shape) < density
            ours = rle(mask)
            theirs = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
            np.testing.assert_array_equal(mask_utils.decode(mask_utils.frPyObjects(ours, *shape)), mask)
            assert bbox(mask) == mask_utils.toBbox(theirs).tolist()


def test_bad_input_names_what_is_wrong(tmp_path, capsys):
    from test_hostile_data import make_recipe

    from generator.dataset.manifest import write_manifest, write_recipe_state
    from generator.dataset.plan import shard_plans

    recipe = make_recipe()  # transparent + depth only: no instance masks
    root = tmp_path / "nomasks"
    root.mkdir()
    write_recipe_state(root, recipe)
    write_manifest(root, recipe, shard_plans(recipe))
    assert main(["export", str(root), "--format", "coco", str(tmp_path / "x")]) == 2
    assert "mask_obj.png" in capsys.readouterr().err

    categories = tmp_path / "cats.yaml"
    categories.write_text(yaml.safe_dump({"bottle": 1, "cup": 1}))
    assert main(["export", str(root), "--format", "coco", str(tmp_path / "y"), "--categories", str(categories)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "'bottle' and 'cup' both map to id 1" in err, err


def test_a_category_map_annotates_only_its_names(synthetic, tmp_path):
    _, root, _ = synthetic
    out = tmp_path / "mapped"
    export_coco(root, out, category_map={"jar": 7, "bowl": 3})
    coco = coco_of(out)
    assert sorted((c["id"], c["name"]) for c in coco.dataset["categories"]) == [(3, "bowl"), (7, "jar")]
    assert {a["category_id"] for a in coco.dataset["annotations"]} <= {3, 7}
    json.dumps(coco.dataset)
