"""``opacify benchmark segmentation``: does Opacify's RGB transfer to real glass?

A small U-Net (``model.MaskUNet``) is trained on an Opacify dataset's ``transparent.png`` -> ``mask_tr``
(glass or not) and scored on real frames' transparent masks (IoU, precision, recall, DAVIS boundary F:
``masks``), next to two non-learned baselines: ``background`` (no glass anywhere) and ``colour: NAME``,
a threshold on the colour's difference from a blurred copy, its blur and threshold chosen on the
dataset's held-out synthetic frames. Real frames choose nothing.

The run is the depth benchmark's (``depth_completion``): the same real-folder readers and checks, one
camera for the whole run (the first dataset's median K at ``size``; every frame resampled into it),
``--compare``, eval-only ``--model``, a resumable run folder (``NAME/checkpoint.pt``, ``NAME/model.pt``),
``results.json`` and the report (``report.html``, ``report.md``, ``loss.png``, ``errors/<frame>.png``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from generator.benchmark.config import SegmentationConfig
from generator.benchmark.depth_completion import (
    _names,
    _read_real_checked,
    _real_record,
    model_camera,
    one_camera,
    require_torch,
)
from generator.benchmark.figures import mask_sheet, write_mask_report
from generator.benchmark.frames import Frame, to_camera
from generator.benchmark.masks import BOUNDARY_PX, PROBABILITY, ColourBaseline, fit_colour_baseline, score_masks
from generator.benchmark.synthetic import check_dataset
from generator.dataset.reader import read_samples
from generator.export.folder import prepare_folder
from generator.image_codecs import decode_png

NEEDED = ("transparent.png", "mask_tr.png", "meta.json")
FOLDER_FORMAT = "segmentation-benchmark"
SHEETS = 8  # real frames shown as mask overlays
BACKGROUND = "background"
BACKGROUND_TEXT = "no glass anywhere (IoU and recall 0 on every frame with glass; precision undefined)"


# -- the Opacify dataset: colour and Ω_tr only --------------------------------------------------------------


def check_mask_dataset(root: Path | str) -> dict:
    """The manifest of ``root`` (a folder or an fsspec URL), refusing a dataset without a member the
    segmentation network trains on."""
    return check_dataset(root, NEEDED, "outputs [transparent, mask_tr]")


def mask_frame(sample: dict) -> Frame:
    """One sample as a Frame: colour, Ω_tr, K (no depth: raw and ground truth are 0)."""
    mask = decode_png(sample["mask_tr.png"]) > 0
    zeros = np.zeros(mask.shape, np.float32)
    meta = json.loads(sample["meta.json"])
    rgb = decode_png(sample["transparent.png"])[..., :3]
    return Frame(sample["__key__"], rgb, zeros, zeros, mask, K=np.asarray(meta["K"], np.float64))


def read_mask_dataset(root: Path | str, limit: int | None = None) -> list[Frame]:
    """The first ``limit`` samples (all by default), in dataset order."""
    check_mask_dataset(root)
    frames = []
    for sample in read_samples(root):
        frames.append(mask_frame(sample))
        if limit is not None and len(frames) >= limit:
            break
    return frames


# -- real frames in the model's camera ------------------------------------------------------------------------


def real_in_camera(real: list[Frame], K: np.ndarray, size: tuple[int, int]) -> tuple[list[Frame], list[np.ndarray]]:
    """The real frames resampled into the model's camera, and per frame the pixels its picture covers
    (the rest is black, and every method's prediction there is background)."""
    frames, covered = [], []
    for f in real:
        frames.append(to_camera(f, K, size))
        ones = Frame(f.name, f.rgb, f.raw, np.ones_like(f.gt), f.mask_tr, K=f.K)
        covered.append(to_camera(ones, K, size).gt > 0)
    return frames, covered


def _base_predictions(frames: list[Frame]) -> dict[str, list[np.ndarray]]:
    return {BACKGROUND: [np.zeros(f.mask_tr.shape, bool) for f in frames]}


def _colour_predictions(colour: ColourBaseline, frames: list[Frame], covered: list[np.ndarray]) -> list[np.ndarray]:
    return [colour.predict(f.rgb) & c for f, c in zip(frames, covered, strict=True)]


def _model_predictions(model, frames: list[Frame], covered: list[np.ndarray], device) -> list[np.ndarray]:
    from generator.benchmark.mask_training import predict_masks  # noqa: PLC0415 - torch loads only when a network runs

    return [(p >= PROBABILITY) & c for p, c in zip(predict_masks(model, frames, device), covered, strict=True)]


def _colour_text(colour: ColourBaseline, name: str, frames: int, held_out: bool) -> str:
    where = "held-out" if held_out else "training (none held out)"
    return f"{colour.describe()}: blur and threshold chosen on {name}'s {frames} {where} synthetic frames"


def _summarise(config, device, real: dict, frames, camera, predictions, baselines, curves, info, out) -> dict:
    results = {method: score_masks(frames, preds, BOUNDARY_PX) for method, preds in predictions.items()}
    summary = {
        "config": asdict(config),
        "device": str(device),
        "real": real,
        "camera": {"K": np.asarray(camera).tolist(), "size": list(config.size)},
        "datasets": info,
        "baselines": baselines,
        "boundary_px": BOUNDARY_PX,
        "probability": PROBABILITY,
        "results": results,
    }
    sheets = {
        f.name: mask_sheet(
            f, {m: p[i] for m, p in predictions.items()}, {m: r["frames"][f.name] for m, r in results.items()}
        )
        for i, f in enumerate(frames[:SHEETS])
    }
    summary["report"] = str(write_mask_report(out, summary, sheets, curves))
    return summary


def _train_one(name, root, manifest, frames, camera, config, out, device, emit, command) -> tuple:
    """One dataset: held-out split, colour baseline fit, training; returns (model, colour, info, losses)."""
    from generator.benchmark.checkpoint import MODEL_FILE, save_mask_model  # noqa: PLC0415 - torch loads only when a network runs
    from generator.benchmark.mask_training import MaskData, train_masks  # noqa: PLC0415 - torch loads only when a network runs
    from generator.benchmark.model import parameter_count  # noqa: PLC0415 - torch loads only when a network runs

    tc = config.train
    data = MaskData.of([to_camera(f, camera, config.size) for f in frames], tc.val_frames, tc.seed, tc.augment)
    fit_frames = data.val or data.train
    colour, colour_iou = fit_colour_baseline(fit_frames)
    emit({"event": "train", "name": name, "steps": tc.steps})
    start = time.perf_counter()
    result = train_masks(
        data,
        tc,
        out / name,
        device,
        on_step=lambda step, loss: emit({"event": "step", "name": name, "step": step, "loss": loss}),
    )
    seconds = time.perf_counter() - start
    colour_info = colour.to_dict() | {"fitted_on": len(fit_frames), "held_out": bool(data.val)}
    colour_info["synthetic_iou"] = colour_iou
    provenance = {
        "name": name,
        "dataset": str(root),
        "recipe": {k: manifest["recipe"][k] for k in ("name", "seed")} | {"recipe": manifest["recipe"]},
        "samples": len(frames),
        "seed": tc.seed,
        "command": command,
        "train": asdict(tc),
        "selected_step": result.selected_step,
        "validation": result.validation,
        "colour_baseline": colour_info,
    }
    model_path = save_mask_model(
        out / name / MODEL_FILE, result.model, tc.width, camera, config.size, colour_info, provenance
    )
    info = {
        "path": str(root),
        "samples": len(frames),
        "train_frames": len(data.train),
        "val_frames": len(data.val),
        "parameters": parameter_count(result.model),
        "train_seconds_this_run": round(seconds, 1),
        "final_loss": float(np.mean(result.losses[-50:])),
        "selected_step": result.selected_step,
        "validation": result.validation,
        "colour_baseline": colour_info,
        "model": str(model_path),
    }
    return result.model, colour, info, result.losses, _colour_text(colour, name, len(fit_frames), bool(data.val))


def run_segmentation(
    datasets: list[Path],
    real_dir: Path,
    out: Path,
    config: SegmentationConfig | None = None,
    *,
    overwrite: bool = False,
    on_event: Callable[[dict], None] | None = None,
    command: str = "",
) -> dict:
    """Train one segmentation network per dataset (same budget and seed), score all on ``real_dir`` next
    to the baselines; returns the summary. Each dataset's run folder gets its ``model.pt``."""
    config = config or SegmentationConfig()
    emit = on_event or (lambda event: None)
    layout, real = _read_real_checked(real_dir, config)
    manifests = [check_mask_dataset(d) for d in datasets]
    require_torch()
    from generator.benchmark.training import pick_device  # noqa: PLC0415 - torch loads only when a network runs

    device = pick_device(config.device)
    prepare_folder(out, overwrite, source=[*datasets, real_dir], format=FOLDER_FORMAT, resume=True)
    camera, frames_real, covered = None, [], []
    predictions: dict[str, list[np.ndarray]] = {}
    baselines = {BACKGROUND: BACKGROUND_TEXT}
    curves, info = {}, {}
    for name, root, manifest in zip(_names(datasets), datasets, manifests, strict=True):
        emit({"event": "stage", "text": f"reading {root}"})
        frames = read_mask_dataset(root, config.limit)
        if camera is None:
            camera = model_camera(frames, config.size)
            frames_real, covered = real_in_camera(real, camera, config.size)
            predictions.update(_base_predictions(frames_real))
        model, colour, info[name], curves[name], text = _train_one(
            name, root, manifest, frames, camera, config, out, device, emit, command
        )
        baselines[f"colour: {name}"] = text
        predictions[f"colour: {name}"] = _colour_predictions(colour, frames_real, covered)
        predictions[f"model: {name}"] = _model_predictions(model, frames_real, covered, device)
    real_info = _real_record(real_dir, layout, real)
    return _summarise(config, device, real_info, frames_real, camera, predictions, baselines, curves, info, out)


def evaluate_mask_models(
    model_paths: list[Path],
    real_dir: Path,
    out: Path,
    config: SegmentationConfig | None = None,
    *,
    overwrite: bool = False,
    on_event: Callable[[dict], None] | None = None,
) -> dict:
    """Eval-only: score segmentation model files (and the colour baseline each holds) on ``real_dir``,
    in the first model's camera."""
    config = config or SegmentationConfig()
    emit = on_event or (lambda event: None)
    require_torch()
    from generator.benchmark.checkpoint import load_mask_model  # noqa: PLC0415 - torch loads only when a network runs
    from generator.benchmark.training import pick_device  # noqa: PLC0415 - torch loads only when a network runs

    device = pick_device(config.device)
    models = [load_mask_model(p, device) for p in model_paths]
    first = one_camera(model_paths, models)
    config = replace(config, size=first.size)
    layout, real = _read_real_checked(real_dir, config)
    prepare_folder(out, overwrite, source=[real_dir], format=FOLDER_FORMAT, resume=True)
    frames, covered = real_in_camera(real, first.K, first.size)
    predictions = _base_predictions(frames)
    baselines = {BACKGROUND: BACKGROUND_TEXT}
    info = {}
    for name, path, m in zip(_names([Path(m.name) for m in models]), model_paths, models, strict=True):
        emit({"event": "stage", "text": f"scoring {path}"})
        colour = ColourBaseline.of(m.colour)
        held_out = bool(m.colour.get("held_out", True))
        baselines[f"colour: {name}"] = _colour_text(colour, name, int(m.colour.get("fitted_on", 0)), held_out)
        predictions[f"colour: {name}"] = _colour_predictions(colour, frames, covered)
        predictions[f"model: {name}"] = _model_predictions(m.model, frames, covered, device)
        info[name] = {
            "model": str(path),
            "architecture": m.model.architecture,
            "width": m.width,
            "colour_baseline": m.colour,
            "provenance": {k: v for k, v in m.provenance.items() if k not in ("validation", "recipe")},
        }
    real_info = _real_record(real_dir, layout, real)
    return _summarise(config, device, real_info, frames, first.K, predictions, baselines, {}, info, out)
