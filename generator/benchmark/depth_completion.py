"""``opacify benchmark depth-completion``: train the reference network on Opacify datasets, score it
on real frames next to the raw sensor, write the report.

Every input is checked before any training: the real folder's layout and units, each dataset's
members, the frames' intrinsics. One camera serves the whole run (the first dataset's median K at
``size``): training frames and real frames are resampled to it (``frames.to_camera``), so two
datasets compared with ``--compare`` are scored on the very same pixels.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from generator.benchmark.config import BenchmarkConfig
from generator.benchmark.figures import error_sheet, write_report
from generator.benchmark.frames import BenchmarkInputError, Frame, check_resamplable, to_camera
from generator.benchmark.real import layout_of, read_real
from generator.benchmark.scoring import BASELINES, baseline_predictions, relative_gain, score
from generator.benchmark.synthetic import check_dataset, median_K, read_dataset
from generator.dataset.target import is_url
from generator.export.folder import prepare_folder
from generator.scene.view.camera import resized_K

SHEETS = 4  # real frames shown as error maps


def require_torch() -> None:
    if importlib.util.find_spec("torch") is None:
        raise BenchmarkInputError(
            "the benchmark trains with PyTorch, which is not installed: pip install -e '.[train]'"
        )


def model_camera(frames: list[Frame], size: tuple[int, int]) -> np.ndarray:
    """The median K of the training frames, rescaled to ``size`` (their own size -> size)."""
    return resized_K(median_K(frames), frames[0].size, size)


def _names(paths: list[Path | str]) -> list[str]:
    """One run-folder name per dataset: its folder's name (a URL's last part), numbered when two share one
    (a/dc, s3://b/dc -> dc, dc-2)."""
    names: list[str] = []
    for p in paths:
        base = (p.rstrip("/").rsplit("/", 1)[-1] if is_url(p) else Path(p).resolve().name) or "dataset"
        name, n = base, 1
        while name in names:
            n += 1
            name = f"{base}-{n}"
        names.append(name)
    return names


def _gains(results: dict) -> dict:
    return {
        m: {
            "tr_rmse": relative_gain(results["raw"], r, "tr"),
            "all_rmse": relative_gain(results["raw"], r, "all"),
            "tr_rmse_vs_filled": relative_gain(results["filled"], r, "tr"),
            "all_rmse_vs_filled": relative_gain(results["filled"], r, "all"),
        }
        for m, r in results.items()
        if m != "raw"
    }


def _real_record(real_dir, layout: str, real: list) -> dict:
    """What results.json says of the real frames: where, which layout, how many, their names."""
    return {"folder": str(real_dir), "layout": layout, "frames": len(real), "names": [f.name for f in real]}


def _summarise(config, device, real: dict, real_frames, camera, predictions, curves, info, out) -> dict:
    results = {method: score(real_frames, preds) for method, preds in predictions.items()}
    summary = {
        "config": asdict(config),
        "device": str(device),
        "real": real,
        "camera": {"K": np.asarray(camera).tolist(), "size": list(config.size)},
        "datasets": info,
        "baselines": BASELINES,
        "results": results,
        "gain_vs_raw": _gains(results),
    }
    sheets = {
        f.name: error_sheet(f, {m: p[i] for m, p in predictions.items()}) for i, f in enumerate(real_frames[:SHEETS])
    }
    summary["report"] = str(write_report(out, summary, sheets, curves))
    return summary


def _read_real_checked(real_dir: Path, config: BenchmarkConfig) -> tuple[str, list[Frame]]:
    layout = layout_of(real_dir)
    real = read_real(real_dir, config.split)
    for frame in real:
        check_resamplable(frame, config.size)
    return layout, real


def run_benchmark(
    datasets: list[Path],
    real_dir: Path,
    out: Path,
    config: BenchmarkConfig | None = None,
    *,
    overwrite: bool = False,
    on_event: Callable[[dict], None] | None = None,
    command: str = "",
) -> dict:
    """Train one model per dataset (same budget and seed), score all on ``real_dir``; returns the summary.
    Each dataset's run folder gets the selected network as ``model.pt`` (``--model`` reads it)."""
    config = config or BenchmarkConfig()
    emit = on_event or (lambda event: None)
    layout, real = _read_real_checked(real_dir, config)
    manifests = [check_dataset(d) for d in datasets]
    require_torch()
    from generator.benchmark.checkpoint import MODEL_FILE, save_model  # noqa: PLC0415 - torch (the train extra) loads only when a network runs
    from generator.benchmark.model import parameter_count  # noqa: PLC0415 - torch (the train extra) loads only when a network runs
    from generator.benchmark.training import TrainData, pick_device, predict, train  # noqa: PLC0415 - torch (the train extra) loads only when a network runs

    train_config = config.train
    device = pick_device(config.device)
    prepare_folder(out, overwrite, source=[*datasets, real_dir], format="benchmark", resume=True)
    names = _names(datasets)
    camera = None
    real_frames: list[Frame] = []
    predictions: dict[str, list[np.ndarray]] = {}
    curves, info = {}, {}
    for name, root, manifest in zip(names, datasets, manifests, strict=True):
        emit({"event": "stage", "text": f"reading {root}"})
        frames = read_dataset(root, config.limit)
        if camera is None:
            camera = model_camera(frames, config.size)
            real_frames = [to_camera(f, camera, config.size) for f in real]
            predictions.update(baseline_predictions(real_frames))
        data = TrainData.of(
            [to_camera(f, camera, config.size) for f in frames], train_config.val_frames, train_config.seed
        )
        emit({"event": "train", "name": name, "steps": train_config.steps})
        start = time.perf_counter()
        result = train(
            data,
            train_config,
            out / name,
            device,
            on_step=lambda step, loss, name=name: emit({"event": "step", "name": name, "step": step, "loss": loss}),
        )
        seconds = time.perf_counter() - start
        predictions[f"model: {name}"] = predict(result.model, real_frames, device)
        curves[name] = result.losses
        provenance = {
            "name": name,
            "dataset": str(root),
            "recipe": {k: manifest["recipe"][k] for k in ("name", "seed")} | {"recipe": manifest["recipe"]},
            "samples": len(frames),
            "seed": train_config.seed,
            "command": command,
            "train": asdict(train_config),
            "selected_step": result.selected_step,
            "validation": result.validation,
        }
        model_path = save_model(
            out / name / MODEL_FILE, result.model, train_config.width, camera, config.size, provenance
        )
        info[name] = {
            "path": str(root),
            "samples": len(frames),
            "train_frames": len(data.train),
            "val_frames": len(data.val),
            "parameters": parameter_count(result.model),
            "train_seconds_this_run": round(seconds, 1),
            "final_loss": float(np.mean(result.losses[-50:])),
            "selected_step": result.selected_step,
            "validation": result.validation,
            "model": str(model_path),
        }
    real_info = _real_record(real_dir, layout, real)
    return _summarise(config, device, real_info, real_frames, camera, predictions, curves, info, out)


def one_camera(model_paths: list[Path], models: list):
    """The first of `models`, once every one has its camera (K and size): eval-only scores them all in it."""
    first = models[0]
    for path, m in zip(model_paths, models, strict=True):
        if m.size != first.size or not np.allclose(m.K, first.K):
            raise BenchmarkInputError(
                f"--model {path}: its camera differs from {model_paths[0]}'s; score them in two runs"
            )
    return first


def evaluate_models(
    model_paths: list[Path],
    real_dir: Path,
    out: Path,
    config: BenchmarkConfig | None = None,
    *,
    overwrite: bool = False,
    on_event: Callable[[dict], None] | None = None,
) -> dict:
    """Eval-only: score trained model files on ``real_dir`` next to the baselines, in the first model's camera."""
    config = config or BenchmarkConfig()
    emit = on_event or (lambda event: None)
    require_torch()
    from generator.benchmark.checkpoint import load_model  # noqa: PLC0415 - torch (the train extra) loads only when a network runs
    from generator.benchmark.training import pick_device, predict  # noqa: PLC0415 - torch (the train extra) loads only when a network runs

    device = pick_device(config.device)
    models = [load_model(p, device) for p in model_paths]
    first = one_camera(model_paths, models)
    config = replace(config, size=first.size)
    layout, real = _read_real_checked(real_dir, config)
    prepare_folder(out, overwrite, source=[real_dir], format="benchmark", resume=True)
    real_frames = [to_camera(f, first.K, first.size) for f in real]
    predictions = baseline_predictions(real_frames)
    info = {}
    for name, path, m in zip(_names([Path(p).with_suffix("") for p in model_paths]), model_paths, models, strict=True):
        emit({"event": "stage", "text": f"scoring {path}"})
        predictions[f"model: {name}"] = predict(m.model, real_frames, device)
        info[name] = {
            "model": str(path),
            "architecture": m.architecture,
            "width": m.width,
            "provenance": {k: v for k, v in m.provenance.items() if k not in ("validation", "recipe")},
        }
    real_info = _real_record(real_dir, layout, real)
    return _summarise(config, device, real_info, real_frames, first.K, predictions, {}, info, out)
