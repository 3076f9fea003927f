"""`opacify export DIR --format bop OUT`: the BOP format (bop_toolkit docs/bop_datasets_format.md).

    OUT/camera.json                          {cx, cy, fx, fy, width, height, depth_scale}
    OUT/models/obj_{obj_id:06d}.ply          object models in millimetres (object frame = meshes/*.ply)
    OUT/models/models_info.json              {obj_id: {diameter, min_x, min_y, min_z, size_x, size_y, size_z}} (mm)
    OUT/{split}/{scene_id:06d}/rgb/{im_id:06d}.png         the transparent render
    OUT/{split}/{scene_id:06d}/depth/{im_id:06d}.png       uint16, depth[mm] = value * depth_scale
    OUT/{split}/{scene_id:06d}/mask/{im_id:06d}_{gt:06d}.png        amodal mask of GT gt (0/255)
    OUT/{split}/{scene_id:06d}/mask_visib/{im_id:06d}_{gt:06d}.png  visible mask of GT gt (0/255)
    OUT/{split}/{scene_id:06d}/scene_camera.json   {im_id: {cam_K, depth_scale, cam_R_w2c, cam_t_w2c}}
    OUT/{split}/{scene_id:06d}/scene_gt.json       {im_id: [{obj_id, cam_R_m2c, cam_t_m2c (mm)}]}
    OUT/{split}/{scene_id:06d}/scene_gt_info.json  {im_id: [{bbox_obj, bbox_visib, px_count_all,
                                                   px_count_valid, px_count_visib, visib_fract}]}

Scenes are the dataset's scenes (scene_index), images their views (view_index). Every distinct mesh
file is one BOP object (obj_id 1..M in order of first appearance); the table and the marker plate
are not targets. Amodal masks come from the per-object passes when the dataset has them
(`outputs: per_object`), else from rasterizing the posed mesh's projected triangles (z-buffer free:
the silhouette); mask_visib is mask_obj == id (the renderer's visible instance mask).
BOP has no distortion model: a distorted dataset is exported with its pinhole K and a warning in
the summary (its images are the distorted ones).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from generator.codecs import decode_png, read_exr_bytes
from generator.dataset.integrity import inside
from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.scene.assets import asset_path
from generator.scene.meshes import load_ply

NOT_TARGETS = ("table", "marker_plate")
DEPTH_SCALE = 0.1  # depth PNG units of 0.1 mm: up to 6.55 m


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def rasterize_silhouette(vertices_cam: np.ndarray, faces: np.ndarray, K, distortion, w: int, h: int) -> np.ndarray:
    """Amodal mask by projecting every triangle (in front of the camera) and filling it."""
    import cv2

    from generator.scene.camera import project

    front = vertices_cam[:, 2] > 1e-4
    keep = front[faces].all(axis=1)
    mask = np.zeros((h, w), np.uint8)
    if not keep.any():
        return mask.astype(bool)
    uv = project(np.where(front[:, None], vertices_cam, 1.0), K, distortion)
    tri = np.rint(uv[faces[keep]] * 16).astype(np.int32)  # 4 fractional bits
    cv2.fillPoly(mask, list(tri), 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def _write_model(src: Path, dst: Path) -> dict:
    import trimesh

    verts, faces, _ = load_ply(src)
    mm = np.asarray(verts, np.float64) * 1000.0
    mesh = trimesh.Trimesh(mm, faces, process=False)
    mesh.export(dst, file_type="ply", encoding="ascii")
    hull = mesh.convex_hull.vertices if len(mm) > 3 else mm
    d = (
        np.sqrt(((hull[:, None] - hull[None]) ** 2).sum(-1)).max()
        if len(hull) < 4000
        else float(np.linalg.norm(mm.max(0) - mm.min(0)))
    )
    lo, hi = mm.min(0), mm.max(0)
    return {
        "diameter": float(d),
        "min_x": float(lo[0]),
        "min_y": float(lo[1]),
        "min_z": float(lo[2]),
        "size_x": float(hi[0] - lo[0]),
        "size_y": float(hi[1] - lo[1]),
        "size_z": float(hi[2] - lo[2]),
    }


def export_bop(
    root: Path, out: Path, progress=None, *, overwrite: bool = False, split: str | None = None, **_ignored
) -> dict:
    import cv2

    from generator.scene.description import Distortion

    root, out = Path(root), Path(out)
    manifest = read_manifest(root)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out} is not empty; pass --overwrite")
        shutil.rmtree(out)
    split = split or f"{manifest.get('recipe', {}).get('split', 'train')}_pbr"
    (out / "models").mkdir(parents=True, exist_ok=True)
    obj_ids: dict[str, int] = {}
    models_info: dict[str, dict] = {}
    scenes: dict[int, dict[str, dict]] = {}
    warnings, amodal_source, camera = [], set(), None
    if progress:
        progress({"event": "start", "planned": manifest.get("samples", 0), "done": 0})
    for sample in read_samples(root):
        meta = json.loads(sample["meta.json"])
        w, h, K = meta["width"], meta["height"], np.array(meta["K"], float)
        dist = Distortion(**meta.get("distortion", {"model": "none", "coeffs": []}))
        if dist.model != "none" and "distortion" not in " ".join(warnings):
            warnings.append(f"distortion {dist.model} {dist.coeffs}: BOP has no lens model; cam_K is the pinhole K")
        camera = camera or {
            "cx": K[0, 2],
            "cy": K[1, 2],
            "fx": K[0, 0],
            "fy": K[1, 1],
            "width": w,
            "height": h,
            "depth_scale": DEPTH_SCALE,
        }
        sid, im = int(meta["scene_index"]), int(meta["view_index"])
        folder = inside(out, split, f"{sid:06d}")
        for sub in ("rgb", "depth", "mask", "mask_visib"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        scene = scenes.setdefault(sid, {"scene_gt": {}, "scene_camera": {}, "scene_gt_info": {}})
        (folder / "rgb" / f"{im:06d}.png").write_bytes(sample["transparent.png"])
        depth = read_exr_bytes(sample["depth.exr"])["Z"]
        d = np.clip(np.rint(np.where(depth > 0, depth, 0) * 1000.0 / DEPTH_SCALE), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(folder / "depth" / f"{im:06d}.png"), d)
        mask_obj = decode_png(sample["mask_obj.png"])
        per_object = {}
        if "per_object_depth.exr" in sample:
            per_object = {int(k): v > 0 for k, v in read_exr_bytes(sample["per_object_depth.exr"]).items()}
        c2w = np.array(meta["cam_to_world"], float)
        w2c = np.linalg.inv(c2w)
        scene["scene_camera"][str(im)] = {
            "cam_K": K.ravel().tolist(),
            "depth_scale": DEPTH_SCALE,
            "cam_R_w2c": w2c[:3, :3].ravel().tolist(),
            "cam_t_w2c": (w2c[:3, 3] * 1000).tolist(),
        }
        gts, infos = [], []
        for obj in meta["objects"]:
            if obj["category"] in NOT_TARGETS:
                continue
            if obj["mesh"] not in obj_ids:
                obj_ids[obj["mesh"]] = len(obj_ids) + 1
                oid = obj_ids[obj["mesh"]]
                models_info[str(oid)] = _write_model(
                    asset_path(root, obj["mesh"]), out / "models" / f"obj_{oid:06d}.ply"
                )
            m2c = w2c @ np.array(obj["object_to_world"], float)
            gts.append(
                {
                    "cam_R_m2c": m2c[:3, :3].ravel().tolist(),
                    "cam_t_m2c": (m2c[:3, 3] * 1000).tolist(),
                    "obj_id": obj_ids[obj["mesh"]],
                }
            )
            if obj["id"] in per_object:
                amodal = per_object[obj["id"]]
                amodal_source.add("per_object passes")
            else:
                verts, faces, _ = load_ply(asset_path(root, obj["mesh"]))
                vc = verts @ m2c[:3, :3].T + m2c[:3, 3]
                amodal = rasterize_silhouette(vc, faces, K, dist, w, h)
                amodal_source.add("rasterized mesh silhouettes")
            visib = (mask_obj == obj["id"]) & amodal
            gt = len(gts) - 1
            cv2.imwrite(str(folder / "mask" / f"{im:06d}_{gt:06d}.png"), amodal.astype(np.uint8) * 255)
            cv2.imwrite(str(folder / "mask_visib" / f"{im:06d}_{gt:06d}.png"), visib.astype(np.uint8) * 255)
            n_all, n_visib = int(amodal.sum()), int(visib.sum())
            infos.append(
                {
                    "bbox_obj": _bbox(amodal),
                    "bbox_visib": _bbox(visib),
                    "px_count_all": n_all,
                    "px_count_valid": int(np.sum(amodal & (depth > 0))),
                    "px_count_visib": n_visib,
                    "visib_fract": float(n_visib / n_all) if n_all else 0.0,
                }
            )
        scene["scene_gt"][str(im)], scene["scene_gt_info"][str(im)] = gts, infos
        if progress:
            progress({"event": "sample", "key": meta["key"]})
    for sid, files in scenes.items():
        for name, content in files.items():
            data = dict(sorted(content.items(), key=lambda kv: int(kv[0])))
            (out / split / f"{sid:06d}" / f"{name}.json").write_text(json.dumps(data, indent=1))
    (out / "models" / "models_info.json").write_text(json.dumps(models_info, indent=1))
    (out / "camera.json").write_text(json.dumps(camera or {}, indent=1))
    return {
        "format": "bop",
        "split": split,
        "scenes": len(scenes),
        "objects": len(obj_ids),
        "images": sum(len(s["scene_gt"]) for s in scenes.values()),
        "amodal_masks": sorted(amodal_source),
        "warnings": warnings,
    }
