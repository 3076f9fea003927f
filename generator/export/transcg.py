"""`opacify export DIR --format transcg OUT`: the TransCG folder layout (Fang et al., RA-L 2022).

Follows the layout of the TransCG release as its official loader (``Galaxies99/TransCG``,
``datasets/transcg.py``) reads it:

    OUT/metadata.json                          {total_scenes, perspective_num, camera_num, train, test,
                                                train_samples, test_samples}
    OUT/camera_intrinsics/1-camIntrinsics-D435.npy  3x3 float64 K of camera 1 (TransCG: RealSense D435),
                                                expressed for a 1280x720 image (see transcg_intrinsics)
    OUT/camera_intrinsics/2-camIntrinsics-L515.npy  camera 2 (TransCG: L515); the same K (no camera-2 views)
    (also camIntrinsics-D435.npy / camIntrinsics-L515.npy, the names of TransCG's first release)
    OUT/scene{N}/metadata.json                 {type, split, D435_valid_perspective_list,
                                                L515_valid_perspective_list, object_list}
    OUT/scene{N}/{view}/rgb1.png               8-bit RGB (the transparent render)
    OUT/scene{N}/{view}/depth1.png             uint16 mm raw sensor depth, 0 = invalid
    OUT/scene{N}/{view}/depth1-gt.png          uint16 mm ground-truth depth, 0 = no surface
    OUT/scene{N}/{view}/depth1-gt-mask.png     uint8 0/255 transparent-object mask
    OUT/scene{N}/{view}/pose/{id}.npy          4x4 object-to-camera (OpenCV) pose of each object

Scenes are numbered 1..N densely (the loader opens scene1..scene{total_scenes}); views keep the
dataset's 0-based view index. Deviations are listed in docs/depth-completion.md.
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
from generator.image_codecs import decode_png, encode_png, read_exr_bytes
from generator.labels.sensor_depth import sensor_rng, simulate_raw_depth
from generator.recipe import SensorDepth
from generator.scene.view.camera import resized_K

INTRINSICS_FILES = (
    "1-camIntrinsics-D435.npy",
    "2-camIntrinsics-L515.npy",
    "camIntrinsics-D435.npy",
    "camIntrinsics-L515.npy",
)


# TransCG's loader takes the stored K to belong to a 1280x720 image (its D435 frames) whatever the
# size of the PNGs, and rescales it to its working size (utils/functions.py get_xyz, original_size).
TRANSCG_SIZE = (1280, 720)

LAYOUT_VERSION = "TransCG v1 release layout (Galaxies99/TransCG README + datasets/transcg.py loader)"
REQUIRED = ("transparent.png", "depth.exr", "mask_obj.png", "mask_tr.png", "meta.json")


def decode_sample(sample: dict, required=REQUIRED) -> dict:
    """Raw webdataset sample -> arrays (rgb bytes kept as is) and parsed meta; checks members."""
    missing = [m for m in required if m not in sample]
    if missing:
        raise ValueError(
            f"sample {sample.get('__key__')} lacks {missing}: the export needs {list(required)} "
            "(render with those outputs)"
        )
    out = {"key": sample["__key__"], "meta": json.loads(sample["meta.json"]), "raw": sample}
    if "depth.exr" in sample:
        out["depth"] = read_exr_bytes(sample["depth.exr"])["Z"]
    for name in ("mask_obj", "mask_tr"):
        if f"{name}.png" in sample:
            out[name] = decode_png(sample[f"{name}.png"])
    if "normal.exr" in sample:
        n = read_exr_bytes(sample["normal.exr"])
        out["normal"] = np.stack([n[c] for c in "XYZ"], axis=-1)
    if "depth_raw.png" in sample:
        raw = decode_png(sample["depth_raw.png"])
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise ValueError(
                f"sample {out['key']}: depth_raw.png must be a uint16 HxW PNG, got {raw.dtype} {raw.shape}"
            )
        out["depth_raw"] = raw
    return out


def metres_to_mm(depth: np.ndarray) -> np.ndarray:
    """float metres -> uint16 millimetres (rounded; 0 and non-finite -> 0; clipped at 65.535 m)."""
    d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(np.where(d > 0, d, 0.0) * 1000.0), 0, 65535).astype(np.uint16)


def transparent_object_mask(mask_obj: np.ndarray, mask_tr: np.ndarray, meta: dict, mode: str = "object") -> np.ndarray:
    """bool HxW: ``object`` = the full visible extent of every transparent object (caps and labels
    included, as TransCG's mask of the rendered object models); ``region`` = M_tr (transparent
    first surface only)."""
    if mode == "region":
        return np.asarray(mask_tr) > 0
    if mode != "object":
        raise ValueError(f"mask {mode!r}: allowed 'object', 'region'")
    ids = [o["id"] for o in meta["objects"] if o["transparent"]]
    return np.isin(mask_obj, ids)


def object_to_camera(meta: dict, obj: dict) -> np.ndarray:
    return np.linalg.inv(np.asarray(meta["cam_to_world"], float)) @ np.asarray(obj["object_to_world"], float)


def transcg_intrinsics(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """K of a ``width`` x ``height`` image -> the K TransCG's loader expects: the same camera expressed
    for 1280x720 (fx, cx scaled by 1280 / width; fy, cy by 720 / height), which the loader scales
    back to its working size. Linear scaling, as the loader's, so a working size equal to the
    rendered size gives back ``K`` exactly."""
    return resized_K(K, (width, height), TRANSCG_SIZE)


def raw_depth_mm(s: dict, settings: SensorDepth | None) -> tuple[np.ndarray, str]:
    """The sample's raw depth (uint16 mm) and where it came from."""
    if "depth_raw" in s:
        return s["depth_raw"], "depth_raw.png"
    meta = s["meta"]
    raw = simulate_raw_depth(
        s["depth"],
        None,
        s["mask_obj"],
        s["mask_tr"],
        meta["objects"],
        np.asarray(meta["K"]),
        sensor_rng(meta["seed"], meta["index"]),
        settings,
    )
    return raw, "rule model from GT depth (no behind-glass depth: transparent regions -> 0)"


def _write_png(path: Path, array: np.ndarray) -> None:
    path.write_bytes(encode_png(array))


def export_transcg(
    root: str | Path | Target,
    out: Path,
    progress: Callable[[dict], None] | None = None,
    *,
    sensor: SensorDepth | None = None,
    mask: str = "object",
    overwrite: bool = False,
    **_ignored,
) -> dict:
    """Write the dataset at `root` in the TransCG layout under `out`; returns a summary dict.

    sensor: the rule-model settings used when a sample has no ``depth_raw.png`` (default
    ``SensorDepth()``: RealSense D435 profile). mask: ``object`` or ``region`` (see
    :func:`transparent_object_mask`).
    """
    root, out = Target.of(root), Path(out)  # a dataset folder or an fsspec URL; OUT a local folder
    manifest = read_manifest(root)
    prepare_folder(out, overwrite, source=root, format="transcg")
    split = manifest["recipe"].get("split", "train")
    if progress:
        progress({"event": "start", "planned": manifest["samples"], "done": 0})
    scenes: dict[int, int] = {}  # dataset scene_index -> TransCG scene number (1-based, dense)
    views: dict[int, list[int]] = {}
    objects: dict[int, list] = {}
    keys: dict[int, dict] = {}
    Ks, sources, sizes = [], set(), set()
    for sample in read_samples(root):
        s = decode_sample(sample)
        meta = s["meta"]
        number = scenes.setdefault(meta["scene_index"], len(scenes) + 1)
        view = int(meta["view_index"])
        folder = inside(out, f"scene{number}", str(view))
        (folder / "pose").mkdir(parents=True, exist_ok=True)
        (folder / "rgb1.png").write_bytes(sample["transparent.png"])
        raw, source = raw_depth_mm(s, sensor)
        sources.add(source)
        _write_png(folder / "depth1.png", raw)
        _write_png(folder / "depth1-gt.png", metres_to_mm(s["depth"]))
        m = transparent_object_mask(s["mask_obj"], s["mask_tr"], meta, mask)
        _write_png(folder / "depth1-gt-mask.png", (m * 255).astype(np.uint8))
        for o in meta["objects"]:
            np.save(inside(folder / "pose", f"{o['id']}.npy"), object_to_camera(meta, o))
        K = transcg_intrinsics(meta["K"], meta["width"], meta["height"])
        Ks.append(K)
        sizes.add((meta["width"], meta["height"]))
        np.save(folder / "camIntrinsics.npy", K)  # Opacify extra: this view's K (focal may vary per sample)
        views.setdefault(number, []).append(view)
        objects[number] = [
            {"id": o["id"], "name": o["name"], "category": o["category"], "transparent": o["transparent"]}
            for o in meta["objects"]
        ]
        keys.setdefault(number, {})[str(view)] = s["key"]
        if progress:
            progress({"event": "sample", "key": s["key"]})
    if not Ks:
        raise ValueError(f"{root} holds no samples to export")
    uniform = all(np.allclose(K, Ks[0]) for K in Ks)
    (out / "camera_intrinsics").mkdir(exist_ok=True)
    # TransCG's loader (datasets/transcg.py) reads 1-camIntrinsics-D435.npy / 2-camIntrinsics-L515.npy;
    # its first release read camIntrinsics-D435.npy / camIntrinsics-L515.npy: write both.
    for name in INTRINSICS_FILES:
        np.save(out / "camera_intrinsics" / name, Ks[0])
    inverse = {v: k for k, v in scenes.items()}
    for number, vs in views.items():
        scene_meta = {
            "type": "cluttered",
            "split": split,
            "D435_valid_perspective_list": sorted(vs),
            "L515_valid_perspective_list": [],
            "object_list": [o["id"] for o in objects[number]],
            "opacify": {"scene_index": inverse[number], "keys": keys[number], "objects": objects[number]},
        }
        (out / f"scene{number}" / "metadata.json").write_text(json.dumps(scene_meta, indent=1))
    ids = sorted(views)
    total = sum(len(v) for v in views.values())
    top = {
        "total_scenes": len(ids),
        "perspective_num": max(len(v) for v in views.values()),
        "camera_num": 2,
        "train": ids if split == "train" else [],
        "test": ids if split == "test" else [],
        "train_samples": total if split == "train" else 0,
        "test_samples": total if split == "test" else 0,
        "opacify": {
            "layout": LAYOUT_VERSION,
            "source": root.source,
            "split": split,
            "depth_unit": "millimetre (uint16), 0 = invalid",
            "raw_depth": sorted(sources),
            "mask": mask,
            "intrinsics_uniform": uniform,
            "intrinsics_for_size": list(TRANSCG_SIZE),
            "image_sizes": sorted(list(size) for size in sizes),
            "camera_convention": "OpenCV (x right, y down, z forward)",
            "sensor": (sensor or SensorDepth()).model_dump(mode="json"),
        },
    }
    if split not in ("train", "test"):
        top[split], top[f"{split}_samples"] = ids, total
    (out / "metadata.json").write_text(json.dumps(top, indent=1))
    return {
        "format": "transcg",
        "out": str(out),
        "scenes": len(ids),
        "samples": total,
        "intrinsics_uniform": uniform,
        "raw_depth": sorted(sources),
    }
