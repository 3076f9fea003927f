"""The reference depth-completion networks (torch, the optional ``train`` extra).

Both share one body: a compact U-Net in the spirit of the published transparent-object baselines
(TransCG's DFNet, ClearGrasp's refinement), four resolutions, two 3x3 conv + BatchNorm + ReLU blocks
per level, bilinear up-sampling with skip connections, ``width`` channels at full resolution. Both
start from the hole-filled raw depth (``frames.fill_holes``): an untrained network returns the
non-learned baseline.

``gated`` (the default, what the shipped checkpoint is): correct where the sensor is unreliable,
trust it where it is not. Two heads: a glass probability ``p`` (supervised by ``mask_tr``, as
ClearGrasp's mask head) and a correction in metres; the output is ``filled + p * correction``.
Off the glass ``p`` is ~0, so a wall or a floor the renders never showed keeps the sensor's own depth;
on the glass the correction is metric (a bottle is a few cm deep wherever the room's walls are).
Depth enters shifted by the frame's median raw depth, so it sees shapes, not the room's distance.

``residual`` (the first reference): one head, a correction relative to each frame's mean raw depth
(scale-equivariant). Harmless on real frames, and it transfers nothing: kept as a row to compare.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from generator.benchmark.frames import INPUT_CHANNELS

LEVELS = 4
ARCHITECTURES = ("gated", "residual")
CORRECTION_M = 0.1  # the correction head's unit: its outputs are ~1 for a 10 cm error
GATE_BIAS = -4.0  # an untrained gate is ~2 % open


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class UNetBody(nn.Module):
    """(B, C, H, W) -> (B, width, H, W) features; any H, W (padded to a multiple of 2^(LEVELS-1))."""

    def __init__(self, cin: int, width: int):
        super().__init__()
        chans = [width * 2**i for i in range(LEVELS)]
        self.down = nn.ModuleList()
        for c in chans:
            self.down.append(_block(cin, c))
            cin = c
        self.up = nn.ModuleList(_block(chans[i + 1] + chans[i], chans[i]) for i in reversed(range(LEVELS - 1)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        m = 2 ** (LEVELS - 1)
        y = F.pad(x, (0, (-w) % m, 0, (-h) % m), mode="replicate")
        skips = []
        for i, block in enumerate(self.down):
            y = block(y if i == 0 else F.max_pool2d(y, 2))
            skips.append(y)
        for block, skip in zip(self.up, reversed(skips[:-1]), strict=True):
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = block(torch.cat([y, skip], dim=1))
        return y[..., :h, :w]


def _valid_median(filled: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B,) median of each frame's valid raw depth (1 m where a frame has none)."""
    out = []
    for d, v in zip(filled, valid, strict=True):
        values = d[v > 0]
        out.append(values.median() if values.numel() else d.new_tensor(1.0))
    return torch.stack(out)


class GatedDepthNet(nn.Module):
    architecture = "gated"

    def __init__(self, width: int = 16):
        super().__init__()
        self.body = UNetBody(len(INPUT_CHANNELS), width)
        self.gate = nn.Conv2d(width, 1, 1)
        self.correction = nn.Conv2d(width, 1, 1)
        nn.init.zeros_(self.gate.weight)
        nn.init.constant_(self.gate.bias, GATE_BIAS)
        nn.init.zeros_(self.correction.weight)
        nn.init.zeros_(self.correction.bias)

    def heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x: (B, 5, H, W) network_inputs -> (filled, glass logit, correction in metres), each (B, H, W)."""
        filled, valid = x[:, 3], x[:, 4]
        centred = (filled - _valid_median(filled, valid)[:, None, None]).clamp(-1.0, 2.0)
        y = self.body(torch.cat([x[:, :3], centred[:, None], valid[:, None]], dim=1))
        return filled, self.gate(y)[:, 0], CORRECTION_M * self.correction(y)[:, 0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 5, H, W) network_inputs -> (B, H, W) depth in metres."""
        filled, logit, correction = self.heads(x)
        return filled + torch.sigmoid(logit) * correction


class DepthUNet(nn.Module):
    architecture = "residual"

    def __init__(self, width: int = 16):
        super().__init__()
        self.body = UNetBody(len(INPUT_CHANNELS), width)
        self.head = nn.Conv2d(width, 1, 1)
        nn.init.zeros_(self.head.weight)  # start as the hole-filled raw depth
        nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 5, H, W) network_inputs -> (B, H, W) depth in metres.

        Scale-equivariant: the depth channel is divided by each frame's mean valid raw depth and the
        output multiplied back, so a scene twice as far (the same picture) gives twice the depth."""
        filled, valid = x[:, 3], x[:, 4]
        scale = ((filled * valid).sum((1, 2)) / valid.sum((1, 2)).clamp_min(1.0)).clamp_min(1e-3)[:, None, None]
        x = torch.cat([x[:, :3], (filled / scale)[:, None], valid[:, None]], dim=1)
        return (x[:, 3] + self.head(self.body(x))[:, 0]) * scale


def build_model(architecture: str, width: int) -> nn.Module:
    if architecture not in ARCHITECTURES:
        raise ValueError(f"architecture {architecture!r}: one of {ARCHITECTURES}")
    return (GatedDepthNet if architecture == "gated" else DepthUNet)(width)


def _weighted_l1(pred: torch.Tensor, gt: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return (weight * (pred - gt).abs()).sum() / weight.sum().clamp_min(1.0)


def loss_fn(
    model: nn.Module,
    x: torch.Tensor,
    gt: torch.Tensor,
    mask_tr: torch.Tensor,
    tr_weight: float,
    gate_weight: float = 0.1,
) -> torch.Tensor:
    """Weighted L1 over pixels with ground truth (gt > 0), Ω_tr weighted ``1 + tr_weight``. The gated
    network adds the glass mask's cross-entropy (``gate_weight``) and an L1 of the correction alone on
    Ω_tr, so the correction learns the glass even while the gate is still closed."""
    valid = (gt > 0).float()
    tr = mask_tr.float()
    if not isinstance(model, GatedDepthNet):
        return _weighted_l1(model(x), gt, valid * (1.0 + tr_weight * tr))
    filled, logit, correction = model.heads(x)
    pred = filled + torch.sigmoid(logit) * correction
    depth = _weighted_l1(pred, gt, valid * (1.0 + tr_weight * tr))
    glass = _weighted_l1(filled + correction, gt, valid * tr)
    mask = (F.binary_cross_entropy_with_logits(logit, tr, reduction="none") * valid).sum() / valid.sum().clamp_min(1.0)
    return depth + glass + gate_weight * mask


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


# -- transparent-object segmentation (``opacify benchmark segmentation``) -----------------------------

MASK_ARCHITECTURE = "mask-unet"
MASK_BIAS = -2.0  # an untrained network says ~12 % glass everywhere (the prior, not 50 %)


class MaskUNet(nn.Module):
    """RGB -> glass logit: the same U-Net body on the colour alone, one 1x1 head (as ClearGrasp's
    mask network, a fraction of its size). Input: ``masks.rgb_inputs`` (B, 3, H, W); output (B, H, W)."""

    architecture = MASK_ARCHITECTURE

    def __init__(self, width: int = 16):
        super().__init__()
        self.body = UNetBody(3, width)
        self.head = nn.Conv2d(width, 1, 1)
        nn.init.constant_(self.head.bias, MASK_BIAS)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(x))[:, 0]


def mask_loss(logit: torch.Tensor, target: torch.Tensor, dice_weight: float = 1.0) -> torch.Tensor:
    """Per-pixel binary cross-entropy plus ``dice_weight`` x the batch's soft Dice loss: the glass is a
    tenth of the pixels, and Dice weighs the glass and the rest alike."""
    target = target.float()
    bce = F.binary_cross_entropy_with_logits(logit, target)
    p = torch.sigmoid(logit)
    dice = 1.0 - (2.0 * (p * target).sum() + 1.0) / (p.sum() + target.sum() + 1.0)
    return bce + dice_weight * dice
