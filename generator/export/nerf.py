"""`opacify export DIR --format nerf OUT`: multi-view scenes as nerfstudio / instant-ngp `transforms.json`.

    OUT/scene_{scene:06d}/transforms.json          the cameras (what Dex-NeRF-style work trains on)
    OUT/scene_{scene:06d}/images/{view:06d}.png    the transparent render (8-bit sRGB)
    OUT/scene_{scene:06d}/depth/{view:06d}.png     uint16 z-depth in mm, 0 = no surface (or .npy, float32 m)
    OUT/scene_{scene:06d}/mask_obj/{view:06d}.png  uint8 0/255, any object
    OUT/scene_{scene:06d}/mask_tr/{view:06d}.png   uint8 0/255, transparent material
    OUT/opaque/scene_{scene:06d}/...               the same with the opaque-metallic twins as images/

One folder per scene (the dataset's scene_index), one frame per view: what `ns-train ... --data
OUT/scene_000000` and `instant-ngp OUT/scene_000000` open. The twin is a second, self-contained
tree because instant-ngp loads every .json of the folder it is given. The conventions (nerfstudio
docs/quickstart/data_conventions.md, dataparsers/nerfstudio_dataparser.py, cameras/cameras.py;
instant-ngp src/nerf_loader.cu), converted from ours (OpenCV camera, pixel centres at integers):

- `transform_matrix`: camera-to-world with OpenGL/Blender camera axes (x right, y up, z back):
  meta.json's OpenCV `cam_to_world` with its y and z columns negated. World: ours (metres, Z up).
- `fl_x fl_y cx cy w h` per frame: both tools put pixel (0, 0)'s centre at (0.5, 0.5), so
  cx = K[0, 2] + 0.5 and cy = K[1, 2] + 0.5; the focal lengths are K's.
- Lens: `camera_model` OPENCV (k1 k2 k3 p1 p2; instant-ngp reads k1 k2 p1 p2) or OPENCV_FISHEYE
  (k1..k4, and instant-ngp's `is_fisheye`). OpenCV's rational k4..k6 exist in neither: refused.
  Behind a flat port (no refraction model there) the frames carry meta.json's `water_calibration`
  (K and lens refitted for the water) and the summary warns with its residual.
- Depth: `depth_file_path` (nerfstudio; its default `depth_unit_scale_factor` 1e-3 reads mm) and
  `depth_path` + top-level `integer_depth_scale` 0.001 (instant-ngp). z-depth along the optical axis
  (nerfstudio's default, `is_euclidean_depth: false`). With depth="npy" the files are float32 metres
  (nerfstudio then needs `--depth-unit-scale-factor 1.0`; instant-ngp reads no .npy).
- Masks: `mask_obj_path` / `mask_tr_path` (extra keys both tools ignore); mask="objects" or
  "transparent" also writes nerfstudio's `mask_path` (black = pixels it does not train on).
"""

from __future__ import annotations

import io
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
from generator.scene.view.camera import OPENCV_TO_BLENDER

# Right-multiplying an OpenCV camera-to-world by this negates its y and z axes: the OpenGL camera
# of nerfstudio / instant-ngp is Blender's (x right, y up, z back).
OPENCV_TO_OPENGL = OPENCV_TO_BLENDER
PIXEL_CENTRE = 0.5  # where their pixel (0, 0)'s centre lies; ours is at (0, 0)
DEPTH_UNIT_M = 1e-3  # depth PNG unit: millimetres (nerfstudio's default scale, instant-ngp's integer_depth_scale)
DEPTH_FORMATS = ("png", "npy")
MASKS = {"objects": "mask_obj", "transparent": "mask_tr"}


def export_nerf(
    root: str | Path | Target,
    out: str | Path,
    progress: Callable[[dict], None] | None = None,
    *,
    overwrite: bool = False,
    opaque: bool = True,
    depth: str = "png",
    mask: str | None = None,
) -> dict:
    """Write every scene of dataset `root` as a NeRF dataset folder under `out`. Returns a summary."""
    if depth not in DEPTH_FORMATS:
        raise ValueError(f"depth {depth!r}: allowed {', '.join(DEPTH_FORMATS)}")
    if mask is not None and mask not in MASKS:
        raise ValueError(f"mask {mask!r}: allowed None, {', '.join(MASKS)}")
    root, out = Target.of(root), Path(out)  # a dataset folder or an fsspec URL; OUT a local folder
    manifest = read_manifest(root)
    prepare_folder(out, overwrite, source=root, format="nerf")
    if progress:
        progress({"event": "start", "planned": manifest.get("samples", 0), "done": 0})
    scenes: dict[int, list[dict]] = {}
    models: dict[int, str] = {}
    warnings: list[str] = []
    for sample in read_samples(root):
        meta = json.loads(sample["meta.json"])
        sid = int(meta["scene_index"])
        camera, lens_warnings = frame_camera(meta)
        model = camera.pop("camera_model")
        if models.setdefault(sid, model) != model:
            raise ValueError(f"scene {sid}: camera_model {model} after {models[sid]}; nerfstudio has one per file")
        warnings += [w for w in lens_warnings if w not in warnings]
        frame, files = _frame_files(sample, meta, depth, mask)
        _put(inside(out, f"scene_{sid:06d}"), files)
        if opaque and "opaque.png" in sample:
            _put(inside(out, "opaque", f"scene_{sid:06d}"), {**files, frame["file_path"]: sample["opaque.png"]})
            frame["twin"] = True
        scenes.setdefault(sid, []).append({**frame, **camera})
        if progress:
            progress({"event": "sample", "key": meta["key"]})
    for sid, frames in scenes.items():
        _write_transforms(out, sid, models[sid], frames, depth)
    warnings += _view_count_warnings(scenes)
    return {
        "format": "nerf",
        "scenes": len(scenes),
        "samples": sum(map(len, scenes.values())),
        "camera_model": sorted(set(models.values())),
        "depth": "uint16 mm PNG" if depth == "png" else "float32 m .npy",
        "opaque": any(f.get("twin") for frames in scenes.values() for f in frames),
        "mask_path": MASKS.get(mask),
        "warnings": warnings,
    }


# -- cameras ------------------------------------------------------------------------------------
def transform_matrix(cam_to_world) -> list[list[float]]:
    """nerfstudio / instant-ngp `transform_matrix` (OpenGL camera axes) of an OpenCV camera-to-world."""
    return (np.asarray(cam_to_world, np.float64) @ OPENCV_TO_OPENGL).tolist()


def frame_camera(meta: dict) -> tuple[dict, list[str]]:
    """The per-frame camera fields (and the scene's `camera_model`) of a sample's meta.json, with
    the warnings they need."""
    K, distortion = np.asarray(meta["K"], np.float64), meta.get("distortion") or {"model": "none", "coeffs": []}
    warnings = []
    if meta.get("housing"):
        calib = meta["water_calibration"]
        K, distortion = np.asarray(calib["K"], np.float64), calib["distortion"]
        warnings.append(
            f"housing {meta['housing'].get('model', 'flat_port')}: NeRF formats have no refraction model; the "
            f"frames carry meta.json's water_calibration (rms {calib['rms_px']:.2f} px, max {calib['max_px']:.2f} px)"
        )
    lens, lens_warnings = lens_fields(distortion)
    camera = {
        "fl_x": float(K[0, 0]),
        "fl_y": float(K[1, 1]),
        "cx": float(K[0, 2]) + PIXEL_CENTRE,
        "cy": float(K[1, 2]) + PIXEL_CENTRE,
        "w": int(meta["width"]),
        "h": int(meta["height"]),
        **lens,
    }
    return camera, warnings + lens_warnings


def lens_fields(distortion: dict) -> tuple[dict, list[str]]:
    """`camera_model` and distortion keys of an Opacify lens (meta.json `distortion`), and warnings."""
    model, coeffs = distortion["model"], [float(c) for c in distortion.get("coeffs", [])]
    if model == "none":
        return {"camera_model": "OPENCV"}, []
    if model == "fisheye":
        k1, k2, k3, k4 = (coeffs + [0.0] * 4)[:4]
        fields = {"camera_model": "OPENCV_FISHEYE", "is_fisheye": True, "k1": k1, "k2": k2, "k3": k3, "k4": k4}
        return fields, [
            "fisheye: depth files hold z-depth; nerfstudio's depth losses take a fisheye frame's depth "
            "as the distance along the ray"
        ]
    if model != "opencv":
        raise ValueError(f"distortion model {model!r}: allowed none, opencv, fisheye")
    k1, k2, p1, p2, k3, *rational = coeffs + [0.0] * (8 - len(coeffs))
    if any(rational):
        raise ValueError(
            f"distortion opencv k4..k6 = {rational}: nerfstudio and instant-ngp have no rational model "
            "(allowed: k1, k2, p1, p2, k3)"
        )
    warnings = ["distortion k3 != 0: instant-ngp reads k1 k2 p1 p2 only (nerfstudio reads k3)"] if k3 else []
    return {"camera_model": "OPENCV", "k1": k1, "k2": k2, "k3": k3, "p1": p1, "p2": p2}, warnings


# -- files --------------------------------------------------------------------------------------
def _frame_files(sample: dict, meta: dict, depth_format: str, mask: str | None) -> tuple[dict, dict[str, bytes]]:
    """One view's frame entry and its files (paths relative to the scene folder -> bytes)."""
    name = f"{int(meta['view_index']):06d}"
    frame = {
        "file_path": f"images/{name}.png",
        "transform_matrix": transform_matrix(meta["cam_to_world"]),
        "opacify_key": meta["key"],
        "view_index": int(meta["view_index"]),
    }
    files = {frame["file_path"]: sample["transparent.png"]}
    if "depth.exr" in sample:
        frame["depth_file_path"] = f"depth/{name}.{depth_format}"
        files[frame["depth_file_path"]] = _depth_bytes(read_exr_bytes(sample["depth.exr"])["Z"], depth_format)
        if depth_format == "png":
            frame["depth_path"] = frame["depth_file_path"]  # instant-ngp's key
    for member in MASKS.values():
        if f"{member}.png" in sample:
            frame[f"{member}_path"] = f"{member}/{name}.png"
            binary = (decode_png(sample[f"{member}.png"]) > 0).astype(np.uint8) * 255
            files[frame[f"{member}_path"]] = encode_png(binary)
    if mask is not None:
        if f"{MASKS[mask]}_path" not in frame:
            raise ValueError(f"mask {mask!r}: sample {meta['key']} has no {MASKS[mask]}.png")
        frame["mask_path"] = frame[f"{MASKS[mask]}_path"]
    return frame, files


def _put(folder: Path, files: dict[str, bytes]) -> None:
    for relative, data in files.items():
        path = inside(folder, relative)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def _depth_bytes(z: np.ndarray, depth_format: str) -> bytes:
    z = np.where(np.isfinite(z) & (z > 0), z, 0.0)
    if depth_format == "npy":
        buf = io.BytesIO()
        np.save(buf, z.astype(np.float32))
        return buf.getvalue()
    return encode_png(np.clip(np.rint(z / DEPTH_UNIT_M), 0, 65535).astype(np.uint16))


def _write_transforms(out: Path, sid: int, model: str, frames: list[dict], depth: str) -> None:
    """transforms.json of scene `sid`, and of its opaque twin when every view has one."""
    rows = [{k: v for k, v in f.items() if k != "twin"} for f in sorted(frames, key=lambda f: f["view_index"])]
    head = {
        "camera_model": model,
        "opacify": {
            "scene_index": sid,
            "camera": "transform_matrix: camera-to-world, OpenGL axes (x right, y up, z back); world Z up, metres",
            "pixel_centres": "pixel (0, 0) centre at (0.5, 0.5): cx, cy = OpenCV K + 0.5",
            "depth": "z-depth along the optical axis, 0 = no surface, "
            + ("uint16 millimetres" if depth == "png" else "float32 metres"),
        },
    }
    if depth == "png":
        head["integer_depth_scale"] = DEPTH_UNIT_M
    folders = {"transparent": inside(out, f"scene_{sid:06d}")}
    if all(f.get("twin") for f in frames):
        folders["opaque"] = inside(out, "opaque", f"scene_{sid:06d}")
    for images, folder in folders.items():
        transforms = {**head, "opacify": {**head["opacify"], "images": images}, "frames": rows}
        (folder / "transforms.json").write_text(json.dumps(transforms, indent=1))


def _view_count_warnings(scenes: dict[int, list[dict]]) -> list[str]:
    single = sorted(sid for sid, frames in scenes.items() if len(frames) < 2)
    if not single:
        return []
    shown = ", ".join(f"scene_{sid:06d}" for sid in single[:5]) + (" ..." if len(single) > 5 else "")
    return [
        f"{len(single)} of {len(scenes)} scenes have a single view ({shown}): a NeRF needs several "
        "views of one scene (recipe views_per_scene > 1)"
    ]
