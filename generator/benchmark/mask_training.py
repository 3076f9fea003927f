"""Training and inference of the segmentation network (``opacify benchmark segmentation``), on the
depth benchmark's loop (``training.fit``): seeded, resumable from ``checkpoint.pt``, each step's
batch, crop, flip and camera look drawn from ``numpy.random.default_rng([seed, step])``.

The dataset's last ``val_frames`` frames are held out, with the camera look applied once (seeded)
when augmenting, as the real frames are compressed webcam pictures; every ``checkpoint_every`` steps
the network is scored on them and the checkpoint kept is the one with the highest held-out mean IoU.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from generator.benchmark.augment import camera_look
from generator.benchmark.config import MaskTrainConfig
from generator.benchmark.frames import Frame
from generator.benchmark.masks import PROBABILITY, rgb_inputs, score_masks
from generator.benchmark.model import MaskUNet, mask_loss
from generator.benchmark.training import TrainResult, batch_frames, fit


def _with_rgb(frame: Frame, rgb: np.ndarray) -> Frame:
    return Frame(frame.name, rgb, frame.raw, frame.gt, frame.mask_tr, frame.mask_obj, frame.K)


@dataclass
class MaskData:
    """Training and held-out frames at the model's size, in its camera."""

    train: list[Frame]
    val: list[Frame]  # the camera look applied once (seeded) when augmenting
    fingerprint: str  # which frames, in which order

    @classmethod
    def of(cls, frames: list[Frame], val_frames: int = 0, seed: int = 0, augment: bool = True) -> MaskData:
        n_val = min(val_frames, len(frames) // 5)
        train, val = frames[: len(frames) - n_val], frames[len(frames) - n_val :]
        if augment:
            val = [_with_rgb(f, camera_look(f.rgb, np.random.default_rng([seed, 2**31, i]))) for i, f in enumerate(val)]
        digest = hashlib.sha256("\n".join(f.name for f in frames).encode()).hexdigest()[:16]
        return cls(train=train, val=val, fingerprint=f"{len(frames)}:{n_val}:{digest}")


def _batch(data: MaskData, config: MaskTrainConfig, step: int, device: torch.device):
    rng, frames = batch_frames(data.train, config, step)
    xs, ys = [], []
    for f in frames:
        xs.append(rgb_inputs(camera_look(f.rgb, rng) if config.augment else f.rgb))
        ys.append(f.mask_tr)
    stack = lambda arrays: torch.from_numpy(np.stack(arrays)).to(device)  # noqa: E731
    return stack(xs), stack(ys)


def validate_masks(model, frames: list[Frame], device: torch.device) -> dict:
    """The network's mean held-out scores (IoU, precision, recall, boundary F), as ``model_<metric>``."""
    scores = score_masks(frames, [p >= PROBABILITY for p in predict_masks(model, frames, device)])["mean"]
    return {f"model_{k}": v for k, v in scores.items()}


def _better(entry: dict, best: dict | None) -> bool:
    """The higher held-out mean IoU (the earlier checkpoint on a tie); without held-out frames the latest."""
    return best is None or "model_iou" not in entry or entry["model_iou"] > best["model_iou"]


def train_masks(
    data: MaskData,
    config: MaskTrainConfig,
    run_dir: Path,
    device: torch.device,
    on_step: Callable[[int, float], None] | None = None,
) -> TrainResult:
    """Train (or resume) the segmentation network in ``run_dir``; the result holds the selected checkpoint."""
    torch.manual_seed(config.seed)
    model = MaskUNet(config.width).to(device)

    def step_loss(model: torch.nn.Module, step: int) -> torch.Tensor:
        x, y = _batch(data, config, step, device)
        return mask_loss(model(x), y, config.dice_weight)

    return fit(
        model,
        config,
        {"config": asdict(config), "data": data.fingerprint},
        run_dir,
        device,
        step_loss,
        lambda model: validate_masks(model, data.val, device) if data.val else {},
        _better,
        on_step,
    )


@torch.no_grad()
def predict_masks(model, frames: list[Frame], device: torch.device) -> list[np.ndarray]:
    """Glass probability (float32 0-1) of every pixel of each frame, at the frame's size."""
    model.eval()
    out = []
    for frame in frames:
        x = torch.from_numpy(rgb_inputs(frame.rgb))[None].to(device)
        out.append(torch.sigmoid(model(x))[0].cpu().numpy().astype(np.float32))
    return out
