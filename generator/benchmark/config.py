"""The benchmark's settings (torch-free, so bad flags fail before PyTorch is needed)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

# The reference network shipped in the repository (docs/benchmark.md says how it was made)
SHIPPED_MODEL = Path(__file__).parent / "models" / "depth_completion.pt"


@dataclass(frozen=True)
class TrainConfig:
    """One training run of the reference network; every field is part of a checkpoint's identity."""

    steps: int = 2000
    batch: int = 8
    lr: float = 1e-3  # Adam, cosine-decayed to 0 over `steps`
    width: int = 16  # U-Net channels at full resolution
    tr_weight: float = 4.0  # extra L1 weight on the transparent region
    crop: tuple[int, int] = (160, 96)  # random training crops (W, H); the network is fully convolutional
    seed: int = 0
    checkpoint_every: int = 250
    architecture: str = "gated"  # gated | residual (generator.benchmark.model)
    gate_weight: float = 0.1  # weight of the glass-mask cross-entropy (gated)
    augment: bool = True  # off-glass sensor dropout and camera look (generator.benchmark.augment)
    val_frames: int = 48  # the dataset's last frames, held out: checkpoints are selected on them


@dataclass(frozen=True)
class BenchmarkConfig:
    size: tuple[int, int] = (320, 180)  # the model's image size (W, H)
    device: str = "auto"  # auto | cpu | cuda
    split: str = "test"  # TransCG split scored
    limit: int | None = None  # training samples per dataset (None: all)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass(frozen=True)
class MaskTrainConfig:
    """One training run of the segmentation network (``opacify benchmark segmentation``); every field
    is part of a checkpoint's identity."""

    steps: int = 1500
    batch: int = 8
    lr: float = 1e-3  # Adam, cosine-decayed to 0 over `steps`
    width: int = 16  # U-Net channels at full resolution
    dice_weight: float = 1.0  # soft Dice next to the cross-entropy (generator.benchmark.model.mask_loss)
    crop: tuple[int, int] = (160, 96)  # random training crops (W, H)
    seed: int = 0
    checkpoint_every: int = 250
    augment: bool = True  # camera look (generator.benchmark.augment.camera_look), also on the held-out frames
    val_frames: int = 48  # the dataset's last frames, held out: they select the checkpoint and fit the colour baseline


@dataclass(frozen=True)
class SegmentationConfig:
    size: tuple[int, int] = (320, 180)  # the model's image size (W, H)
    device: str = "auto"  # auto | cpu | cuda
    split: str = "test"  # TransCG split scored
    limit: int | None = None  # training samples per dataset (None: all)
    train: MaskTrainConfig = field(default_factory=MaskTrainConfig)
