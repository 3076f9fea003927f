"""Readers for real RGB-D frames of transparent objects, in the layouts their datasets ship.

**ClearGrasp real** (Sajjan et al., ICRA 2020; ``cleargrasp-dataset-test-val/real-{test,val}/d4xx/``):
one folder per camera holding ``camera_intrinsics.yaml`` (xres, yres, fx, fy, cx, cy) and per frame

    {i:09d}-transparent-rgb-img.jpg     colour, the transparent objects in place
    {i:09d}-transparent-depth-img.exr   raw sensor depth, metres (0 = no return)
    {i:09d}-opaque-depth-img.exr        ground truth: the sensor's depth of painted copies, metres
    {i:09d}-mask.png                    transparent-object mask (255)

**TransCG** (Fang et al., RA-L 2022): ``metadata.json`` (``train`` / ``test`` scene lists),
``camera_intrinsics/{1-,}camIntrinsics-D435.npy`` and ``...-L515.npy`` (K of a 1280x720 image),
``scene{N}/metadata.json`` (``D435_valid_perspective_list``, ``L515_valid_perspective_list``) and
``scene{N}/{view}/rgb{c}.png, depth{c}.png, depth{c}-gt.png, depth{c}-gt-mask.png`` for camera
c = 1 (D435) and 2 (L515), depths uint16 millimetres. A view's own ``camIntrinsics.npy`` (written by
``opacify export --format transcg``) takes precedence over the camera's.

``read_real(folder)`` finds which layout a folder is in (searching below it for ClearGrasp's
camera folders) and returns :class:`~generator.benchmark.frames.Frame` objects with depths in metres,
checked for plausible units, and the frames' own intrinsics.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import yaml

from generator.benchmark.frames import BenchmarkInputError, Frame, check_units, clean_depth
from generator.image_codecs import read_exr
from generator.scene.view.camera import resized_K

CLEARGRASP_RGB = "-transparent-rgb-img.jpg"
CLEARGRASP_FILES = ("-transparent-depth-img.exr", "-opaque-depth-img.exr", "-mask.png")
CLEARGRASP_K = "camera_intrinsics.yaml"
TRANSCG_SIZE = (1280, 720)  # the image size TransCG's stored K is expressed for (scaled per axis, as its loader does)
TRANSCG_CAMERAS = {1: "D435", 2: "L515"}
SPLITS = ("test", "train", "all")


def layout_of(folder: Path) -> str:
    """``cleargrasp`` or ``transcg``; a clear error naming both layouts otherwise."""
    folder = Path(folder)
    if not folder.is_dir():
        raise BenchmarkInputError(f"--real {folder}: not a folder")
    if (folder / "metadata.json").is_file() and any(folder.glob("scene*")):
        return "transcg"
    if cleargrasp_colour_files(folder):
        return "cleargrasp"
    raise BenchmarkInputError(
        f"--real {folder}: neither a ClearGrasp real folder (*{CLEARGRASP_RGB} with "
        f"{', '.join('*' + f for f in CLEARGRASP_FILES)} and {CLEARGRASP_K}) nor a TransCG root "
        "(metadata.json, scene*/, camera_intrinsics/)"
    )


def read_real(folder: Path, split: str = "test") -> list[Frame]:
    """Every frame of a real dataset folder (``split`` applies to TransCG: test, train or all)."""
    layout = layout_of(folder)
    frames = read_cleargrasp(folder) if layout == "cleargrasp" else read_transcg(folder, split)
    if not frames:
        raise BenchmarkInputError(f"--real {folder}: no frames found ({layout} layout, split {split})")
    return frames


def cleargrasp_colour_files(folder: Path) -> list[Path]:
    """Every ClearGrasp colour frame below ``folder``, symbolic links to camera folders followed."""
    return sorted(
        Path(parent) / name
        for parent, _, names in os.walk(folder, followlinks=True)
        for name in names
        if name.endswith(CLEARGRASP_RGB)
    )


def exr_depth(path: Path) -> np.ndarray:
    """The depth of a single-valued EXR (ClearGrasp writes it in R, G and B, or as one channel)."""
    try:
        channels = read_exr(path)
    except Exception as err:  # noqa: BLE001 - OpenEXR raises several types for damaged files
        raise BenchmarkInputError(f"{path}: not a readable EXR ({type(err).__name__})") from None
    if not channels:
        raise BenchmarkInputError(f"{path}: not a readable EXR (no channel)")
    for name in ("R", "Y", "Z", "Depth.V", "V"):
        if name in channels:
            return clean_depth(channels[name])
    first = next(iter(channels.values()))
    return clean_depth(first[..., 0] if first.ndim == 3 else first)


def cleargrasp_K(folder: Path) -> tuple[np.ndarray, tuple[int, int]] | None:
    """K and the image size it is expressed for; None without camera_intrinsics.yaml."""
    path = folder / CLEARGRASP_K
    if not path.is_file():
        return None
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise BenchmarkInputError(f"{path}: not YAML ({' '.join(str(err).split())[:120]})") from None
    fields = ("xres", "yres", "fx", "fy", "cx", "cy")
    if not isinstance(data, dict) or not all(isinstance(data.get(k), int | float) for k in fields):
        raise BenchmarkInputError(f"{path}: needs the numbers {list(fields)}")
    K = np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]], np.float64)
    return K, (int(data["xres"]), int(data["yres"]))


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise BenchmarkInputError(f"{path}: not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_gray(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise BenchmarkInputError(f"{path}: not a readable image")
    return image if image.ndim == 2 else image[..., 0]


def same_size(name: str, **arrays: np.ndarray) -> None:
    shapes = {k: v.shape[:2] for k, v in arrays.items()}
    if len(set(shapes.values())) > 1:
        raise BenchmarkInputError(f"{name}: images differ in size {shapes}")


def read_cleargrasp(folder: Path) -> list[Frame]:
    """ClearGrasp real frames under ``folder`` (a camera folder, or a folder of camera folders)."""
    frames = []
    for rgb_path in cleargrasp_colour_files(Path(folder)):
        stem = rgb_path.name[: -len(CLEARGRASP_RGB)]
        paths = {suffix: rgb_path.with_name(stem + suffix) for suffix in CLEARGRASP_FILES}
        missing = [str(p) for p in paths.values() if not p.is_file()]
        if missing:
            raise BenchmarkInputError(f"{rgb_path}: its companion files are missing: {missing}")
        camera = cleargrasp_K(rgb_path.parent)
        name = f"{rgb_path.parent.name}/{stem}"
        rgb = read_rgb(rgb_path)
        raw = exr_depth(paths["-transparent-depth-img.exr"])
        gt = exr_depth(paths["-opaque-depth-img.exr"])
        mask = read_gray(paths["-mask.png"]) > 127
        same_size(name, rgb=rgb, raw=raw, gt=gt, mask=mask)
        check_units(gt, str(paths["-opaque-depth-img.exr"]))
        size = (rgb.shape[1], rgb.shape[0])
        K = None if camera is None else resized_K(camera[0], camera[1], size)
        frames.append(Frame(name, rgb, raw, gt, mask, K=K))
    return frames


def _transcg_K(root: Path, camera: int) -> np.ndarray | None:
    label = TRANSCG_CAMERAS[camera]
    for name in (f"{camera}-camIntrinsics-{label}.npy", f"camIntrinsics-{label}.npy"):
        path = root / "camera_intrinsics" / name
        if path.is_file():
            return K_file(path)
    return None


def K_file(path: Path) -> np.ndarray:
    """A 3x3 intrinsics matrix saved with numpy (TransCG's camIntrinsics*.npy)."""
    try:
        K = np.asarray(np.load(path, allow_pickle=False), dtype=np.float64)
    except (ValueError, OSError, EOFError) as err:
        raise BenchmarkInputError(f"{path}: not a numpy array ({' '.join(str(err).split())[:120]})") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise BenchmarkInputError(f"{path}: a finite 3x3 intrinsics matrix expected, got shape {K.shape}")
    return K


def _json_mapping(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (ValueError, OSError) as err:  # JSONDecodeError, UnicodeDecodeError
        raise BenchmarkInputError(f"{path}: not JSON ({' '.join(str(err).split())[:120]})") from None
    if not isinstance(data, dict):
        raise BenchmarkInputError(f"{path}: a JSON object expected, got {type(data).__name__}")
    return data


def _numbers(path: Path, data: dict, field: str) -> list[int]:
    values = data.get(field, [])
    whole = isinstance(values, list) and all(
        (isinstance(v, int) and not isinstance(v, bool)) or (isinstance(v, str) and v.isdigit()) for v in values
    )
    if not whole:
        raise BenchmarkInputError(f"{path}: {field} must be a list of integers")
    return [int(v) for v in values]


def read_transcg(root: Path, split: str = "test") -> list[Frame]:
    """TransCG frames of ``split`` (both cameras' valid perspectives, as TransCG's loader lists them)."""
    if split not in SPLITS:
        raise BenchmarkInputError(f"split {split!r}: allowed {SPLITS}")
    root = Path(root)
    meta_path = root / "metadata.json"
    meta = _json_mapping(meta_path)
    if split == "all":
        total = meta.get("total_scenes", 0)
        if not isinstance(total, int) or isinstance(total, bool) or not 0 <= total <= 100_000:
            raise BenchmarkInputError(f"{meta_path}: total_scenes must be an integer")
        scenes = list(range(1, total + 1))
    else:
        scenes = _numbers(meta_path, meta, split)
    frames = []
    for number in scenes:
        scene = root / f"scene{number}"
        scene_meta_path = scene / "metadata.json"
        if not scene_meta_path.is_file():
            raise BenchmarkInputError(f"{scene_meta_path} is missing (listed in {root / 'metadata.json'})")
        scene_meta = _json_mapping(scene_meta_path)
        for camera, label in TRANSCG_CAMERAS.items():
            for view in _numbers(scene_meta_path, scene_meta, f"{label}_valid_perspective_list"):
                frames.append(_transcg_frame(root, scene / str(view), camera, f"scene{number}/{view}/{camera}"))
    return frames


def transcg_view_K(root: Path, folder: Path, camera: int) -> np.ndarray | None:
    """K (for 1280x720) of one view: its own ``camIntrinsics.npy`` (Opacify's export: the focal length
    may vary per sample), else the camera's under ``camera_intrinsics/``; None without either."""
    view_K = folder / "camIntrinsics.npy"
    return K_file(view_K) if view_K.is_file() else _transcg_K(root, camera)


def _transcg_frame(root: Path, folder: Path, camera: int, name: str) -> Frame:
    paths = {
        k: folder / f"{k.replace('#', str(camera))}.png" for k in ("rgb#", "depth#", "depth#-gt", "depth#-gt-mask")
    }
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise BenchmarkInputError(f"{folder}: missing {missing}")
    rgb = read_rgb(paths["rgb#"])
    raw_mm, gt_mm = read_gray(paths["depth#"]), read_gray(paths["depth#-gt"])
    for key, image in (("depth#", raw_mm), ("depth#-gt", gt_mm)):
        if image.dtype != np.uint16:
            raise BenchmarkInputError(f"{paths[key]}: TransCG depth is a uint16 PNG in millimetres, got {image.dtype}")
    raw, gt = raw_mm.astype(np.float32) / 1000.0, gt_mm.astype(np.float32) / 1000.0
    mask = read_gray(paths["depth#-gt-mask"]) > 0
    same_size(name, rgb=rgb, raw=raw, gt=gt, mask=mask)
    check_units(gt, str(paths["depth#-gt"]))
    size = (rgb.shape[1], rgb.shape[0])
    K = transcg_view_K(root, folder, camera)
    return Frame(name, rgb, raw, gt, mask, K=None if K is None else resized_K(K, TRANSCG_SIZE, size))
