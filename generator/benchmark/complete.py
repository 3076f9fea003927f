"""``opacify complete --model MODEL_PT IN_DIR OUT_DIR``: a user's RGB + raw depth frames -> completed depth.

Input layouts (found in this order):

* **ClearGrasp**: ``*-transparent-rgb-img.jpg`` + ``*-transparent-depth-img.exr`` (metres) and the camera
  folder's ``camera_intrinsics.yaml``; ground truth and masks, when present, are not needed.
* **TransCG**: ``scene*/<view>/rgb{c}.png`` + ``depth{c}.png`` (uint16 mm), K from the view's
  ``camIntrinsics.npy`` or the root's ``camera_intrinsics/`` (c = 1 D435, 2 L515).
* **Plain pairs**: ``rgb/NAME.{png,jpg}`` + ``depth/NAME.png`` (uint16 millimetres, 0 = no return) and one
  intrinsics file in IN_DIR: ``intrinsics.json`` ({fx, fy, cx, cy, width, height}),
  ``camera_intrinsics.yaml`` (ClearGrasp's xres, yres, fx, fy, cx, cy) or ``intrinsics.npy`` (3x3 K of
  the images' own size).

Each frame is resampled into the network's camera, completed there, and the network's change to the
hole-filled raw depth is mapped back onto the frame's own pixels (bilinear): the output has the input's
size and camera, the sensor's own depth wherever the network leaves it alone, and the holes filled.
Written as ``OUT_DIR/<name>.png`` (uint16 millimetres) and/or ``.exr`` (float32 metres, channel Z).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from generator.benchmark.frames import BenchmarkInputError, Frame, check_units, fill_holes, from_camera, to_camera
from generator.benchmark.real import (
    CLEARGRASP_RGB,
    TRANSCG_CAMERAS,
    TRANSCG_SIZE,
    K_file,
    cleargrasp_colour_files,
    cleargrasp_K,
    exr_depth,
    read_gray,
    read_rgb,
    same_size,
    transcg_view_K,
)
from generator.export.folder import prepare_folder
from generator.image_codecs import encode_png, write_exr
from generator.scene.view.camera import resized_K

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
FORMATS = ("png", "exr", "both")


@dataclass
class InputFrame:
    name: str  # the output's path below OUT_DIR, without suffix
    rgb: Path
    depth: Path
    K: np.ndarray | None  # None = unknown
    K_size: tuple[int, int] | None  # the image size K is expressed for (None: the image's own)
    intrinsics: str  # where K comes from (for messages)

    def K_for(self, size: tuple[int, int]) -> np.ndarray | None:
        return None if self.K is None else resized_K(self.K, self.K_size or size, size)


def _cleargrasp(folder: Path) -> list[InputFrame]:
    frames = []
    for rgb in cleargrasp_colour_files(folder):
        stem = rgb.name[: -len(CLEARGRASP_RGB)]
        K, K_size = cleargrasp_K(rgb.parent) or (None, None)
        rel = rgb.parent.relative_to(folder)
        frames.append(
            InputFrame(
                str(rel / f"{stem}-completed-depth"),
                rgb,
                rgb.with_name(f"{stem}-transparent-depth-img.exr"),
                K,
                K_size,
                str(rgb.parent / "camera_intrinsics.yaml"),
            )
        )
    return frames


def _transcg(root: Path) -> list[InputFrame]:
    frames = []
    for camera, label in TRANSCG_CAMERAS.items():
        for rgb in sorted(root.glob(f"scene*/*/rgb{camera}.png")):
            K = transcg_view_K(root, rgb.parent, camera)
            where = f"{rgb.parent / 'camIntrinsics.npy'} or {root / 'camera_intrinsics'}/*camIntrinsics-{label}.npy"
            rel = rgb.parent.relative_to(root)
            frames.append(
                InputFrame(
                    str(rel / f"depth{camera}-completed"),
                    rgb,
                    rgb.with_name(f"depth{camera}.png"),
                    K,
                    TRANSCG_SIZE,
                    where,
                )
            )
    return frames


def _plain_K(folder: Path) -> tuple[np.ndarray | None, tuple[int, int] | None, str]:
    """K, the size it is for (None: the images' own) and the file it came from."""
    json_path, yaml_path, npy_path = (
        folder / "intrinsics.json",
        folder / "camera_intrinsics.yaml",
        folder / "intrinsics.npy",
    )
    if json_path.is_file():
        try:
            data = json.loads(json_path.read_text())
            K = np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]], np.float64)
            own = (int(data["width"]), int(data["height"]))
        except (ValueError, KeyError, TypeError, OSError) as err:
            raise BenchmarkInputError(f"{json_path}: needs numbers fx, fy, cx, cy, width, height ({err})") from None
        return K, own, str(json_path)
    if yaml_path.is_file():
        K, own = cleargrasp_K(folder)
        return K, own, str(yaml_path)
    if npy_path.is_file():
        return K_file(npy_path), None, str(npy_path)
    return None, None, f"{json_path} (or camera_intrinsics.yaml, intrinsics.npy)"


def _plain(folder: Path) -> list[InputFrame]:
    K, K_size, where = _plain_K(folder)
    frames = []
    for rgb in sorted(p for p in (folder / "rgb").iterdir() if p.suffix.lower() in RGB_SUFFIXES):
        frames.append(InputFrame(rgb.stem, rgb, folder / "depth" / f"{rgb.stem}.png", K, K_size, where))
    return frames


def find_inputs(folder: Path) -> tuple[str, list[InputFrame]]:
    folder = Path(folder)
    if not folder.is_dir():
        raise BenchmarkInputError(f"{folder}: not a folder")
    if cleargrasp_colour_files(folder):
        layout, frames = "cleargrasp", _cleargrasp(folder)
    elif any(folder.glob("scene*/*/rgb[12].png")):
        layout, frames = "transcg", _transcg(folder)
    elif (folder / "rgb").is_dir() and (folder / "depth").is_dir():
        layout, frames = "plain", _plain(folder)
    else:
        raise BenchmarkInputError(
            f"{folder}: no frames: expected ClearGrasp (*{CLEARGRASP_RGB} + *-transparent-depth-img.exr), "
            "TransCG (scene*/<view>/rgb1.png + depth1.png) or rgb/NAME.png + depth/NAME.png with intrinsics.json"
        )
    if not frames:
        raise BenchmarkInputError(f"{folder}: no frames found ({layout} layout)")
    return layout, frames


def read_input(item: InputFrame, model_size: tuple[int, int]) -> Frame:
    """One user frame in metres with its K, checked: companion file, sizes, units, intrinsics."""
    if not item.depth.is_file():
        raise BenchmarkInputError(f"{item.rgb}: its raw depth {item.depth} is missing")
    rgb = read_rgb(item.rgb)
    if item.depth.suffix == ".exr":
        raw = exr_depth(item.depth)
    else:
        image = read_gray(item.depth)
        if image.dtype != np.uint16:
            raise BenchmarkInputError(f"{item.depth}: raw depth PNGs are uint16 millimetres, got {image.dtype}")
        raw = image.astype(np.float32) / 1000.0
    same_size(str(item.rgb), rgb=rgb, depth=raw)
    check_units(raw, str(item.depth))
    size = (rgb.shape[1], rgb.shape[0])
    K = item.K_for(size)
    if K is None and size != tuple(model_size):
        raise BenchmarkInputError(
            f"{item.rgb}: {size[0]}x{size[1]} without intrinsics ({item.intrinsics} not found): the network works at "
            f"{model_size[0]}x{model_size[1]} in its own camera and has nothing to resample this frame by"
        )
    return Frame(item.name, rgb, raw, np.zeros_like(raw), np.zeros(raw.shape, bool), K=K)


def complete_frame(model, frame: Frame, K: np.ndarray, size: tuple[int, int], device) -> np.ndarray:
    """Completed depth (float32 metres) at the frame's own size and camera."""
    from generator.benchmark.training import predict  # noqa: PLC0415 - torch (the train extra) loads only when a network runs

    src_K = frame.K if frame.K is not None else K
    here = to_camera(Frame(frame.name, frame.rgb, frame.raw, frame.gt, frame.mask_tr, K=src_K), K, size)
    change = predict(model, [here], device)[0] - fill_holes(here.raw)
    back = from_camera(change, src_K, K, frame.size)
    return np.maximum(fill_holes(frame.raw) + back, 0.0).astype(np.float32)


def write_depth(out: Path, name: str, depth: np.ndarray, fmt: str) -> list[Path]:
    path = out / name
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    if fmt in ("png", "both"):
        mm = np.clip(np.rint(depth * 1000.0), 0, 65535).astype(np.uint16)
        written.append(path.with_name(path.name + ".png"))
        written[-1].write_bytes(encode_png(mm))
    if fmt in ("exr", "both"):
        written.append(path.with_name(path.name + ".exr"))
        write_exr(written[-1], {"Z": depth.astype(np.float32)})
    return written


def complete_folder(
    model_path: Path, in_dir: Path, out: Path, *, fmt: str = "png", device: str = "auto", overwrite: bool = False
) -> Iterator[tuple[int, int, InputFrame]]:
    """Complete every frame of ``in_dir`` into ``out``; yields (done, total, frame) as it goes. Every
    frame is read and checked before the first is written."""
    from generator.benchmark.checkpoint import load_model  # noqa: PLC0415 - torch (the train extra) loads only when a network runs
    from generator.benchmark.training import pick_device  # noqa: PLC0415 - torch (the train extra) loads only when a network runs

    if fmt not in FORMATS:
        raise BenchmarkInputError(f"--format {fmt!r}: one of {FORMATS}")
    torch_device = pick_device(device)
    model = load_model(model_path, torch_device)
    layout, items = find_inputs(in_dir)
    for item in items:  # fail before writing anything
        read_input(item, model.size)
    prepare_folder(out, overwrite, source=[in_dir], format="complete", resume=True)
    done = []
    for i, item in enumerate(items):
        frame = read_input(item, model.size)
        depth = complete_frame(model.model, frame, model.K, model.size, torch_device)
        files = write_depth(out, item.name, depth, fmt)
        done.append(
            {
                "frame": str(item.rgb),
                "depth": str(item.depth),
                "intrinsics": item.intrinsics,
                "output": [str(p.relative_to(out)) for p in files],
            }
        )
        yield i + 1, len(items), item
    (out / "completion.json").write_text(
        json.dumps(
            {
                "model": str(model_path),
                "architecture": model.architecture,
                "provenance": {k: v for k, v in model.provenance.items() if k not in ("validation", "recipe")},
                "layout": layout,
                "units": {"png": "uint16 millimetres, 0 = no depth", "exr": "float32 metres, channel Z"},
                "frames": done,
            },
            indent=1,
        )
    )
