"""Training and inference of the reference network: seeded, resumable from ``checkpoint.pt``.

Each step's batch, crop and augmentation come from ``numpy.random.default_rng([seed, step])``, so a
run resumed from a checkpoint draws exactly the batches the uninterrupted run would have drawn.
The dataset's last ``val_frames`` frames are held out: every ``checkpoint_every`` steps the network
is scored on them (synthetic, never real), and the checkpoint kept for prediction is the one with the
lowest held-out Ω_tr RMSE among those no worse than hole filling by more than 5 % on the whole image.
``fit`` is the loop itself, given a loss and a held-out score: the segmentation benchmark trains with it too.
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

from generator.benchmark.augment import camera_look, sensor_dropout
from generator.benchmark.config import TrainConfig
from generator.benchmark.frames import BenchmarkInputError, Frame, fill_holes, network_inputs
from generator.benchmark.model import build_model, loss_fn

CHECKPOINT = "checkpoint.pt"
WHOLE_IMAGE_SLACK = 1.05  # a held-out checkpoint may be this much worse than filling on the whole image


@dataclass
class TrainData:
    """The training and held-out frames, all at the model's size and in its camera."""

    train: list[Frame]
    val: list[Frame]  # with the augmentation's dropout applied once (seeded), like real raw depth
    fingerprint: str  # which frames, in which order

    @classmethod
    def of(cls, frames: list[Frame], val_frames: int = 0, seed: int = 0) -> TrainData:
        n_val = min(val_frames, len(frames) // 5)
        train, val = frames[: len(frames) - n_val], frames[len(frames) - n_val :]
        val = [
            _with_raw(f, sensor_dropout(f.raw, f.rgb, f.gt, f.mask_tr, f.K, np.random.default_rng([seed, 2**31, i])))
            for i, f in enumerate(val)
        ]
        digest = hashlib.sha256("\n".join(f.name for f in frames).encode()).hexdigest()[:16]
        return cls(train=train, val=val, fingerprint=f"{len(frames)}:{n_val}:{digest}")


def _with_raw(frame: Frame, raw: np.ndarray) -> Frame:
    return Frame(frame.name, frame.rgb, raw, frame.gt, frame.mask_tr, frame.mask_obj, frame.K)


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise BenchmarkInputError("--device cuda: torch sees no CUDA device")
    return torch.device(name)


def _crop(frame: Frame, rows: slice, cols: slice, flip: bool) -> Frame:
    def cut(a):
        a = a[rows, cols]
        return np.ascontiguousarray(a[:, ::-1] if flip else a)

    K = frame.K.copy() if frame.K is not None else np.eye(3)
    return Frame(frame.name, cut(frame.rgb), cut(frame.raw), cut(frame.gt), cut(frame.mask_tr), None, K)


def batch_frames(train: list[Frame], config, step: int):
    """(rng, the step's cropped and flipped training frames): which frames, flips and crop window come
    from the step's own seeded stream, so a resumed run draws the same batches; `rng` goes on to
    draw the augmentation."""
    rng = np.random.default_rng([config.seed, step])
    n = len(train)
    idx = rng.choice(n, size=config.batch, replace=n < config.batch)
    flips = rng.random(config.batch) < 0.5
    W, H = train[0].size
    cw, ch = min(config.crop[0], W), min(config.crop[1], H)
    left, top = int(rng.integers(0, W - cw + 1)), int(rng.integers(0, H - ch + 1))
    rows, cols = slice(top, top + ch), slice(left, left + cw)
    return rng, [_crop(train[i], rows, cols, bool(flip)) for i, flip in zip(idx, flips, strict=True)]


def _batch(data: TrainData, config: TrainConfig, step: int, device: torch.device):
    rng, frames = batch_frames(data.train, config, step)
    xs, gts, trs = [], [], []
    for f in frames:
        if config.augment:
            f = _with_raw(f, sensor_dropout(f.raw, f.rgb, f.gt, f.mask_tr, f.K, rng))
            f = Frame(f.name, camera_look(f.rgb, rng), f.raw, f.gt, f.mask_tr, None, f.K)
        else:  # the first reference's colour gain and offset
            rgb = f.rgb.astype(np.float32) * rng.uniform(0.8, 1.2) + 255 * rng.uniform(-0.3, 0.3) * 0.25
            f = Frame(f.name, np.clip(rgb, 0, 255).astype(np.uint8), f.raw, f.gt, f.mask_tr, None, f.K)
        xs.append(network_inputs(f))
        gts.append(f.gt)
        trs.append(f.mask_tr)
    stack = lambda arrays: torch.from_numpy(np.stack(arrays)).to(device)  # noqa: E731
    return stack(xs), stack(gts).float(), stack(trs)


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


def _rmse(pred: np.ndarray, gt: np.ndarray, region: np.ndarray) -> float | None:
    m = region & (gt > 0)
    return float(np.sqrt(np.mean((pred[m] - gt[m]) ** 2))) if m.any() else None


def validate(model, frames: list[Frame], device: torch.device) -> dict:
    """Mean per-frame RMSE of the network and of hole filling on the held-out frames (Ω_tr, all)."""
    preds = predict(model, frames, device)
    out = {}
    for name, region_of in (("tr", lambda f: f.mask_tr), ("all", lambda f: np.ones_like(f.mask_tr))):
        for method, values in (("model", preds), ("filled", [fill_holes(f.raw) for f in frames])):
            scores = [_rmse(p, f.gt, region_of(f)) for p, f in zip(values, frames, strict=True)]
            scores = [s for s in scores if s is not None]
            out[f"{method}_{name}_rmse"] = float(np.mean(scores)) if scores else float("nan")
    return out


def _acceptable(entry: dict) -> bool:
    return entry["model_all_rmse"] <= WHOLE_IMAGE_SLACK * entry["filled_all_rmse"]


def _better(entry: dict, best: dict | None) -> bool:
    """Held-out selection: acceptable on the whole image first, then the lower Ω_tr RMSE (the
    lower whole-image RMSE while none is acceptable). Without held-out frames the latest wins."""
    if best is None or "model_tr_rmse" not in entry:
        return True
    if _acceptable(entry) != _acceptable(best):
        return _acceptable(entry)
    key = "model_tr_rmse" if _acceptable(entry) else "model_all_rmse"
    return entry[key] < best[key]


@dataclass
class TrainResult:
    model: torch.nn.Module  # the selected checkpoint's weights
    losses: list[float]  # every step's training loss
    validation: list[dict]  # held-out scores at each checkpoint, with its "step"
    selected_step: int


def train(
    data: TrainData,
    config: TrainConfig,
    run_dir: Path,
    device: torch.device,
    on_step: Callable[[int, float], None] | None = None,
) -> TrainResult:
    """Train (or resume) the network in ``run_dir``; the result holds the selected checkpoint."""
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    model = build_model(config.architecture, config.width).to(device)

    def step_loss(model: torch.nn.Module, step: int) -> torch.Tensor:
        x, gt, tr = _batch(data, config, step, device)
        return loss_fn(model, x, gt, tr, config.tr_weight, config.gate_weight)

    return fit(
        model,
        config,
        {"config": asdict(config), "data": data.fingerprint},
        run_dir,
        device,
        step_loss,
        lambda model: validate(model, data.val, device) if data.val else {},
        _better,
        on_step,
    )


def fit(
    model: torch.nn.Module,
    config,
    identity: dict,
    run_dir: Path,
    device: torch.device,
    step_loss: Callable[[torch.nn.Module, int], torch.Tensor],
    evaluate: Callable[[torch.nn.Module], dict],
    better: Callable[[dict, dict | None], bool],
    on_step: Callable[[int, float], None] | None = None,
) -> TrainResult:
    """The loop both benchmarks train with, resumable from ``run_dir/checkpoint.pt``.

    ``model`` comes seeded and built; ``config`` has ``steps``, ``lr`` (Adam, cosine-decayed to 0) and
    ``checkpoint_every``; ``identity`` ({"config": ..., "data": fingerprint}) is what a checkpoint must
    match to be resumed. ``step_loss(model, step)`` draws step ``step``'s batch (seeded by the step, so a
    resumed run draws the same batches) and returns its loss; every ``checkpoint_every`` steps and at the
    end ``evaluate(model)`` scores the held-out frames and ``better(entry, best)`` keeps the selected one."""
    run_dir.mkdir(parents=True, exist_ok=True)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1 + math.cos(math.pi * min(step, config.steps) / config.steps))
    )
    losses: list[float] = []
    history: list[dict] = []
    best: dict | None = None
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
        losses, history, best = list(state["losses"]), list(state["validation"]), state["best"]
    for step in range(len(losses), config.steps):
        model.train()
        loss = step_loss(model, step)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
        done = step + 1
        if done % config.checkpoint_every == 0 or done == config.steps:
            entry = {"step": done, **evaluate(model)}
            history.append(entry)
            if better(entry, best and best["scores"]):
                best = {"scores": entry, "model": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}}
            _save(
                checkpoint,
                {
                    "identity": identity,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "schedule": schedule.state_dict(),
                    "losses": losses,
                    "validation": history,
                    "best": best,
                },
            )
        if on_step:
            on_step(done, losses[-1])
    model.load_state_dict(best["model"])
    return TrainResult(model, losses, history, best["scores"]["step"])


@torch.no_grad()
def predict(model, frames: list[Frame], device: torch.device) -> list[np.ndarray]:
    """Completed depth (float32 metres) of each frame, at the frame's size."""
    model.eval()
    out = []
    for frame in frames:
        x = torch.from_numpy(network_inputs(frame))[None].to(device)
        out.append(model(x)[0].clamp_min(0).cpu().numpy().astype(np.float32))
    return out
