"""`opacify export DIR --format cleargrasp OUT`: ClearGrasp's synthetic-dataset layout (Sajjan et al., ICRA 2020).

Follows the per-object folders of the ClearGrasp synthetic release (``cleargrasp-dataset-train/<object>/``)
as ClearGrasp's loaders (``Shreeyak/cleargrasp``, ``api/utils.py`` ``exr_loader`` and the
``pytorch_networks/*/dataloader.py`` files) read them; OUT plays the role of one such folder:

    OUT/rgb-imgs/{i:09d}-rgb.jpg                          8-bit RGB (JPEG q95; rgb="png" for lossless PNG)
    OUT/depth-imgs-rectified/{i:09d}-depth-rectified.exr  z-depth in metres, channels R=G=B, 0 = no surface
    OUT/camera-normals/{i:09d}-cameraNormals.exr          unit normals, channels R,G,B = x,y,z in ClearGrasp's
                                                          camera frame (x right, y up, z towards the camera)
    OUT/camera-normals/rgb-visualizations/{i:09d}-cameraNormals.png   (n + 1) / 2 * 255
    OUT/segmentation-masks/{i:09d}-segmentation-mask.png  instance ids of the transparent objects, 0 elsewhere
    OUT/json-files/{i:09d}-masks.json                     camera (fov, pose), image size, objects by mask value

``i`` counts samples in dataset order from 0. The json's field of view and image size are those of
the stored images, as in the ClearGrasp release and as LIDF (``NVlabs/implicit_depth``) turns them
into K; TransCG's ClearGrasp reader instead takes that K as 1280x720's (see docs/depth-completion.md,
with the other deviations).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.target import Target
from generator.export.folder import prepare_folder
from generator.export.transcg import decode_sample, transparent_object_mask
from generator.image_codecs import decode_png, encode_png, write_exr
from generator.scene.view.camera import to_blender_camera

LAYOUT_VERSION = "ClearGrasp synthetic dataset v1.0 (cleargrasp-dataset-train/<object>/ folders)"
REQUIRED = ("transparent.png", "depth.exr", "normal.exr", "mask_obj.png", "mask_tr.png", "meta.json")
FOLDERS = (
    "rgb-imgs",
    "depth-imgs-rectified",
    "camera-normals",
    "camera-normals/rgb-visualizations",
    "segmentation-masks",
    "json-files",
)
# OpenCV camera (x right, y down, z forward) -> ClearGrasp/Blender camera (x right, y up, z backward)
OPENCV_TO_CLEARGRASP = np.diag([1.0, -1.0, -1.0])


def cleargrasp_normals(normal_cv: np.ndarray) -> np.ndarray:
    """OpenCV camera-frame normals -> ClearGrasp camera frame (camera-facing surfaces get +z)."""
    return (np.asarray(normal_cv, np.float32) @ OPENCV_TO_CLEARGRASP.T).astype(np.float32)


def _quaternion_wxyz(R: np.ndarray) -> list[float]:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Blender's order)."""
    m = np.asarray(R, float)
    w = math.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    return [w, x, y, z]


def _pose(matrix: np.ndarray) -> dict:
    M = np.asarray(matrix, float)
    return {
        "matrix_4x4": M.tolist(),
        "location": M[:3, 3].tolist(),
        "rotation": {"quaternion": _quaternion_wxyz(M[:3, :3])},
    }


def masks_json(meta: dict) -> dict:
    """The json-files entry: camera field of view and world pose (Blender camera axes), image size,
    and each transparent object keyed by its value in the segmentation mask."""
    K, w, h = np.asarray(meta["K"], float), meta["width"], meta["height"]
    cam_blender = to_blender_camera(np.asarray(meta["cam_to_world"], float))
    objects = {
        str(o["id"]): {
            "object_name": o["name"],
            "category": o["category"],
            "world_pose": _pose(o["object_to_world"]),
            "mesh": o["mesh"],
        }
        for o in meta["objects"]
        if o["transparent"]
    }
    return {
        "camera": {
            "world_pose": _pose(cam_blender),
            "field_of_view": {
                "x_axis_rads": 2 * math.atan(w / (2 * K[0, 0])),
                "y_axis_rads": 2 * math.atan(h / (2 * K[1, 1])),
            },
        },
        "image": {"width_px": w, "height_px": h},
        "variants": {"masks_and_poses_by_pixel_value": objects},
        "opacify": {
            "key": meta["key"],
            "K": K.tolist(),
            "cam_to_world_opencv": meta["cam_to_world"],
            "depth": "z-depth in metres (rectified), 0 = no surface",
            "normals": "camera frame x right, y up, z towards the camera",
        },
    }


def export_cleargrasp(
    root: str | Path | Target,
    out: Path,
    progress: Callable[[dict], None] | None = None,
    *,
    rgb: str = "jpg",
    mask: str = "object",
    overwrite: bool = False,
    **_ignored,
) -> dict:
    """Write the dataset at `root` in ClearGrasp's synthetic layout under `out`; returns a summary."""
    if rgb not in ("jpg", "png"):
        raise ValueError(f"rgb {rgb!r}: allowed 'jpg', 'png'")
    root, out = Target.of(root), Path(out)  # a dataset folder or an fsspec URL; OUT a local folder
    manifest = read_manifest(root)
    prepare_folder(out, overwrite, source=root, format="cleargrasp")
    for sub in FOLDERS:
        (out / sub).mkdir(parents=True, exist_ok=True)
    if progress:
        progress({"event": "start", "planned": manifest["samples"], "done": 0})
    keys = []
    for i, sample in enumerate(read_samples(root)):
        s = decode_sample(sample, REQUIRED)
        meta, stem = s["meta"], f"{i:09d}"
        image = decode_png(sample["transparent.png"])
        if rgb == "jpg":
            ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 95])
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            (out / "rgb-imgs" / f"{stem}-rgb.jpg").write_bytes(buf.tobytes())
        else:
            (out / "rgb-imgs" / f"{stem}-rgb.png").write_bytes(sample["transparent.png"])
        depth = s["depth"].astype(np.float32)
        write_exr(out / "depth-imgs-rectified" / f"{stem}-depth-rectified.exr", {"R": depth, "G": depth, "B": depth})
        n = cleargrasp_normals(s["normal"])
        write_exr(out / "camera-normals" / f"{stem}-cameraNormals.exr", {c: n[..., k] for k, c in enumerate("RGB")})
        viz = np.where((np.abs(n).sum(-1) > 0)[..., None], np.rint((n + 1) / 2 * 255), 0).astype(np.uint8)
        (out / "camera-normals" / "rgb-visualizations" / f"{stem}-cameraNormals.png").write_bytes(encode_png(viz))
        seg = np.where(transparent_object_mask(s["mask_obj"], s["mask_tr"], meta, mask), s["mask_obj"], 0)
        seg = seg.astype(np.uint8 if seg.max(initial=0) < 256 else np.uint16)
        (out / "segmentation-masks" / f"{stem}-segmentation-mask.png").write_bytes(encode_png(seg))
        (out / "json-files" / f"{stem}-masks.json").write_text(json.dumps(masks_json(meta), indent=1))
        keys.append(s["key"])
        if progress:
            progress({"event": "sample", "key": s["key"]})
    if not keys:
        raise ValueError(f"{root} holds no samples to export")
    (out / "opacify-export.json").write_text(
        json.dumps(
            {
                "format": "cleargrasp",
                "layout": LAYOUT_VERSION,
                "source": root.source,
                "keys": keys,
                "rgb": rgb,
                "mask": mask,
            },
            indent=1,
        )
    )
    return {"format": "cleargrasp", "out": str(out), "samples": len(keys)}
