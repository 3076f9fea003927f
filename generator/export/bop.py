"""`opacify export DIR --format bop OUT`: the BOP format (bop_toolkit docs/bop_datasets_format.md).

    OUT/camera.json                          {cx, cy, fx, fy, width, height, depth_scale}
    OUT/test_targets_bop19.json              [{scene_id, im_id, obj_id, inst_count}]: instances >= 10 % visible
    OUT/models/obj_{obj_id:06d}.ply          object models in millimetres (object frame = meshes/*.ply)
    OUT/models/models_info.json              {obj_id: {diameter, min_x, min_y, min_z, size_x, size_y, size_z}} (mm)
    OUT/models_eval/                         the same files (the evaluation scripts read model type "eval")
    OUT/{split}/{scene_id:06d}/rgb/{im_id:06d}.jpg         the transparent render (.png unless split type pbr)
    OUT/{split}/{scene_id:06d}/depth/{im_id:06d}.png       uint16, depth[mm] = value * depth_scale
    OUT/{split}/{scene_id:06d}/mask/{im_id:06d}_{gt:06d}.png        amodal mask of GT gt (0/255)
    OUT/{split}/{scene_id:06d}/mask_visib/{im_id:06d}_{gt:06d}.png  visible mask of GT gt (0/255)
    OUT/{split}/{scene_id:06d}/scene_camera.json   {im_id: {cam_K, depth_scale, cam_R_w2c, cam_t_w2c}}
    OUT/{split}/{scene_id:06d}/scene_gt.json       {im_id: [{obj_id, cam_R_m2c, cam_t_m2c (mm)}]}
    OUT/{split}/{scene_id:06d}/scene_gt_info.json  {im_id: [{bbox_obj, bbox_visib, px_count_all,
                                                   px_count_valid, px_count_visib, visib_fract}]}

Written the way bop_toolkit reads it: its renderers sample pixel (i, j) at (i + 0.5, j + 0.5), ours at
(i, j), so cam_K is ours with cx, cy + 0.5 (`bop_K`); `{split}` = `<name>_pbr` (split type pbr) holds
rgb/*.jpg as dataset_params expects; bboxes are [x, y, max - min, max - min] (misc.calc_2d_bbox), and
px_count_all / bbox_obj include the part of the silhouette outside the image, as calc_gt_info.py
counts it (up to one image size beyond each border; pinhole datasets only).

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
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import trimesh

from generator.dataset.integrity import inside
from generator.dataset.manifest import read_manifest
from generator.dataset.reader import read_samples
from generator.dataset.target import Assets, Target
from generator.export.folder import prepare_folder
from generator.image_codecs import decode_png, read_exr_bytes
from generator.scene.description import CONTENTS, SCENERY, Distortion
from generator.scene.objects.meshes import load_ply
from generator.scene.view.camera import project

NOT_TARGETS = SCENERY + CONTENTS  # the set (table, plate, container, room) and liquids: no pose targets
DEPTH_SCALE = 0.1  # depth PNG units of 0.1 mm: up to 6.55 m
PIXEL_CENTRE = 0.5  # where bop_toolkit's renderers put a pixel's centre (ours: at the integer)
JPEG_QUALITY = 95  # bop_toolkit's own inout.save_im default; with full-resolution chroma (4:4:4)
MIN_VISIB_FRACT = 0.1  # BOP'19 test targets: instances at least 10 % visible


def bop_K(K) -> np.ndarray:
    """Our K (pixel centres at integers) as the K bop_toolkit expects (centres at +0.5): cx, cy + 0.5."""
    K = np.array(K, np.float64)
    K[:2, 2] += PIXEL_CENTRE
    return K


def rgb_ext(split: str) -> str:
    """The rgb extension bop_toolkit's dataset_params expects: .jpg for split type pbr (`*_pbr`), else .png."""
    return ".jpg" if split.endswith("_pbr") else ".png"


def _bbox(xs: np.ndarray, ys: np.ndarray) -> list[int]:
    """[x, y, w, h] with w = max - min (bop_toolkit's misc.calc_2d_bbox); [-1] * 4 for no pixel."""
    if not len(xs):
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def rasterize_silhouette(vertices_cam: np.ndarray, faces: np.ndarray, K, distortion, w: int, h: int) -> np.ndarray:
    """Amodal mask: the pixels whose centre lies in a projected triangle (of those in front of the
    camera), the way the renders sample a pixel and bop_toolkit's renderer does with `bop_K`."""
    front = vertices_cam[:, 2] > 1e-4
    keep = front[faces].all(axis=1)
    if not keep.any():
        return np.zeros((h, w), bool)
    uv = project(np.where(front[:, None], vertices_cam, 1.0), K, distortion)
    return fill_triangles(uv[faces[keep]], w, h)


def fill_triangles(tri: np.ndarray, w: int, h: int, budget: int = 1 << 22) -> np.ndarray:
    """(h, w) mask of the pixel centres (integer coordinates) inside any triangle tri (T,3,2), edges
    included. Triangles are batched by the size of their pixel box (a power of two), `budget` tests at once."""
    mask = np.zeros((h, w), bool)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = _cross2(b - a, c - a)
    b, c = np.where(area[:, None] < 0, c, b), np.where(area[:, None] < 0, b, c)  # counter-clockwise
    lo = np.maximum(np.ceil(tri.min(1)), 0).astype(int)
    hi = np.minimum(np.floor(tri.max(1)), [w - 1, h - 1]).astype(int)
    live = (np.abs(area) > 1e-12) & (hi >= lo).all(1)
    side = 2 ** np.ceil(np.log2(np.maximum((hi - lo).max(1) + 1, 1))).astype(int)
    for s in np.unique(side[live]):
        oy, ox = (g.ravel() for g in np.mgrid[:s, :s])
        index = np.flatnonzero(live & (side == s))
        for chunk in np.array_split(index, -(-len(index) * s * s // budget)):
            px, py = lo[chunk, :1] + ox, lo[chunk, 1:] + oy
            p = np.stack([px, py], -1).astype(float)
            ac, bc, cc = (v[chunk, None] for v in (a, b, c))
            hit = (px <= hi[chunk, :1]) & (py <= hi[chunk, 1:])
            hit &= (_cross2(bc - ac, p - ac) >= 0) & (_cross2(cc - bc, p - bc) >= 0) & (_cross2(ac - cc, p - cc) >= 0)
            mask[py[hit], px[hit]] = True
    return mask


def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _write_model(src: Path, dst: Path) -> dict:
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


def silhouette_with_truncation(vertices_cam: np.ndarray, faces: np.ndarray, K, w: int, h: int):
    """Pinhole silhouette on the 3w x 3h canvas of bop_toolkit's calc_gt_info.py: the mask inside the
    w x h image, and the pixels (xs, ys) outside it (coordinates of the image, so some are negative)."""
    K_canvas = np.array(K, np.float64)
    K_canvas[:2, 2] += (w, h)
    canvas = rasterize_silhouette(vertices_cam, faces, K_canvas, None, 3 * w, 3 * h)
    image = canvas[h : 2 * h, w : 2 * w].copy()
    canvas[h : 2 * h, w : 2 * w] = False
    ys, xs = np.nonzero(canvas)
    return image, (xs - w, ys - h)


def _touches_border(mask: np.ndarray) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def _gt_info(amodal: np.ndarray, outside: tuple, visib: np.ndarray, depth: np.ndarray) -> dict:
    """One GT's scene_gt_info entry as calc_gt_info.py defines it: px_count_all and bbox_obj include the
    silhouette outside the image; both bboxes are [-1] * 4 when no pixel is visible."""
    ys, xs = np.nonzero(amodal)
    vys, vxs = np.nonzero(visib)
    n_all, n_visib = len(xs) + len(outside[0]), len(vxs)
    return {
        "bbox_obj": _bbox(np.concatenate([xs, outside[0]]), np.concatenate([ys, outside[1]]))
        if n_visib
        else [-1, -1, -1, -1],
        "bbox_visib": _bbox(vxs, vys),
        "px_count_all": n_all,
        "px_count_valid": int(np.sum(amodal & (depth > 0))),
        "px_count_visib": n_visib,
        "visib_fract": float(n_visib / n_all) if n_all else 0.0,
    }


def _test_targets(scenes: dict[int, dict[str, dict]]) -> list[dict]:
    """test_targets_bop19.json: per image and object, the instances at least MIN_VISIB_FRACT visible."""
    targets = []
    for sid, files in sorted(scenes.items()):
        for im, gts in sorted(files["scene_gt"].items(), key=lambda kv: int(kv[0])):
            counts = Counter(
                gt["obj_id"]
                for gt, info in zip(gts, files["scene_gt_info"][im], strict=True)
                if info["visib_fract"] >= MIN_VISIB_FRACT
            )
            targets += [
                {"im_id": int(im), "inst_count": n, "obj_id": oid, "scene_id": sid} for oid, n in sorted(counts.items())
            ]
    return targets


class _Export:
    """One export in progress: the objects met so far, the per-scene JSON, the warnings."""

    def __init__(self, assets: Assets, out: Path, split: str):
        self.assets, self.out, self.split = assets, out, split  # assets: the dataset's meshes as local files
        self.obj_ids: dict[str, int] = {}
        self.models_info: dict[str, dict] = {}
        self.meshes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.scenes: dict[int, dict[str, dict]] = {}
        self.warnings: list[str] = []
        self.amodal_source: set[str] = set()
        self.camera: dict | None = None

    def add(self, sample: dict) -> str:
        """Writes one image's files and notes its JSON entries; returns the sample's key."""
        meta = json.loads(sample["meta.json"])
        w, h, K = meta["width"], meta["height"], np.array(meta["K"], float)
        dist = Distortion(**meta.get("distortion", {"model": "none", "coeffs": []}))
        if dist.model != "none" and not self.warnings:
            self.warnings.append(
                f"distortion {dist.model} {dist.coeffs}: BOP has no lens model; "
                "cam_K is the pinhole K and the images stay distorted"
            )
        cam_K = bop_K(K)
        self.camera = self.camera or {
            "cx": cam_K[0, 2],
            "cy": cam_K[1, 2],
            "fx": cam_K[0, 0],
            "fy": cam_K[1, 1],
            "width": w,
            "height": h,
            "depth_scale": DEPTH_SCALE,
        }
        sid, im = int(meta["scene_index"]), int(meta["view_index"])
        folder = inside(self.out, self.split, f"{sid:06d}")
        depth = self._write_images(sample, folder, im)
        w2c = np.linalg.inv(np.array(meta["cam_to_world"], float))
        scene = self.scenes.setdefault(sid, {"scene_gt": {}, "scene_camera": {}, "scene_gt_info": {}})
        scene["scene_camera"][str(im)] = {
            "cam_K": cam_K.ravel().tolist(),
            "depth_scale": DEPTH_SCALE,
            "cam_R_w2c": w2c[:3, :3].ravel().tolist(),
            "cam_t_w2c": (w2c[:3, 3] * 1000).tolist(),
        }
        mask_obj = decode_png(sample["mask_obj.png"])
        per_object = {}
        if "per_object_depth.exr" in sample:
            per_object = {int(k): v > 0 for k, v in read_exr_bytes(sample["per_object_depth.exr"]).items()}
        gts, infos = [], []
        for obj in meta["objects"]:
            if obj["category"] in NOT_TARGETS:
                continue
            m2c = w2c @ np.array(obj["object_to_world"], float)
            gts.append(
                {
                    "cam_R_m2c": m2c[:3, :3].ravel().tolist(),
                    "cam_t_m2c": (m2c[:3, 3] * 1000).tolist(),
                    "obj_id": self._obj_id(obj["mesh"]),
                }
            )
            amodal, outside = self._amodal(obj["mesh"], m2c, per_object.get(obj["id"]), K, dist, (w, h))
            visib = (mask_obj == obj["id"]) & amodal
            self._write_masks(folder, im, len(gts) - 1, amodal, visib)
            infos.append(_gt_info(amodal, outside, visib, depth))
        scene["scene_gt"][str(im)], scene["scene_gt_info"][str(im)] = gts, infos
        return meta["key"]

    def _obj_id(self, mesh: str) -> int:
        if mesh not in self.obj_ids:
            oid = self.obj_ids[mesh] = len(self.obj_ids) + 1
            dst = self.out / "models" / f"obj_{oid:06d}.ply"
            self.models_info[str(oid)] = _write_model(self.assets.path(mesh), dst)
        return self.obj_ids[mesh]

    def _amodal(self, mesh: str, m2c: np.ndarray, from_passes, K, dist, size) -> tuple[np.ndarray, tuple]:
        """(amodal mask in the image, pixels of the silhouette outside it): the per-object pass when there
        is one, else the rasterized mesh; the outside part only for pinhole cameras."""
        self.amodal_source.add("per_object passes" if from_passes is not None else "rasterized mesh silhouettes")
        none = (np.zeros(0, int), np.zeros(0, int))
        pinhole = dist.model == "none"
        if from_passes is not None and not (pinhole and (_touches_border(from_passes) or not from_passes.any())):
            return from_passes, none
        if mesh not in self.meshes:
            self.meshes[mesh] = load_ply(self.assets.path(mesh))[:2]
        verts, faces = self.meshes[mesh]
        vc = verts @ m2c[:3, :3].T + m2c[:3, 3]
        if not pinhole:
            return rasterize_silhouette(vc, faces, K, dist, *size), none
        image, outside = silhouette_with_truncation(vc, faces, K, *size)
        return (image if from_passes is None else from_passes), outside

    def _write_images(self, sample: dict, folder: Path, im: int) -> np.ndarray:
        """rgb (JPEG for split type pbr) and uint16 depth; returns the depth in metres."""
        for sub in ("rgb", "depth", "mask", "mask_visib"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        rgb = folder / "rgb" / f"{im:06d}{rgb_ext(self.split)}"
        if rgb.suffix == ".png":
            rgb.write_bytes(sample["transparent.png"])
        else:
            bgr = cv2.imdecode(np.frombuffer(sample["transparent.png"], np.uint8), cv2.IMREAD_COLOR)
            chroma = [
                cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
            ]  # keep glass edges' colour
            cv2.imwrite(str(rgb), bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY, *chroma])
        depth = read_exr_bytes(sample["depth.exr"])["Z"]
        d = np.clip(np.rint(np.where(depth > 0, depth, 0) * 1000.0 / DEPTH_SCALE), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(folder / "depth" / f"{im:06d}.png"), d)
        return depth

    @staticmethod
    def _write_masks(folder: Path, im: int, gt: int, amodal: np.ndarray, visib: np.ndarray) -> None:
        cv2.imwrite(str(folder / "mask" / f"{im:06d}_{gt:06d}.png"), amodal.astype(np.uint8) * 255)
        cv2.imwrite(str(folder / "mask_visib" / f"{im:06d}_{gt:06d}.png"), visib.astype(np.uint8) * 255)

    def write_json(self) -> None:
        for sid, files in self.scenes.items():
            for name, content in files.items():
                data = dict(sorted(content.items(), key=lambda kv: int(kv[0])))
                (self.out / self.split / f"{sid:06d}" / f"{name}.json").write_text(json.dumps(data, indent=1))
        (self.out / "models" / "models_info.json").write_text(json.dumps(self.models_info, indent=1))
        shutil.copytree(self.out / "models", self.out / "models_eval")  # what the evaluation scripts load
        (self.out / "camera.json").write_text(json.dumps(self.camera or {}, indent=1))
        (self.out / "test_targets_bop19.json").write_text(json.dumps(_test_targets(self.scenes), indent=1))


def export_bop(
    root: str | Path | Target,
    out: Path,
    progress=None,
    *,
    overwrite: bool = False,
    split: str | None = None,
    **_ignored,
) -> dict:
    root, out = Target.of(root), Path(out)  # a dataset folder or an fsspec URL; OUT a local folder
    manifest = read_manifest(root)
    prepare_folder(out, overwrite, source=root, format="bop")
    split = split or f"{manifest.get('recipe', {}).get('split', 'train')}_pbr"
    (out / "models").mkdir(parents=True, exist_ok=True)
    if progress:
        progress({"event": "start", "planned": manifest.get("samples", 0), "done": 0})
    with root.assets() as assets:  # a URL's meshes: each downloaded once, on first use
        export = _Export(assets, out, split)
        for sample in read_samples(root):
            key = export.add(sample)
            if progress:
                progress({"event": "sample", "key": key})
    export.write_json()
    return {
        "format": "bop",
        "split": split,
        "scenes": len(export.scenes),
        "objects": len(export.obj_ids),
        "images": sum(len(s["scene_gt"]) for s in export.scenes.values()),
        "amodal_masks": sorted(export.amodal_source),
        "warnings": export.warnings,
    }
