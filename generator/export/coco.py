"""`opacify export DIR --format coco OUT`: COCO instance segmentation (what BlenderProc writes and
detectron2, mmdetection, FiftyOne and pycocotools read).

    OUT/annotations/instances_{split}.json   images, annotations, categories
    OUT/images/{split}/{key}_transparent.png the transparent render (8-bit sRGB, as in the dataset)
    OUT/images/{split}/{key}_opaque.png      with images="opaque" or "both": the metallic twin

One annotation per visible instance of an annotated category in each image (`images="both"`: the pair
as two images with the same annotations). COCO's fields, as pycocotools reads them:

- `segmentation`: the **visible** mask (`mask_obj == id`) as uncompressed RLE, `{"size": [h, w],
  "counts": [...]}`: column-major run lengths starting with a run of 0s (pycocotools' frPyObjects;
  detectron2 and mmdetection read it); `area` its pixel count; `bbox` [x, y, w, h] its extent in
  pixels (pycocotools' toBbox); `iscrowd` 0.
- The contents of a vessel (liquids, pills, beans, pebbles, spoons; `mask_content.png`) are
  instances of their own, where the dataset has them; the vessel keeps its full extent, as in
  `mask_obj`.

What COCO has no field for sits under `opacify` (images: key, K, cam_to_world, which render;
annotations: `object_id` (the dataset's id), `name`, `transparent`, `material_class`,
`transparent_segmentation` (the part of the visible mask that is transparent material, `mask_tr`
within it, RLE), `amodal_segmentation` and `amodal_bbox` (the whole silhouette, occluded parts
included, from the per-object passes where the dataset rendered them, `outputs: per_object`),
`depth_m` (median z-depth of its visible pixels), `pose` (object-to-camera 4x4, OpenCV camera,
metres), `inside` (the annotation id of its vessel, for contents) and `reaches_out` (a content,
e.g. a spoon, that sticks out of its vessel: seen partly outside the vessel's mask)).

Categories: one fixed list for every Opacify dataset (`CATEGORIES`: the vessel kinds, user meshes,
the distractor primitives, the containers, the liquids and solid contents), so datasets merge; ids
1..N in that order. The table, the marker plate and the room are scenery, never annotated.
`category_map` ({name: id}) replaces the list: only the names it gives are annotated, ids as given;
two names on one id are refused.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from generator.dataset.integrity import inside
from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.target import Target
from generator.export.folder import prepare_folder
from generator.image_codecs import decode_png, read_exr_bytes
from generator.labels.per_object import channel_name
from generator.recipe import CONTENT_KINDS, PRIMITIVES, VESSEL_KINDS

IMAGES = ("transparent", "opaque", "both")
SCENERY = ("table", "marker_plate", "room")  # never instances
SUPERCATEGORIES = {
    **{k: "vessel" for k in (*VESSEL_KINDS, "user")},
    **{k: "distractor" for k in PRIMITIVES},
    "container": "container",
    **{k: "content" for k in ("liquid", *CONTENT_KINDS)},
}
CATEGORIES = tuple(SUPERCATEGORIES)  # ids 1..N; trays, bins and boxes are all category "container"


def check_category_map(category_map: dict | None) -> dict[str, int]:
    """{name: id} of the annotated categories: the fixed list, or `category_map` checked."""
    if category_map is None:
        return {name: i + 1 for i, name in enumerate(CATEGORIES)}
    if not isinstance(category_map, dict) or not category_map:
        raise ValueError(f"category map: a mapping of category names to ids expected, got {category_map!r}")
    by_id: dict[int, str] = {}
    for name, cid in category_map.items():
        if not isinstance(name, str) or name in SCENERY:
            raise ValueError(f"category map: {name!r} is not an object category; allowed: {', '.join(CATEGORIES)}")
        if not isinstance(cid, int) or isinstance(cid, bool) or cid < 1:
            raise ValueError(f"category map: {name!r}: id {cid!r} is not a positive integer")
        if cid in by_id:
            raise ValueError(f"category map: {by_id[cid]!r} and {name!r} both map to id {cid}; one id per category")
        by_id[cid] = name
    return dict(category_map)


def rle(mask: np.ndarray) -> dict:
    """A boolean mask as COCO's uncompressed RLE (column-major runs, the first one of 0s)."""
    flat = np.asarray(mask, bool).ravel(order="F")
    edges = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    counts = np.diff(np.concatenate([[0], edges, [flat.size]])).tolist()
    return {"size": list(mask.shape[:2]), "counts": ([0] if flat.size and flat[0] else []) + counts}


def bbox(mask: np.ndarray) -> list[float]:
    """[x, y, w, h] of a mask's pixels, as pycocotools' toBbox gives it ([0, 0, 0, 0] when empty)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return [0.0, 0.0, 0.0, 0.0]
    return [float(cols[0]), float(rows[0]), float(cols[-1] - cols[0] + 1), float(rows[-1] - rows[0] + 1)]


def checked_instance_export(root: Target, fmt: str, images: str, min_visible_px, category_map):
    """(categories, manifest, image variants) of an instance export (COCO, YOLO) of `root`, or
    ValueError naming the bad option or the missing members."""
    if images not in IMAGES:
        raise ValueError(f"images {images!r}: allowed {', '.join(IMAGES)}")
    if not isinstance(min_visible_px, int) or min_visible_px < 1:
        raise ValueError(f"min_visible_px {min_visible_px!r}: an integer >= 1")
    categories = check_category_map(category_map)
    manifest = read_manifest(root)
    variants = ("transparent", "opaque") if images == "both" else (images,)
    needed = ["mask_obj.png", "meta.json", *(f"{v}.png" for v in variants)]
    missing = [m for m in needed if m not in manifest["members"]]
    if missing:
        raise ValueError(
            f"{root} has no {', '.join(missing)} (members: {', '.join(manifest['members'])}); "
            f"a {fmt} export needs the instance masks and the images it exports"
        )
    return categories, manifest, variants


def export_coco(
    root: str | Path | Target,
    out: Path,
    progress: Callable[[dict], None] | None = None,
    *,
    overwrite: bool = False,
    images: str = "transparent",
    min_visible_px: int = 1,
    category_map: dict | None = None,
) -> dict:
    """Write dataset `root` as COCO instance segmentation under `out`; returns a summary."""
    root, out = Target.of(root), Path(out)  # a dataset folder or an fsspec URL; OUT a local folder
    categories, manifest, variants = checked_instance_export(root, "COCO", images, min_visible_px, category_map)
    split = manifest["recipe"].get("split", "train")
    prepare_folder(out, overwrite, source=root, format="coco")
    image_dir = out / "images" / split
    image_dir.mkdir(parents=True)
    if progress:
        progress({"event": "start", "planned": manifest["samples"], "done": 0})
    doc = {"images": [], "annotations": [], "categories": _categories(categories)}
    for sample in read_samples(root):
        instances = _instances(sample, categories, min_visible_px)
        for variant in variants:
            image_id = len(doc["images"]) + 1
            name = f"{sample['__key__']}_{variant}.png"
            inside(image_dir, name).write_bytes(sample[f"{variant}.png"])
            meta = json.loads(sample["meta.json"])
            doc["images"].append(
                {
                    "id": image_id,
                    "file_name": name,
                    "width": meta["width"],
                    "height": meta["height"],
                    "opacify": {
                        "key": sample["__key__"],
                        "render": variant,
                        "K": meta["K"],
                        "cam_to_world": meta["cam_to_world"],
                    },
                }
            )
            first = len(doc["annotations"]) + 1
            for n, ann in enumerate(instances):
                extra = dict(ann["opacify"])
                if extra.get("inside") is not None:  # the vessel's annotation id in this image
                    extra["inside"] = first + extra["inside"]
                doc["annotations"].append({**ann, "id": first + n, "image_id": image_id, "opacify": extra})
        if progress:
            progress({"event": "sample", "key": sample["__key__"]})
    path = out / "annotations" / f"instances_{split}.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(doc))
    return {
        "format": "coco",
        "samples": manifest["samples"],
        "images": len(doc["images"]),
        "annotations": len(doc["annotations"]),
        "annotation_file": str(path),
    }


def _categories(categories: dict[str, int]) -> list[dict]:
    return [
        {"id": cid, "name": name, "supercategory": SUPERCATEGORIES.get(name, "object")}
        for name, cid in sorted(categories.items(), key=lambda item: item[1])
    ]


def visible_masks(sample: dict, categories: dict[str, int], min_visible_px: int) -> list[tuple[dict, np.ndarray]]:
    """(meta.json object, boolean visible mask) of each annotated instance of one raw sample, in
    meta.json's order: `mask_obj == id`, for contents `mask_content == id` (where the sample has it);
    scenery, categories not in `categories` and instances under `min_visible_px` pixels left out."""
    meta = json.loads(sample["meta.json"])
    ids = decode_png(sample["mask_obj.png"])
    content = decode_png(sample["mask_content.png"]) if "mask_content.png" in sample else None
    out = []
    for obj in meta["objects"]:
        if obj["category"] in SCENERY or obj["category"] not in categories:
            continue
        labels = content if obj.get("inside") is not None else ids
        if labels is None:
            continue
        visible = labels == obj["id"]
        if int(visible.sum()) >= min_visible_px:
            out.append((obj, visible))
    return out


def _instances(sample: dict, categories: dict[str, int], min_visible_px: int) -> list[dict]:
    """The annotations of one sample (ids and image ids left to the caller; `inside` as an index)."""
    meta = json.loads(sample["meta.json"])
    mask_tr = decode_png(sample["mask_tr.png"]) > 0 if "mask_tr.png" in sample else None
    depth = read_exr_bytes(sample["depth.exr"])["Z"] if "depth.exr" in sample else None
    amodal = read_exr_bytes(sample["per_object_mask.exr"]) if "per_object_mask.exr" in sample else {}
    world_to_cam = np.linalg.inv(np.asarray(meta["cam_to_world"], float))
    out, index_of = [], {}
    for obj, visible in visible_masks(sample, categories, min_visible_px):
        category, is_content = obj["category"], obj.get("inside") is not None
        extra = {
            "object_id": obj["id"],
            "name": obj["name"],
            "transparent": bool(obj["transparent"]),
            "material_class": obj["material"].get("material_class"),
            "pose": (world_to_cam @ np.asarray(obj["object_to_world"], float)).tolist(),
            "inside": index_of.get(obj.get("inside")) if is_content else None,
            "reaches_out": bool(obj.get("reaches_out")),
        }
        if mask_tr is not None:
            extra["transparent_segmentation"] = rle(visible & mask_tr)
        if channel_name(obj["id"]) in amodal:
            whole = amodal[channel_name(obj["id"])] > 0.5
            extra["amodal_segmentation"], extra["amodal_bbox"] = rle(whole), bbox(whole)
        if depth is not None:
            z = depth[visible & (depth > 0)]
            extra["depth_m"] = float(np.median(z)) if z.size else None
        index_of[obj["id"]] = len(out)
        out.append(
            {
                "category_id": categories[category],
                "segmentation": rle(visible),
                "area": int(visible.sum()),
                "bbox": bbox(visible),
                "iscrowd": 0,
                "opacify": extra,
            }
        )
    return out
