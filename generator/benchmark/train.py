"""Training and inference of the reference network: seeded, resumable from ``checkpoint.pt``.

Each step's batch and augmentation (horizontal flip, colour gain/offset) come from
``numpy.random.default_rng([seed, step])``, so a run resumed from a checkpoint draws exactly the
batches the uninterrupted run would have drawn.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from generator.benchmark.config import TrainConfig
from generator.benchmark.frames import BenchmarkInputError, Frame, network_inputs
from generator.benchmark.model import DepthUNet, loss_fn

CHECKPOINT = "checkpoint.pt"


@dataclass
class TrainData:
    """The training frames stacked as tensors at the model's size."""

    x: torch.Tensor  # (N, 5, H, W) network_inputs
    gt: torch.Tensor  # (N, H, W) metres
    mask_tr: torch.Tensor  # (N, H, W) bool
    fingerprint: str  # which frames, in which order

    @classmethod
    def of(cls, frames: list[Frame]) -> TrainData:
        digest = hashlib.sha256("\n".join(f.name for f in frames).encode()).hexdigest()[:16]
        return cls(
            x=torch.from_numpy(np.stack([network_inputs(f) for f in frames])),
            gt=torch.from_numpy(np.stack([f.gt for f in frames]).astype(np.float32)),
            mask_tr=torch.from_numpy(np.stack([f.mask_tr for f in frames])),
            fingerprint=f"{len(frames)}:{digest}",
        )


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise BenchmarkInputError("--device cuda: torch sees no CUDA device")
    return torch.device(name)


def _batch(data: TrainData, config: TrainConfig, step: int, device: torch.device):
    rng = np.random.default_rng([config.seed, step])
    n = data.x.shape[0]
    idx = torch.from_numpy(rng.choice(n, size=config.batch, replace=n < config.batch))
    flip = torch.from_numpy(rng.random(config.batch) < 0.5)
    gain = torch.from_numpy(rng.uniform(0.8, 1.2, config.batch).astype(np.float32))
    offset = torch.from_numpy(rng.uniform(-0.3, 0.3, config.batch).astype(np.float32))
    H, W = data.x.shape[-2:]
    cw, ch = min(config.crop[0], W), min(config.crop[1], H)
    left, top = int(rng.integers(0, W - cw + 1)), int(rng.integers(0, H - ch + 1))
    rows, cols = slice(top, top + ch), slice(left, left + cw)
    x = data.x[idx, :, rows, cols]  # advanced indexing: a copy of just the crops
    gt, tr = data.gt[idx, rows, cols], data.mask_tr[idx, rows, cols]
    x[:, :3] = x[:, :3] * gain[:, None, None, None] + offset[:, None, None, None]
    x[flip], gt[flip], tr[flip] = x[flip].flip(-1), gt[flip].flip(-1), tr[flip].flip(-1)
    return x.to(device), gt.to(device), tr.to(device)


def _save(path: Path, state: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def _difference(stored: dict, wanted: dict) -> str:
    parts = [
        f"{k}={stored['config'].get(k)} there, {v} here"
        for k, v in wanted["config"].items()
        if stored["config"].get(k) != v
    ]
    if stored["data"] != wanted["data"]:
        parts.append(f"trained on frames {stored['data']}, these are {wanted['data']}")
    return "; ".join(parts)


def train(
    data: TrainData,
    config: TrainConfig,
    run_dir: Path,
    device: torch.device,
    on_step: Callable[[int, float], None] | None = None,
) -> tuple[DepthUNet, list[float]]:
    """Train (or resume) the network in ``run_dir``; returns it and the loss of every step."""
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    model = DepthUNet(config.width).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1 + math.cos(math.pi * min(step, config.steps) / config.steps))
    )
    identity = {"config": asdict(config), "data": data.fingerprint}
    losses: list[float] = []
    checkpoint = run_dir / CHECKPOINT
    if checkpoint.is_file():
        state = torch.load(checkpoint, map_location=device, weights_only=False)
        if state["identity"] != identity:
            raise BenchmarkInputError(
                f"{checkpoint} belongs to another run ({_difference(state['identity'], identity)}): "
                "pass --overwrite or another --out"
            )
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        losses = list(state["losses"])
    model.train()
    for step in range(len(losses), config.steps):
        x, gt, tr = _batch(data, config, step, device)
        loss = loss_fn(model(x), gt, tr, config.tr_weight)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
        done = step + 1
        if done % config.checkpoint_every == 0 or done == config.steps:
            _save(
                checkpoint,
                {
                    "identity": identity,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "schedule": schedule.state_dict(),
                    "losses": losses,
                },
            )
        if on_step:
            on_step(done, losses[-1])
    return model, losses


@torch.no_grad()
def predict(model: DepthUNet, frames: list[Frame], device: torch.device) -> list[np.ndarray]:
    """Completed depth (float32 metres) of each frame, at the frame's size."""
    model.eval()
    out = []
    for frame in frames:
        x = torch.from_numpy(network_inputs(frame))[None].to(device)
        out.append(model(x)[0].clamp_min(0).cpu().numpy().astype(np.float32))
    return out
